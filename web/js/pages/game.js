//! The game page: a live session drawn at the display's frame rate, steered by the pointer,
//! a finger or the keys when this tab holds a slot's token (`#/game/ID`), watched otherwise
//! (`#/watch/ID`). It wires state.js, render.js, input.js and net.js; the game logic is theirs.
//! The page's state is one object, `page`, that each part below is handed.

import { h, replace, setText, fmt, facts, links } from '../dom.js';
import { LiveConnection, tokens, remembered } from '../net.js';
import { href } from '../route.js';
import { bindInput } from '../input.js';
import { playerLabel } from '../render.js';
import {
  apply,
  initialGame,
  StateBuffer,
  GameClock,
  Trails,
  InputThrottle,
  keysToHeading,
  headingToward,
  distanceToTerritory,
  canvasToWorld,
  countdownLabel,
  outcomeSentence,
  recordRatio,
  ratioStats,
  startPlayers,
} from '../state.js';
import { ClientMessage, ControllerLabel, Identity, Role, ServerMessage, SessionStatus } from '../words.js';
import { mountGameLayout } from './arena.js';

const TRAIL_SECONDS = 8;
// A pointer this close to one's own player gives no direction worth following.
const AIM_DEAD_ZONE = 0.15;

export function mount(root, route, app) {
  const held = heldSeat(route, tokens);
  const page = {
    id: route.id,
    route,
    held,
    debug: app.debug,
    buffer: new StateBuffer(2, 400),
    trails: new Trails(TRAIL_SECONDS, 0.05),
    throttle: new InputThrottle(),
    clock: new GameClock(1),
    // The game's lifecycle is state.js's pure `apply`; the page keeps its latest value.
    game: initialGame(),
    // The overlay drawn: the latest state's, none from when it is switched off to the next state.
    overlay: null,
    overlayOn: false,
    steer: { mode: 'none', keyHeading: null, aim: null },
    view: null,
  };
  Object.assign(page.debug, { session: page.id, state: null, welcome: null, status: null, ended: null, starts: null, sentHeading: null, connection: 'connecting', view: null });
  page.els = gamePanel(page.id, held);
  const { canvas, arena } = mountGameLayout(root, {
    canvasAttrs: { tabindex: 0, role: 'img', 'aria-label': 'The arena: territory, guards and invader' },
    over: [page.els.countdown, page.els.banner],
    panel: page.els.panel,
  });
  page.arena = arena;
  page.conn = new LiveConnection({
    sessionId: page.id,
    token: held?.token,
    slot: held?.slot,
    onMessage: (msg) => onMessage(page, msg),
    onConnection: (state, detail) => showConnection(page, state, detail),
  });
  page.els.overlayButton.addEventListener('click', () => toggleOverlay(page));
  const unbind = bindSteering(page, canvas);

  // Tests drop the socket through this to watch the page reconnect.
  page.debug.connectionObject = page.conn;
  page.conn.connect();

  return {
    frame: (nowMs) => frame(page, nowMs),
    unmount() {
      page.conn.stop();
      unbind();
      arena.stop();
    },
  };
}

/**
 * The seat this tab plays, `{slot, token}`, or null to watch: on `#/game/ID` the token of a
 * shared link (`?token=`, kept in this tab and taken out of the address once welcomed), else
 * the one `saved` (net.js's `tokens`) holds for the session and `?slot=`.
 */
export function heldSeat(route, saved) {
  if (route.page !== 'game') return null;
  if (route.query.token) return { slot: route.query.slot !== undefined ? Number(route.query.slot) : undefined, token: route.query.token };
  return saved.get(route.id, route.query.slot);
}

// --- The panel ------------------------------------------------------------------------------

