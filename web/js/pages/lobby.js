//! The lobby: one button to play the invader against the learned guards (with a choice of where
//! its games start), a form for any other game, and the live sessions (refreshed every 2 s) to
//! watch or rejoin. Each of the three is a part with its own state, made and loaded below.

import { h, replace, setText, fmt, errorBox, table, attempt, KeptRows } from '../dom.js';
import { get, tokens, remembered } from '../net.js';
import { href } from '../route.js';
import { Timers } from '../later.js';
import { scenarioSpec, createAndOpen, playAgainstGuards } from '../play.js';
import { guardsFare, guardLevels, levelLine, slotsOfRole, START_CHOICES, DEFAULT_START } from '../state.js';
import { ControllerKind, JobStatus, Role, playerPhrase } from '../words.js';

const REFRESH_MS = 2000;
// How long to wait before asking again for learned guards that could not be had.
const RETRY_FAILED_MS = 3000;
const RETRY_NONE_MS = 5000;

export function mount(root, _route, app) {
  const timers = new Timers();
  const quick = quickPlay();
  const custom = customGame();
  const live = liveSessions();
  replace(
    root,
    h(
      'section',
      { class: 'card hero' },
      h('h1', {}, 'Guarding a territory'),
      h('p', {}, 'A fast invader tries to reach the green territory; slower guards try to capture it as far from the territory as they can. Play the invader: get as close as you can before you are caught.'),
      h('div', { class: 'quick-play' }, quick.button, quick.startChoice),
      quick.levelChoice,
      quick.status,
      quick.error,
    ),
    custom.form,
    h('section', { class: 'card' }, h('h2', {}, 'Live sessions'), table('sessions', ['Session', 'Scenario', 'Status', 'Clock', 'Players', 'Watching', 'Games', ''], live.tbody), live.note),
  );
  loadDefaults(quick, app, timers);
  loadScenarios(custom);
  loadSessions(live, app, timers);
  return { unmount: () => timers.stop() };
}

// --- Quick play -------------------------------------------------------------------------------

function quickPlay() {
  const quick = {
    button: h('button', { class: 'primary big', type: 'button', disabled: true, id: 'play-invader' }, 'Play the invader against learned guards'),
    startChoice: startChoice(),
    status: h('p', { class: 'hint', id: 'play-status', 'aria-live': 'polite' }, 'Asking the server for its learned guards…'),
    error: h('div'),
    // The guards' levels, filled in once the server answered.
    levelChoice: h('fieldset', { class: 'levels', id: 'play-level', hidden: true }),
    // The server's `DefaultGuards`, once it answered.
    defaults: null,
  };
  quick.button.addEventListener('click', () => {
    const { defaults } = quick;
    const level = chosenLevel(quick);
    if (!level) return;
    attempt(quick.button, quick.error, 'The game could not be started', () => playLevel(defaults.scenario, level, chosenStart(quick.startChoice)));
  });
  quick.levelChoice.addEventListener('change', () => remembered.set(LEVEL_KEY, chosenLevel(quick)?.name ?? null));
  return quick;
}

// Where this browser remembers the level it chose last.
const LEVEL_KEY = 'territory.level';

/** One radio button per level of the ladder, the remembered choice (else the strongest) checked. */
function showLevels(quick, levels) {
  const last = remembered.get(LEVEL_KEY, null);
  const chosen = levels.some((l) => l.name === last) ? last : levels[0]?.name;
  quick.levelChoice.hidden = levels.length < 2;
  replace(
    quick.levelChoice,
    h('legend', {}, 'The guards'),
    levels.map((l) =>
      h(
        'div',
        { class: 'check' },
        h('input', { type: 'radio', name: 'play-level', id: `play-level-${l.name}`, value: l.name, checked: l.name === chosen }),
        h('label', { for: `play-level-${l.name}` }, levelLine(l)),
      ),
    ),
  );
}

