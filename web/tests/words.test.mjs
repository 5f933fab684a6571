// The wire's words (web/js/words.js) against the server's own OpenAPI document, which the
// server binary prints with `territory openapi`: every list must be the `enum` of its schema.
// Then a lint: no other module of web/js compares one of these words as a string literal.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { execFileSync } from 'node:child_process';
import { existsSync, readFileSync, readdirSync } from 'node:fs';
import { join, relative, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import * as words from '../js/words.js';

const ROOT = resolve(fileURLToPath(new URL('../../', import.meta.url)));
const WEB_JS = join(ROOT, 'web', 'js');
const BUILD = 'cargo build --release --locked --bins';

let cached = null;
/** The server's OpenAPI document, from `$TERRITORY_BIN openapi` (else target/release/territory). */
function openapi() {
  if (cached) return cached;
  const bin = process.env.TERRITORY_BIN || join(ROOT, 'target', 'release', 'territory');
  if (!existsSync(bin)) {
    assert.fail(`The server binary ${bin} is missing: build it (\`${BUILD}\` in ${ROOT}) or set TERRITORY_BIN. The wire's words are checked against its \`openapi\` document.`);
  }
  let out;
  try {
    out = execFileSync(bin, ['openapi'], { encoding: 'utf8', maxBuffer: 64 * 1024 * 1024, stdio: ['ignore', 'pipe', 'pipe'] });
  } catch (e) {
    assert.fail(`\`${bin} openapi\` failed (${e.message.trim()}); rebuild it with \`${BUILD}\`.`);
  }
  cached = JSON.parse(out);
  return cached;
}

function schema(name) {
  const s = openapi().components?.schemas?.[name];
  assert.ok(s, `the OpenAPI document has no schema ${name}`);
  return s;
}

function enumOf(name) {
  const e = schema(name).enum;
  assert.ok(Array.isArray(e), `schema ${name} is not an enum`);
  return e;
}

const sorted = (xs) => [...xs].sort();

// Each word object of words.js, its list, the schema it comes from, and whether the list's order
// is the schema's (it is where the order means something: protocol 2's status and role bytes).
const ENUMS = [
  { name: 'SessionStatus', object: words.SessionStatus, list: words.SESSION_STATUSES, ordered: true },
  { name: 'JobStatus', object: words.JobStatus, list: words.JOB_STATUSES },
  { name: 'TrialStatus', object: words.TrialStatus, list: words.TRIAL_STATUSES },
  { name: 'Outcome', object: words.Outcome, list: words.OUTCOMES },
  { name: 'Role', object: words.Role, list: words.ROLES, ordered: true },
  { name: 'Start', object: words.Start, list: words.STARTS },
  { name: 'ControllerLabel', object: words.ControllerLabel, list: words.CONTROLLER_LABELS },
];

for (const { name, object, list, ordered } of ENUMS) {
  test(`${name}: the same words as the OpenAPI schema ${name}${ordered ? ', in its order' : ''}`, () => {
    const wire = enumOf(name);
    assert.ok(Object.isFrozen(object) && Object.isFrozen(list), `${name} and its list are frozen`);
    assert.deepEqual(sorted(list), sorted(wire), `words.js's ${name} list against the schema's enum`);
    assert.deepEqual(sorted(Object.values(object)), sorted(list), `${name}'s object and its list hold the same words`);
    assert.equal(new Set(list).size, list.length, `${name}'s list has no word twice`);
    if (ordered) assert.deepEqual([...list], wire, `${name}'s list is in the schema's order`);
  });
}

test('SESSION_STATUSES and ROLES are the codes of protocol 2 (proto/src/frame.rs)', () => {
  assert.deepEqual([...words.SESSION_STATUSES], ['waiting', 'countdown', 'running', 'ended', 'lost']);
  assert.deepEqual([...words.ROLES], ['guard', 'invader']);
});

test("ControllerKind: the `kind`s of the Controller schema's oneOf", () => {
  const entries = schema('Controller').oneOf;
  assert.ok(Array.isArray(entries) && entries.length, 'Controller is a oneOf');
  const kinds = entries.flatMap((e) => {
    const k = e.properties?.kind?.enum;
    assert.ok(Array.isArray(k), `a Controller entry without a kind enum: ${JSON.stringify(e)}`);
    return k;
  });
  assert.ok(Object.isFrozen(words.ControllerKind) && Object.isFrozen(words.CONTROLLER_KINDS));
  assert.deepEqual(sorted(words.CONTROLLER_KINDS), sorted(kinds));
  assert.deepEqual(sorted(Object.values(words.ControllerKind)), sorted(words.CONTROLLER_KINDS));
});

test('ErrorCode: each code the browser acts on is one of the schema ErrorCode', () => {
  const wire = enumOf('ErrorCode');
  for (const code of Object.values(words.ErrorCode)) assert.ok(wire.includes(code), `${code} is not an ErrorCode`);
});

test('the WebSocket message types are the ones docs/protocol.md gives', () => {
  // `ServerMessage` and `ClientMessage` (proto/src/ws.rs) are not in the OpenAPI document.
  const doc = readFileSync(join(ROOT, 'docs', 'protocol.md'), 'utf8');
  for (const t of [...Object.values(words.ServerMessage), ...Object.values(words.ClientMessage)]) {
    assert.ok(doc.includes(`{"type": "${t}"`), `docs/protocol.md has no {"type": "${t}"} message`);
  }
});

test('every word object words.js exports is checked here', () => {
  // A new word object must say where it comes from: a schema above, or one of these.
  const checked = new Set([...ENUMS.map((e) => e.object), words.ControllerKind, words.ErrorCode, words.ServerMessage, words.ClientMessage, words.Identity]);
  for (const [name, value] of Object.entries(words)) {
    if (value && typeof value === 'object' && !Array.isArray(value)) assert.ok(checked.has(value), `words.js's ${name} is not checked by words.test.mjs`);
  }
});

test('controllerPhrase and playerPhrase say every controller label for a person', () => {
  const { controllerPhrase, playerPhrase, ControllerLabel: L } = words;
  // Every label but `human` (a word a person reads as it is) has a phrase of its own.
  for (const label of words.CONTROLLER_LABELS) {
    if (label !== L.Human) assert.notEqual(controllerPhrase(label), label, `${label} has a phrase`);
  }
  assert.equal(controllerPhrase(L.Human), 'human');
  assert.equal(controllerPhrase(L.FaclFrozen), 'learned policy');
  assert.equal(controllerPhrase(L.FaclLearning), 'learning FACL');
  assert.equal(controllerPhrase(L.Apollonius), 'optimal Apollonius play');
  assert.equal(controllerPhrase(L.Straight, 'guard'), 'straight at the nearest invader');
  assert.equal(controllerPhrase(L.Straight, 'invader'), 'straight for the territory');
  assert.equal(controllerPhrase('something-new'), 'something-new');
  assert.equal(playerPhrase({ role: 'guard', controller: L.FaclFrozen, policy: 'p-1' }), 'guard (learned policy p-1)');
  assert.equal(playerPhrase({ role: 'guard', controller: L.FaclLearning, policy: 'p-1' }), 'guard (learning FACL from p-1)');
  assert.equal(playerPhrase({ role: 'guard', controller: L.FaclLearning }), 'guard (learning FACL)');
  assert.equal(playerPhrase({ role: 'invader', controller: L.Human, connected: false }), 'invader (human, open)');
  assert.equal(playerPhrase({ role: 'invader', controller: L.Human, connected: true }), 'invader (human, connected)');
  assert.equal(playerPhrase({ role: 'invader', controller: L.Human }), 'invader (human)');
});

// --- The lint ---------------------------------------------------------------------------------

const esc = (s) => s.replace(/[.*+?^${}()|[\]\\]/g, '\\$&');
const alt = (xs) => [...new Set(xs)].map(esc).join('|');
const q = (xs) => `['"\`](?:${alt(xs)})['"\`]`;

// The enum values: compared anywhere, listed for `includes`, switched on, or set as their field.
const VALUES = [
  ...words.SESSION_STATUSES,
  ...words.JOB_STATUSES,
  ...words.TRIAL_STATUSES,
  ...words.OUTCOMES,
  ...words.ROLES,
  ...words.STARTS,
  ...words.CONTROLLER_LABELS,
  ...words.CONTROLLER_KINDS,
  ...Object.values(words.Identity),
  ...Object.values(words.ErrorCode),
];
// Message types are everyday words ('input', 'error'): only as a `type`.
const TYPES = [...Object.values(words.ServerMessage), ...Object.values(words.ClientMessage)];
const FIELDS = {
  kind: [...words.CONTROLLER_KINDS, ...Object.values(words.Identity)],
  status: [...words.SESSION_STATUSES, ...words.JOB_STATUSES, ...words.TRIAL_STATUSES],
  outcome: words.OUTCOMES,
  role: words.ROLES,
  controller: words.CONTROLLER_LABELS,
  start: words.SESSION_STARTS,
  // A form's choice that is sent as the word (the lobby's controllers and starts).
  value: [...words.CONTROLLER_KINDS, ...words.SESSION_STARTS],
  type: TYPES,
};

const RULES = [
  { what: 'compared with ===/!==', re: new RegExp(`[!=]==?\\s*${q(VALUES)}|${q(VALUES)}\\s*[!=]==?`, 'g') },
  { what: 'listed for includes/indexOf', re: new RegExp(`\\[[^\\]\\n]*${q(VALUES)}[^\\]\\n]*\\]\\s*\\.(?:includes|indexOf)\\(`, 'g') },
  { what: 'a switch case', re: new RegExp(`\\bcase\\s+${q([...VALUES, ...TYPES])}\\s*:`, 'g') },
  { what: 'a message type compared', re: new RegExp(`\\.type\\s*[!=]==?\\s*${q(TYPES)}`, 'g') },
  ...Object.entries(FIELDS).map(([field, ws]) => ({ what: `set as \`${field}\``, re: new RegExp(`\\b${field}\\s*:\\s*${q(ws)}`, 'g') })),
];

/** Where `source` spells a wire word as a literal: one `line: text (what)` per find. */
function literalWords(source) {
  const finds = [];
  for (const { what, re } of RULES) {
    for (const m of source.matchAll(re)) {
      const line = source.slice(0, m.index).split('\n').length;
      finds.push(`${line}: ${m[0]} (${what})`);
    }
  }
  return finds;
}

function jsFiles(dir) {
  return readdirSync(dir, { withFileTypes: true }).flatMap((e) => {
    const p = join(dir, e.name);
    if (e.isDirectory()) return jsFiles(p);
    return e.name.endsWith('.js') || e.name.endsWith('.mjs') ? [p] : [];
  });
}

test('the lint finds the literals it is meant to find, and not prose', () => {
  const bad = [
    "if (status === 'running') go();",
    "if ('lost' !== info.status) go();",
    "return !['queued', 'running'].includes(status);",
    "x.controller === \"human\"",
    "return { kind: 'facl', policy };",
    "case 'welcome':",
    "if (msg.type === 'state') {}",
    "send({ type: 'rematch' });",
    "h('option', { value: 'x', selected: p.role === 'invader' })",
    "const you = { kind: 'spectator' };",
    "h('option', { value: 'apollonius' }, 'Apollonius (optimal)')",
    "{ value: 'regions', label: 'a new start each game' },",
    "if (e.code === 'not_owner') {}",
  ];
  for (const line of bad) assert.ok(literalWords(line).length, `the lint misses: ${line}`);
  const fine = [
    "// the stream said \"cancelled\". A final status is the last word.",
    "h('canvas', { id: 'arena', role: 'img' });",
    "h('div', { class: 'banner', role: 'status' });",
    "h('select', { id: 'job-scenario', name: 'scenario' });",
    "if (tag !== 'input') return false;",
    "h('input', { type: 'number' });",
    "h('input', { type: 'number', id: 'job-trials', value: '2' });",
    "if (status === SessionStatus.Running) go();",
    "const status = code(STATUS, v.getUint8(1), 'status');",
  ];
  for (const line of fine) assert.deepEqual(literalWords(line), [], `the lint flags: ${line}`);
});

test('no module of web/js but words.js spells a wire word as a literal', () => {
  const files = jsFiles(WEB_JS).filter((p) => relative(WEB_JS, p) !== 'words.js');
  assert.ok(files.length > 5, `found the modules of ${WEB_JS}`);
  const finds = files.flatMap((p) => literalWords(readFileSync(p, 'utf8')).map((f) => `web/js/${relative(WEB_JS, p)}:${f}`));
  assert.deepEqual(finds, [], `use the constants of web/js/words.js instead:\n${finds.join('\n')}`);
});