/** The elements of the page that change, and the panel's children. */
function gamePanel(id, held) {
  const els = {
    countdown: h('div', { class: 'countdown', 'aria-live': 'assertive', hidden: true }),
    banner: h('div', { class: 'banner', role: 'status', 'aria-live': 'polite', hidden: true }),
    title: h('h1', { id: 'game-title' }, held ? 'Game' : 'Watching a game'),
    role: h('p', { class: 'role', id: 'role' }, held ? 'Connecting to your seat…' : 'You are watching: nothing you do steers.'),
    status: h('dd', { id: 'status' }, '–'),
    clock: h('dd', { id: 'clock' }, '–'),
    distance: h('dd', { id: 'distance' }, '–'),
    overlayButton: h('button', { type: 'button', id: 'overlay-toggle', 'aria-pressed': 'false' }, 'Show optimal play (O)'),
    end: h('section', { class: 'end card', id: 'end', hidden: true, 'aria-live': 'polite' }),
    message: h('p', { class: 'hint', id: 'message', 'aria-live': 'polite' }),
  };
  els.panel = [
    els.title,
    els.role,
    facts(['Status', els.status], ['Clock', els.clock], ['Distance to territory', els.distance]),
    els.overlayButton,
    els.end,
    els.message,
    controlsHelp(held),
    otherSeats(id, held),
    links([href('watch', id), 'Link for spectators'], [href('lobby'), 'Lobby']),
  ];
  return els;
}

const OVERLAY_HELP = 'O shows or hides the Apollonius circles and the optimal point.';

/** How to steer, for a player; for a spectator only the overlay's key. */
function controlsHelp(held) {
  if (!held) return h('div', { class: 'help' }, h('p', {}, OVERLAY_HELP));
  return h(
    'div',
    { class: 'help', id: 'controls-help' },
    h('h2', {}, 'Steering'),
    h(
      'ul',
      {},
      h('li', {}, 'Mouse: point where to go; your player heads for the pointer.'),
      h('li', {}, 'Touch: put a finger where to go and slide it.'),
      h('li', {}, 'Keys: the arrow keys or W A S D head up, left, down, right; two at once head diagonally (eight directions). The heading holds when you let go.'),
      h('li', {}, OVERLAY_HELP),
    ),
  );
}

/**
 * The other human seats of this session that this tab created: a link to play each here, and
 * one with its token for another device or person (whoever opens it steers that slot).
 */
function otherSeats(id, held) {
  const all = tokens.all(id);
  const others = Object.keys(all)
    .map(Number)
    .filter((s) => s !== held?.slot)
    .sort((a, b) => a - b);
  if (!held || !others.length) return null;
  const invitation = (s) => `${location.origin}${location.pathname}${href('game', id)}?token=${encodeURIComponent(all[s])}&slot=${s}`;
  return h(
    'div',
    { class: 'seats' },
    h('h2', {}, 'Other seats'),
    h(
      'ul',
      {},
      others.map((s) => h('li', {}, h('a', { href: `${href('game', id)}?slot=${s}` }, `Play slot ${s} here`), ' · ', h('a', { href: invitation(s) }, `invitation link for slot ${s}`))),
    ),
  );
}

// --- The connection -------------------------------------------------------------------------

/** The banner over the arena while the connection is not open. */
function showConnection(page, state, detail) {
  const { banner } = page.els;
  const { id, held } = page;
  page.debug.connection = state;
  if (state === 'open') {
    banner.hidden = true;
  } else if (state === 'connecting') {
    banner.hidden = false;
    replace(banner, 'Connecting…');
  } else if (state === 'moving') {
    banner.hidden = false;
    page.debug.moves = (page.debug.moves ?? 0) + 1;
    replace(banner, 'Moved to another server: reconnecting…');
  } else if (state === 'reconnecting' && detail.moving) {
    banner.hidden = false;
    replace(banner, 'Moved to another server: reconnecting…');
  } else if (state === 'reconnecting') {
    banner.hidden = false;
    const why = detail.reason ? ` (${detail.reason})` : '';
    replace(banner, detail.delay ? `Connection lost${why}: reconnecting in ${fmt(detail.delay, 1)} s…` : 'Reconnecting…');
    // A seat that was never granted after a few tries may have a stale token.
    if (held && !page.game.welcome && detail.attempt >= 3) banner.append(' ', h('a', { href: href('watch', id) }, 'Watch instead'));
  } else if (state === 'closed') {
    banner.hidden = false;
    replace(banner, detail.reason || 'The connection is closed.', ' ', h('a', { href: href('lobby') }, 'Back to the lobby'));
    if (held) banner.append(' · ', h('a', { href: href('watch', id) }, 'Watch instead'));
  }
}