/** The level the person chose (the only one when there is one), or null. */
function chosenLevel(quick) {
  const levels = guardLevels(quick.defaults);
  const name = quick.levelChoice.querySelector('input[name="play-level"]:checked')?.value;
  return levels.find((l) => l.name === name) ?? levels[0] ?? null;
}

/** Where the quick game starts: a choice beside the button, sent as `CreateSession.start`. */
function startChoice() {
  return h(
    'fieldset',
    { class: 'starts', id: 'play-start', 'aria-describedby': 'play-start-hint' },
    h('legend', {}, 'Where the game starts'),
    START_CHOICES.map((c) =>
      h(
        'div',
        { class: 'check' },
        h('input', { type: 'radio', name: 'play-start', id: `play-start-${c.value}`, value: c.value, checked: c.value === DEFAULT_START }),
        h('label', { for: `play-start-${c.value}` }, c.label),
      ),
    ),
    h('p', { class: 'hint', id: 'play-start-hint' }, 'The paper’s start is the one its figures show; a new start each game puts every player somewhere in its training region; anywhere puts the invader far out on any side of the territory and the guards between it and the territory.'),
  );
}

function chosenStart(fieldset) {
  return fieldset.querySelector('input[name="play-start"]:checked')?.value ?? DEFAULT_START;
}

/** Plays the invader against a level of the default guards, one to each guard slot. */
async function playLevel(scenario, level, start) {
  const spec = await scenarioSpec(scenario);
  const guards = slotsOfRole(spec.players, Role.Guard);
  const policies = level.policies.slice(0, guards.length).map((id, k) => ({ id, slot: guards[k] }));
  await playAgainstGuards(scenario, policies, { start });
}

/** Asks for the default guards until there are some, saying meanwhile why there are none. */
async function loadDefaults(quick, app, timers) {
  const again = (ms) => timers.later(() => loadDefaults(quick, app, timers), ms);
  let defaults;
  try {
    defaults = await get('/api/policies/default');
  } catch (e) {
    quick.defaults = null;
    setText(quick.status, `The learned guards are not available: ${e.message} Trying again…`);
    again(RETRY_FAILED_MS);
    return;
  }
  quick.defaults = app.debug.defaultGuards = defaults;
  quick.button.disabled = !defaults.policies.length;
  showLevels(quick, guardLevels(defaults));
  const job = defaults.policies.length || !defaults.job ? null : await trainingJob(defaults.job);
  const { text, retryMs } = defaultsStatus(defaults, job);
  setText(quick.status, text);
  if (retryMs) again(retryMs);
}

/** The job training the default guards, or null when it cannot be had. */
async function trainingJob(id) {
  try {
    return await get(`/api/jobs/${encodeURIComponent(id)}`);
  } catch {
    // The progress is a nicety; the retry still tells when the guards are ready.
    return null;
  }
}

/**
 * What the lobby says of the default guards (`DefaultGuards`, and `job`, the `JobInfo` training
 * them when known), and after how long to ask again (null: they are here).
 */
export function defaultsStatus(defaults, job) {
  if (defaults.policies.length) {
    const levels = guardLevels(defaults);
    if (levels.length > 1) {
      return { text: `Guards trained with fuzzy actor-critic learning on ${defaults.scenario}, at ${levels.length} levels from the strongest to the easiest: choose one above. Steer with the mouse, a finger or the arrow keys.`, retryMs: null };
    }
    const fare = guardsFare(defaults.panel);
    return { text: `Two guards trained with fuzzy actor-critic learning on ${defaults.scenario}. ${fare ? `${fare} ` : ''}Steer with the mouse, a finger or the arrow keys.`, retryMs: null };
  }
  if (!defaults.job) {
    // A server started without its bootstrap job trains no default guards by itself.
    return { text: 'The server has no learned guards yet and is not training any. Train some on the Training page, or set up a game against the Apollonius guards below.', retryMs: RETRY_NONE_MS };
  }
  if (job && ![JobStatus.Queued, JobStatus.Running, JobStatus.Succeeded].includes(job.status)) {
    return { text: `Training the learned guards ${job.status}${job.error ? ` (${job.error})` : ''}. Set up a game against the Apollonius guards below instead.`, retryMs: RETRY_NONE_MS };
  }
  const p = job?.progress;
  const progress = p?.epochs_total ? ` (${Math.floor((100 * p.epochs_done) / p.epochs_total)}% done)` : '';
  return { text: `The server is still training the guards${progress}. The button comes alive when they are ready.`, retryMs: REFRESH_MS };
}

