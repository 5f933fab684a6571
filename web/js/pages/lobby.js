//! The lobby: one button to play the invader against the learned guards (with a choice of where
//! its games start), a form for any other game, and the live sessions (refreshed every 2 s) to
//! watch or rejoin.

import { h, replace, setText, fmt, errorBox } from '../dom.js';
import { get, tokens } from '../net.js';
import { href } from '../route.js';
import { scenarioSpec, createAndOpen, playAgainstGuards } from '../play.js';
import { guardsFare, START_CHOICES, DEFAULT_START } from '../state.js';
import { ControllerKind, JobStatus, Role, playerPhrase } from '../words.js';

const REFRESH_MS = 2000;

export function mount(root, _route, app) {
  let alive = true;
  const timers = new Set();
  const later = (f, ms) => {
    const t = setTimeout(() => {
      timers.delete(t);
      if (alive) f();
    }, ms);
    timers.add(t);
  };

  // --- Quick play -----------------------------------------------------------------------------
  const playButton = h('button', { class: 'primary big', type: 'button', disabled: true, id: 'play-invader' }, 'Play the invader against learned guards');
  // Where the quick game starts: a choice beside the button, sent as `CreateSession.start`.
  const startChoice = h(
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
  const chosenStart = () => startChoice.querySelector('input[name="play-start"]:checked')?.value ?? DEFAULT_START;
  const playStatus = h('p', { class: 'hint', id: 'play-status', 'aria-live': 'polite' }, 'Asking the server for its learned guards…');
  const playError = h('div');
  let defaults = null;

  async function loadDefaults() {
    try {
      defaults = await get('/api/policies/default');
    } catch (e) {
      defaults = null;
      setText(playStatus, `The learned guards are not available: ${e.message} Trying again…`);
      later(loadDefaults, 3000);
      return;
    }
    app.debug.defaultGuards = defaults;
    if (defaults.policies.length) {
      playButton.disabled = false;
      const fare = guardsFare(defaults.panel);
      setText(playStatus, `Two guards trained with fuzzy actor-critic learning on ${defaults.scenario}. ${fare ? `${fare} ` : ''}Steer with the mouse, a finger or the arrow keys.`);
      return;
    }
    playButton.disabled = true;
    if (!defaults.job) {
      // A server started without its bootstrap job trains no default guards by itself.
      setText(playStatus, 'The server has no learned guards yet and is not training any. Train some on the Training page, or set up a game against the Apollonius guards below.');
      later(loadDefaults, 5000);
      return;
    }
    let progress = '';
    let job = null;
    try {
      job = await get(`/api/jobs/${encodeURIComponent(defaults.job)}`);
      const p = job.progress;
      if (p.epochs_total) progress = ` (${Math.floor((100 * p.epochs_done) / p.epochs_total)}% done)`;
    } catch {
      // The progress is a nicety; the retry below still tells when the guards are ready.
    }
    if (job && ![JobStatus.Queued, JobStatus.Running, JobStatus.Succeeded].includes(job.status)) {
      setText(playStatus, `Training the learned guards ${job.status}${job.error ? ` (${job.error})` : ''}. Set up a game against the Apollonius guards below instead.`);
      later(loadDefaults, 5000);
      return;
    }
    setText(playStatus, `The server is still training the guards${progress}. The button comes alive when they are ready.`);
    later(loadDefaults, REFRESH_MS);
  }

  playButton.addEventListener('click', async () => {
    if (!defaults?.policies.length) return;
    playButton.disabled = true;
    replace(playError);
    try {
      const spec = await scenarioSpec(defaults.scenario);
      const guards = spec.players.flatMap((p, slot) => (p.role === Role.Guard ? [slot] : []));
      const policies = defaults.policies.slice(0, guards.length).map((id, k) => ({ id, slot: guards[k] }));
      await playAgainstGuards(defaults.scenario, policies, { start: chosenStart() });
    } catch (e) {
      replace(playError, errorBox(`The game could not be started: ${e.message}`));
      playButton.disabled = false;
    }
  });

  // --- Any game -------------------------------------------------------------------------------
  const scenarioSelect = h('select', { id: 'custom-scenario', name: 'scenario' });
  const slotsBox = h('div', { class: 'slots', id: 'custom-slots' });
  const formError = h('div');
  const startButton = h('button', { type: 'submit', class: 'primary' }, 'Start this game');
  const form = h(
    'form',
    { class: 'card', id: 'custom-form' },
    h('h2', {}, 'Set up any game'),
    h('div', { class: 'field' }, h('label', { for: 'custom-scenario' }, 'Scenario'), scenarioSelect),
    h('p', { class: 'hint', id: 'custom-description' }),
    slotsBox,
    formError,
    startButton,
  );
  let policies = [];
  let spec = null;
  let descriptions = {};

  async function loadScenarios() {
    try {
      const [list, pols] = await Promise.all([get('/api/scenarios'), get('/api/policies')]);
      policies = pols;
      replace(scenarioSelect, list.map((s) => h('option', { value: s.name }, `${s.name} (${s.guards} guard${s.guards === 1 ? '' : 's'}, ${s.invaders} invader${s.invaders === 1 ? '' : 's'})`)));
      descriptions = Object.fromEntries(list.map((s) => [s.name, s.description]));
      await showSlots();
    } catch (e) {
      replace(formError, errorBox(`The scenarios could not be loaded: ${e.message}`));
    }
  }

  async function showSlots() {
    const name = scenarioSelect.value;
    setText(form.querySelector('#custom-description'), descriptions[name] ?? '');
    replace(formError);
    try {
      spec = await scenarioSpec(name);
    } catch (e) {
      replace(formError, errorBox(`The scenario could not be loaded: ${e.message}`));
      return;
    }
    if (scenarioSelect.value !== name) return;
    replace(
      slotsBox,
      spec.players.map((p, slot) => {
        const id = `slot-${slot}`;
        const own = policies.filter((q) => q.role === p.role);
        // Policies learned in this scenario (and this slot) first: they fit best.
        own.sort((a, b) => rank(a) - rank(b) || (b.created_ms ?? 0) - (a.created_ms ?? 0));
        function rank(q) {
          return (q.scenario === name ? 0 : 2) + (q.slot === slot ? 0 : 1);
        }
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
                own.map((q) => h('option', { value: `policy:${q.id}` }, policyLabel(q))),
              )
            : null,
        );
        const learn = h('input', { type: 'checkbox', id: `${id}-learn`, disabled: true });
        select.addEventListener('change', () => {
          learn.disabled = !select.value.startsWith('policy:');
          if (learn.disabled) learn.checked = false;
        });
        return h(
          'fieldset',
          { class: 'slot' },
          h('legend', {}, `Slot ${slot}: ${p.role} (speed ${p.speed}, starts at ${fmt(p.start.x, 1)}, ${fmt(p.start.y, 1)})`),
          h('div', { class: 'field' }, h('label', { for: id }, 'Controller'), select),
          h('div', { class: 'check' }, learn, h('label', { for: `${id}-learn` }, 'keeps learning while it plays')),
        );
      }),
    );
  }

  scenarioSelect.addEventListener('change', showSlots);
  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    if (!spec) return;
    const slots = spec.players.map((_, slot) => {
      const v = form.querySelector(`#slot-${slot}`).value;
      if (v.startsWith('policy:')) {
        const learn = form.querySelector(`#slot-${slot}-learn`).checked;
        return { kind: ControllerKind.Facl, policy: v.slice('policy:'.length), learn };
      }
      return { kind: v };
    });
    startButton.disabled = true;
    replace(formError);
    try {
      await createAndOpen({ scenario: scenarioSelect.value, slots });
    } catch (e) {
      replace(formError, errorBox(`The game could not be started: ${e.message}`));
      startButton.disabled = false;
    }
  });

  // --- Live sessions --------------------------------------------------------------------------
  const tbody = h('tbody');
  const sessionsNote = h('p', { class: 'hint', 'aria-live': 'polite' });
  const rows = new Map();

  async function loadSessions() {
    try {
      const list = await get('/api/sessions');
      app.debug.sessions = list;
      setText(sessionsNote, list.length ? '' : 'No live sessions right now.');
      const seen = new Set();
      for (const s of list) {
        seen.add(s.id);
        let row = rows.get(s.id);
        if (!row) {
          row = sessionRow(s.id);
          rows.set(s.id, row);
        }
        updateSessionRow(row, s);
        tbody.append(row.tr);
      }
      for (const [id, row] of rows) {
        if (!seen.has(id)) {
          row.tr.remove();
          rows.delete(id);
        }
      }
    } catch (e) {
      setText(sessionsNote, `The sessions could not be loaded: ${e.message}`);
    }
    later(loadSessions, REFRESH_MS);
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

  replace(
    root,
    h(
      'section',
      { class: 'card hero' },
      h('h1', {}, 'Guarding a territory'),
      h('p', {}, 'A fast invader tries to reach the green territory; slower guards try to capture it as far from the territory as they can. Play the invader: get as close as you can before you are caught.'),
      h('div', { class: 'quick-play' }, playButton, startChoice),
      playStatus,
      playError,
    ),
    form,
    h(
      'section',
      { class: 'card' },
      h('h2', {}, 'Live sessions'),
      h(
        'div',
        { class: 'table-wrap' },
        h(
          'table',
          { id: 'sessions' },
          h('thead', {}, h('tr', {}, ['Session', 'Scenario', 'Status', 'Clock', 'Players', 'Watching', 'Games', ''].map((t) => h('th', { scope: 'col' }, t)))),
          tbody,
        ),
      ),
      sessionsNote,
    ),
  );

  loadDefaults();
  loadScenarios();
  loadSessions();

  return {
    unmount() {
      alive = false;
      timers.forEach(clearTimeout);
    },
  };
}

export function policyLabel(q) {
  const parts = [q.id, q.scenario, `slot ${q.slot}`];
  if (q.job) parts.push(`job ${q.job}${q.trial !== undefined && q.trial !== null ? ` trial ${q.trial}` : ''}`);
  if (Number.isFinite(q.payoff)) parts.push(`payoff ${q.payoff.toFixed(2)}`);
  return parts.join(' · ');
}