function onMessage(page, msg) {
  const now = performance.now() / 1000;
  const before = page.game;
  const game = (page.game = apply(before, msg, now));
  page.overlay = game.overlay;
  if (game.reset) resetPicture(page, game.reset, msg);
  if (game.error !== before.error) setText(page.els.message, game.error ? `The server said: ${game.error}` : '');
  if (msg.type === ServerMessage.Welcome) welcomed(page, msg);
  if (msg.type === ServerMessage.Moved) setText(page.els.message, 'This game moved to another server; it goes on there.');
  if (msg.type === ServerMessage.Resumed) {
    page.debug.resumed = msg;
    const dt = page.game.scenario?.dt ?? 0.01;
    setText(page.els.message, msg.rewound ? `The server playing this game stopped; it went on from its last checkpoint (${fmt(msg.tick * dt, 1)} s in).` : 'This game moved to another server and goes on where it was.');
  }
  if (msg.type === ServerMessage.State) {
    if (page.buffer.push(msg)) {
      page.trails.clear();
      page.clock.reset();
    }
    page.clock.observe(msg.time, now);
    page.trails.add(msg.time, msg.players);
    page.debug.state = msg;
    // How many states came as protocol 2's binary frames (the tests look).
    page.debug.binaryStates = page.conn.binaryStates;
  }
  Object.assign(page.debug, { status: game.status, ended: game.ended, starts: game.starts });
  setText(page.els.status, statusWords(game.status, game.welcome));
  if (game.end) showEnd(page);
}

/** Clears what `apply` said to (`reset`): a new connection's clock, or a rematch's end panel. */
function resetPicture(page, reset, msg) {
  if (reset === 'connection') page.clock = new GameClock(msg.speed || 1);
  page.buffer.clear();
  page.trails.clear();
  page.throttle.reset();
  if (reset === 'game') {
    page.clock.reset();
    page.els.end.hidden = true;
  }
}

function welcomed(page, msg) {
  const { els, held, id, conn } = page;
  const { you, scenario } = page.game;
  page.debug.welcome = msg;
  if (you.kind === Identity.Player) {
    // The token this connection presented is used up; the welcome's replaces it.
    held.token = conn.token;
    tokens.save(id, you.slot, held.token);
    held.slot = you.slot;
    conn.slot = you.slot;
    if (page.route.query.token) history.replaceState(null, '', `${href('game', id)}?slot=${you.slot}`);
    setText(els.title, `Game: ${scenario.name}${levelWords(msg.slots)}`);
    setText(els.role, roleSentence(msg.scenario.players, you));
  } else {
    setText(els.title, `Watching: ${scenario.name}${levelWords(msg.slots)}`);
    setText(els.role, held ? 'Your seat could not be claimed, so you are watching.' : 'You are watching: nothing you do steers.');
  }
  if (page.overlayOn) conn.send({ type: ClientMessage.Overlay, enabled: true });
  page.arena.resize();
}

/** The ladder level the session's guards play at, for its title ('' for none). */
function levelWords(slots) {
  const level = slots?.find((x) => x.level)?.level;
  return level ? `, the ${level} guards` : '';
}

/** Who a player is and what it is after, from the scenario's `players` and the welcome's `you`. */
export function roleSentence(players, you) {
  const label = playerLabel(
    players.map((p, slot) => ({ ...p, slot })),
    you.slot,
  );
  const aim = you.role === Role.Invader ? ': reach the green territory, or get as close as you can.' : ': capture the invader far from the territory.';
  return `You are ${label}, the ${you.role}${aim}`;
}