// --- Any game ---------------------------------------------------------------------------------

function customGame() {
  const custom = {
    select: h('select', { id: 'custom-scenario', name: 'scenario' }),
    description: h('p', { class: 'hint', id: 'custom-description' }),
    slots: h('div', { class: 'slots', id: 'custom-slots' }),
    error: h('div'),
    start: h('button', { type: 'submit', class: 'primary' }, 'Start this game'),
    // The stored policies, the chosen scenario's document and every scenario's description.
    policies: [],
    spec: null,
    descriptions: {},
  };
  custom.form = h(
    'form',
    { class: 'card', id: 'custom-form' },
    h('h2', {}, 'Set up any game'),
    h('div', { class: 'field' }, h('label', { for: 'custom-scenario' }, 'Scenario'), custom.select),
    custom.description,
    custom.slots,
    custom.error,
    custom.start,
  );
  custom.select.addEventListener('change', () => showSlots(custom));
  custom.form.addEventListener('submit', (ev) => {
    ev.preventDefault();
    if (!custom.spec) return;
    const slots = chosenSlots(custom.form, custom.spec);
    attempt(custom.start, custom.error, 'The game could not be started', () => createAndOpen({ scenario: custom.select.value, slots }));
  });
  return custom;
}

async function loadScenarios(custom) {
  try {
    const [list, policies] = await Promise.all([get('/api/scenarios'), get('/api/policies')]);
    custom.policies = policies;
    replace(custom.select, list.map((s) => h('option', { value: s.name }, `${s.name} (${s.guards} guard${s.guards === 1 ? '' : 's'}, ${s.invaders} invader${s.invaders === 1 ? '' : 's'})`)));
    custom.descriptions = Object.fromEntries(list.map((s) => [s.name, s.description]));
    await showSlots(custom);
  } catch (e) {
    replace(custom.error, errorBox(`The scenarios could not be loaded: ${e.message}`));
  }
}

/** One field set a slot of the chosen scenario, to choose what plays it. */
async function showSlots(custom) {
  const name = custom.select.value;
  setText(custom.description, custom.descriptions[name] ?? '');
  replace(custom.error);
  try {
    custom.spec = await scenarioSpec(name);
  } catch (e) {
    replace(custom.error, errorBox(`The scenario could not be loaded: ${e.message}`));
    return;
  }
  if (custom.select.value !== name) return;
  replace(
    custom.slots,
    custom.spec.players.map((p, slot) => slotField(p, slot, policiesFor(custom.policies, p.role, name, slot))),
  );
}

/**
 * The stored policies of `role`, best fitting first: those learned in `scenario` and in `slot`
 * first, then the newest.
 */
export function policiesFor(policies, role, scenario, slot) {
  const rank = (q) => (q.scenario === scenario ? 0 : 2) + (q.slot === slot ? 0 : 1);
  return policies.filter((q) => q.role === role).sort((a, b) => rank(a) - rank(b) || (b.created_ms ?? 0) - (a.created_ms ?? 0));
}