/** A session's status for a person: while waiting, for how many players (`welcome.slots`). */
export function statusWords(status, welcome) {
  if (status === SessionStatus.Waiting) {
    const open = (welcome?.slots ?? []).filter((x) => x.controller === ControllerLabel.Human && !x.connected).length;
    return open > 1 ? `waiting for ${open} players` : 'waiting for the players';
  }
  return status ?? '–';
}

// --- The end panel --------------------------------------------------------------------------

function showEnd(page) {
  const { els, game, conn } = page;
  const player = game.you.kind === Identity.Player;
  els.end.hidden = false;
  const buttons = h('p', { class: 'buttons' });
  if (player) {
    const again = rematchButton(conn, els.message);
    buttons.append(again, ' ');
    queueMicrotask(() => again.focus());
  }
  if (game.ended?.game) buttons.append(h('a', { class: 'button', href: href('replay', game.ended.game), id: 'watch-replay' }, 'Watch the replay'));
  replace(els.end, h('h2', {}, 'Game over'), endOutcome(game.ended, player ? game.you.role : null), player ? levelRecord(game) : [], buttons);
}

// Where this browser keeps its games' ratios, per level of the guards.
const RATIOS_KEY = 'territory.ratios';

/**
 * For an invader against a level of the default guards: this game's ratio to optimal play,
 * kept with this browser's past games at that level, and the best and median of them.
 */
function levelRecord(game) {
  const ended = game.ended;
  const level = game.welcome?.slots?.find((x) => x.level)?.level;
  if (!ended?.game || !level || game.you.role !== Role.Invader || !(ended.optimal_payoff > 0)) return [];
  const ratio = ended.payoff / ended.optimal_payoff;
  const history = recordRatio(remembered.get(RATIOS_KEY, {}), level, ended.game, ratio);
  remembered.set(RATIOS_KEY, history);
  const stats = ratioStats(history[level]);
  const pct = (r) => `${Math.round(100 * r)}%`;
  const past = stats && stats.n > 1 ? ` Your ${stats.n} games in this browser at this level: best ${pct(stats.best)}, median ${pct(stats.median)}.` : ' Your first game in this browser at this level.';
  return h('p', { id: 'level-record', 'data-level': level }, `Against the ${level} guards you got to ${pct(ratio)} of the distance an optimal invader is caught at (less is better; 0% is in).${past}`);
}

/** How the game ended, as a player of `role` reads it (null: a spectator), or only that it did. */
function endOutcome(ended, role) {
  if (!ended) return h('p', { class: 'outcome', id: 'outcome' }, 'This game is over.');
  return [
    h('p', { class: 'outcome', id: 'outcome', 'data-outcome': ended.outcome }, outcomeSentence(ended, role)),
    facts(['Payoff', h('dd', { id: 'payoff' }, fmt(ended.payoff))], ['Optimal payoff from this start', h('dd', { id: 'optimal-payoff' }, fmt(ended.optimal_payoff))]),
  ];
}

function rematchButton(conn, messageEl) {
  const again = h('button', { type: 'button', class: 'primary', id: 'play-again' }, 'Play again');
  again.addEventListener('click', () => {
    again.disabled = true;
    if (!conn.send({ type: ClientMessage.Rematch })) {
      again.disabled = false;
      setText(messageEl, 'Not connected: try again in a moment.');
    }
  });
  return again;
}

// --- Input ----------------------------------------------------------------------------------

function toggleOverlay(page) {
  const button = page.els.overlayButton;
  page.overlayOn = !page.overlayOn;
  button.setAttribute('aria-pressed', String(page.overlayOn));
  setText(button, page.overlayOn ? 'Hide optimal play (O)' : 'Show optimal play (O)');
  if (!page.overlayOn) page.overlay = null;
  page.conn.send({ type: ClientMessage.Overlay, enabled: page.overlayOn });
}