function slotField(p, slot, own) {
  const id = `slot-${slot}`;
  const select = h(
    'select',
    { id, name: id, 'data-slot': slot },
    h('option', { value: ControllerKind.Human, selected: p.role === Role.Invader }, 'Human (you, or anyone with the link)'),
    h('option', { value: ControllerKind.Apollonius, selected: p.role === Role.Guard }, 'Apollonius (optimal)'),
    h('option', { value: ControllerKind.Straight }, p.role === Role.Guard ? 'Straight at the nearest invader' : 'Straight for the territory'),
    own.length
      ? h(
          'optgroup',
          { label: 'Stored policies' },
          own.map((q) => h('option', { value: `${POLICY}${q.id}` }, policyLabel(q))),
        )
      : null,
  );
  const learn = h('input', { type: 'checkbox', id: `${id}-learn`, disabled: true });
  select.addEventListener('change', () => {
    learn.disabled = !select.value.startsWith(POLICY);
    if (learn.disabled) learn.checked = false;
  });
  return h(
    'fieldset',
    { class: 'slot' },
    h('legend', {}, `Slot ${slot}: ${p.role} (speed ${p.speed}, starts at ${fmt(p.start.x, 1)}, ${fmt(p.start.y, 1)})`),
    h('div', { class: 'field' }, h('label', { for: id }, 'Controller'), select),
    h('div', { class: 'check' }, learn, h('label', { for: `${id}-learn` }, 'keeps learning while it plays')),
  );
}

// A slot's choice of a stored policy is this prefix and the policy's id.
const POLICY = 'policy:';

/** The `CreateSession.slots` the form says, one a player of `spec`. */
function chosenSlots(form, spec) {
  return spec.players.map((_, slot) => slotController(form.querySelector(`#slot-${slot}`).value, form.querySelector(`#slot-${slot}-learn`).checked));
}

/** A slot's `Controller` from its choice (a controller kind, or a stored policy) and its box. */
export function slotController(choice, learn) {
  if (choice.startsWith(POLICY)) return { kind: ControllerKind.Facl, policy: choice.slice(POLICY.length), learn };
  return { kind: choice };
}

// --- Live sessions ----------------------------------------------------------------------------

function liveSessions() {
  const tbody = h('tbody');
  return { tbody, note: h('p', { class: 'hint', 'aria-live': 'polite' }), rows: new KeptRows(tbody, sessionRow, updateSessionRow) };
}

async function loadSessions(live, app, timers) {
  try {
    const list = await get('/api/sessions');
    app.debug.sessions = list;
    setText(live.note, list.length ? '' : 'No live sessions right now.');
    // A session that ended is gone from the list, and from the table.
    live.rows.show(list, { prune: true });
  } catch (e) {
    setText(live.note, `The sessions could not be loaded: ${e.message}`);
  }
  timers.later(() => loadSessions(live, app, timers), REFRESH_MS);
}

function sessionRow(id) {
  const cells = { id: h('td', { class: 'mono' }, id), scenario: h('td'), status: h('td'), time: h('td', { class: 'num' }), players: h('td'), watchers: h('td', { class: 'num' }), games: h('td', { class: 'num' }) };
  const actions = h('td', { class: 'actions' });
  const held = tokens.get(id);
  actions.append(h('a', { href: href('watch', id), class: 'button', 'aria-label': `Watch session ${id}` }, 'watch'));
  if (held) actions.append(' ', h('a', { href: `${href('game', id)}?slot=${held.slot}`, class: 'button' }, 'rejoin'));
  const tr = h('tr', { 'data-session': id }, Object.values(cells), actions);
  return { tr, cells };
}

function updateSessionRow(row, s) {
  setText(row.cells.scenario, s.scenario);
  setText(row.cells.status, s.status);
  setText(row.cells.time, `${fmt(s.time, 1)} s`);
  setText(row.cells.players, s.slots.map(playerPhrase).join(', '));
  setText(row.cells.watchers, String(s.spectators));
  setText(row.cells.games, String(s.games));
}

export function policyLabel(q) {
  const parts = [q.id, q.scenario, `slot ${q.slot}`];
  if (q.job) parts.push(`job ${q.job}${q.trial !== undefined && q.trial !== null ? ` trial ${q.trial}` : ''}`);
  if (Number.isFinite(q.payoff)) parts.push(`payoff ${q.payoff.toFixed(2)}`);
  return parts.join(' · ');
}