/** Keys, pointer and touch on the canvas set `page.steer` (a player's only); O toggles the overlay. */
function bindSteering(page, canvas) {
  const { held, steer } = page;
  return bindInput(canvas, {
    onSteer: held
      ? (keys) => {
          const heading = keysToHeading(keys);
          if (heading !== null) {
            steer.mode = 'keys';
            steer.keyHeading = heading;
          }
        }
      : undefined,
    onAim: held
      ? (px, py) => {
          if (!page.view) return;
          steer.mode = 'pointer';
          steer.aim = canvasToWorld(page.view, px, py);
        }
      : undefined,
    onKey(code) {
      if (code !== 'KeyO') return false;
      toggleOverlay(page);
      return true;
    },
  });
}

/**
 * The heading `steer` asks of player `me`: the last keys' heading, or toward the pointer (none
 * when the pointer is on the player); null for none.
 */
export function desiredHeading(steer, me) {
  if (steer.mode === 'keys') return steer.keyHeading;
  if (steer.mode === 'pointer' && steer.aim) {
    const [ax, ay] = steer.aim;
    if (Math.hypot(ax - me.x, ay - me.y) < AIM_DEAD_ZONE) return null;
    return headingToward(me, { x: ax, y: ay });
  }
  return null;
}

// --- One frame ------------------------------------------------------------------------------

function frame(page, nowMs) {
  const { scenario, starts, you, status } = page.game;
  if (!scenario) return;
  const sample = page.buffer.sample(page.clock.renderTime(nowMs / 1000));
  // Before the game's first state: where it starts (a rematch's status says where, for
  // starts drawn each game), else the scenario's starts.
  const players = sample?.players ?? startPlayers(scenario, starts);
  const time = sample?.time ?? 0;
  const me = you.kind === Identity.Player ? players[you.slot] : null;
  if (me && me.active && (status === SessionStatus.Running || status === SessionStatus.Countdown)) sendHeading(page, desiredHeading(page.steer, me), nowMs);
  page.view = page.debug.view = page.arena.draw({
    scenario,
    players,
    trail: (slot) => {
      const pts = page.trails.points(slot, time);
      const p = players[slot];
      if (p) pts.push({ x: p.x, y: p.y, age: 0 });
      return pts;
    },
    trailSpan: TRAIL_SECONDS,
    overlay: page.overlayOn ? page.overlay : null,
    you: me ? you.slot : null,
    aim: me && page.steer.mode === 'pointer' ? page.steer.aim : null,
  });
  setText(page.els.clock, `${fmt(time, 1)} s of ${fmt(scenario.time_limit, 0)} s`);
  setText(page.els.distance, distanceWords(players, scenario.territory));
  showCountdown(page.els.countdown, page.game, nowMs / 1000);
}

function sendHeading(page, heading, nowMs) {
  if (page.throttle.offer(heading, nowMs) && page.conn.send({ type: ClientMessage.Input, heading })) page.debug.sentHeading = heading;
}

/** Each invader's distance to the territory; with more than one, each after its label. */
export function distanceWords(players, territory) {
  const invaders = players.filter((p) => p.role === Role.Invader);
  return invaders
    .map((p) => {
      const d = fmt(distanceToTerritory(p.x, p.y, territory));
      return invaders.length > 1 ? `${playerLabel(players, p.slot)} ${d}` : d;
    })
    .join(', ');
}

/** Over the arena: the countdown (at `now`, seconds), or that the game waits for its players. */
function showCountdown(el, game, now) {
  const { status, countdown, you } = game;
  el.classList.toggle('small', status === SessionStatus.Waiting);
  if (status === SessionStatus.Countdown && countdown) {
    el.hidden = false;
    setText(el, countdownLabel(countdown.value, now - countdown.at));
  } else if (status === SessionStatus.Waiting) {
    el.hidden = false;
    setText(el, you.kind === Identity.Player ? 'Waiting for the other players…' : 'Waiting for the players…');
  } else {
    el.hidden = true;
  }
}
