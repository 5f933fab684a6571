//! Plain data and game logic of the client: buffering the server's states, interpolating them by
//! time, trails, replays, input throttling and the game's geometry. It must never touch the DOM,
//! the clock or the network: every time is an argument, so `node --test` can check it all.

import { ControllerKind, Identity, Outcome, Role, ServerMessage, SessionStatus, Start } from './words.js';

/** Wraps an angle to [-pi, pi), as the server does (`game::wrap_angle`). */
export function wrapAngle(a) {
  const TAU = 2 * Math.PI;
  if (a >= -Math.PI && a < Math.PI) return a;
  const w = a - TAU * Math.floor((a + Math.PI) / TAU);
  // Rounding can land exactly on +pi; the interval is half-open.
  return w >= Math.PI ? w - TAU : w;
}

/** Linear interpolation of two numbers. */
export function lerp(a, b, t) {
  return a + (b - a) * t;
}

/** Interpolates headings along the shorter arc, so 3.1 -> -3.1 passes through pi, not 0. */
export function lerpAngle(a, b, t) {
  return wrapAngle(a + wrapAngle(b - a) * t);
}

// ---------------------------------------------------------------------------------------------
// Geometry

/** The invader's payoff at (x, y): its distance to the territory's edge, 0 inside. */
export function distanceToTerritory(x, y, territory) {
  const [cx, cy] = territory.center;
  return Math.max(0, Math.hypot(x - cx, y - cy) - territory.radius);
}

/** The heading (radians from the x axis) from `from` toward `to`, both `{x, y}`. */
export function headingToward(from, to) {
  return Math.atan2(to.y - from.y, to.x - from.x);
}

/**
 * The Apollonius circle of a guard at `g` and an invader at `i` (`[x, y]` each) for the speed
 * ratio lambda = V_G / V_I (eqs. 29-30): the points the two reach at the same time. For
 * lambda = 1 it degenerates into the perpendicular bisector, returned as a line through the
 * midpoint with the unit normal pointing from the invader to the guard.
 */
export function apolloniusCircle(g, i, lambda) {
  const l2 = lambda * lambda;
  const d = Math.hypot(g[0] - i[0], g[1] - i[1]);
  if (Math.abs(1 - l2) < 1e-9) {
    const n = d > 0 ? [(g[0] - i[0]) / d, (g[1] - i[1]) / d] : [1, 0];
    return { kind: 'line', centre: [(g[0] + i[0]) / 2, (g[1] + i[1]) / 2], normal: n };
  }
  return {
    kind: 'circle',
    centre: [(g[0] - l2 * i[0]) / (1 - l2), (g[1] - l2 * i[1]) / (1 - l2)],
    radius: (lambda * d) / Math.abs(1 - l2),
  };
}

// ---------------------------------------------------------------------------------------------
// World <-> canvas

/**
 * How the arena fits a canvas of `width` x `height` pixels with `pad` pixels of margin: one
 * scale for both axes (the arena is drawn to scale), centred, and y pointing up as in the paper's
 * figures.
 */
export function makeView(arena, width, height, pad = 0) {
  const w = arena.x_max - arena.x_min;
  const h = arena.y_max - arena.y_min;
  const scale = Math.max(1e-9, Math.min((width - 2 * pad) / w, (height - 2 * pad) / h));
  return {
    scale,
    // Canvas x of world x_min and canvas y of world y_max (the top edge).
    left: (width - w * scale) / 2,
    top: (height - h * scale) / 2,
    arena,
    width,
    height,
  };
}

export function worldToCanvas(view, x, y) {
  return [view.left + (x - view.arena.x_min) * view.scale, view.top + (view.arena.y_max - y) * view.scale];
}

export function canvasToWorld(view, px, py) {
  return [view.arena.x_min + (px - view.left) / view.scale, view.arena.y_max - (py - view.top) / view.scale];
}

/** The arena-ratio size of a canvas that fits a `maxW` x `maxH` box (CSS pixels, rounded down). */
export function fitAspect(arena, maxW, maxH) {
  const ratio = (arena.x_max - arena.x_min) / (arena.y_max - arena.y_min);
  let w = maxW;
  let h = w / ratio;
  if (h > maxH) {
    h = maxH;
    w = h * ratio;
  }
  return [Math.max(1, Math.floor(w)), Math.max(1, Math.floor(h))];
}

// ---------------------------------------------------------------------------------------------
// Keyboard steering

/**
 * The keys that steer, by `KeyboardEvent.code` (the physical key, so WASD stays WASD on any
 * layout), each a direction in world coordinates: up is +y, the top of the picture.
 */
export const STEER_KEYS = {
  ArrowUp: [0, 1],
  KeyW: [0, 1],
  ArrowDown: [0, -1],
  KeyS: [0, -1],
  ArrowLeft: [-1, 0],
  KeyA: [-1, 0],
  ArrowRight: [1, 0],
  KeyD: [1, 0],
};

/**
 * The heading the held keys ask for: the sum of their directions, so two keys give the eight
 * compass directions. `null` when no steering key is held or the held ones cancel out (then the
 * previous heading holds, as it does on the server).
 */
export function keysToHeading(held) {
  let dx = 0;
  let dy = 0;
  // Two keys of one direction (ArrowUp and W) count once: a direction is held or not.
  const dirs = new Set();
  for (const code of held) {
    const d = STEER_KEYS[code];
    if (d) dirs.add(d.join(','));
  }
  for (const d of dirs) {
    const [x, y] = d.split(',').map(Number);
    dx += x;
    dy += y;
  }
  if (dx === 0 && dy === 0) return null;
  return Math.atan2(dy, dx);
}

/**
 * Decides when a desired heading goes to the server: only when it changed by more than
 * `epsilon` radians since the last one sent, and at most once per `minInterval` ms (the server
 * closes a client that sends over 120 messages a second; 30 a second is smooth enough at a
 * steering gain of 1 rad/s per rad). A change held back is sent by a later call.
 */
export class InputThrottle {
  constructor(minInterval = 1000 / 30, epsilon = 0.003) {
    this.minInterval = minInterval;
    this.epsilon = epsilon;
    this.lastSent = null;
    this.lastAt = -Infinity;
  }

  /** Whether `heading` should be sent at `nowMs`; records it as sent when so. */
  offer(heading, nowMs) {
    if (heading === null || !Number.isFinite(heading)) return false;
    if (this.lastSent !== null && Math.abs(wrapAngle(heading - this.lastSent)) <= this.epsilon) return false;
    if (nowMs - this.lastAt < this.minInterval) return false;
    this.lastSent = heading;
    this.lastAt = nowMs;
    return true;
  }

  /** Forget what was sent, so the next heading goes out (after a reconnect). */
  reset() {
    this.lastSent = null;
    this.lastAt = -Infinity;
  }
}

// ---------------------------------------------------------------------------------------------
// Live states

/**
 * Maps the server's game clock onto the local clock. A state stamped with game time `t` is
 * shown at local time offset + t / speed + delay: the offset is the smallest (least delayed)
 * arrival - t / speed seen so far, drifting slowly upward so a network that grows slower, or a
 * local clock that runs a little fast, is followed instead of starving the buffer.
 */
export class GameClock {
  constructor(speed = 1, delay = 0.06, resyncAfter = 0.5) {
    this.speed = speed;
    this.delay = delay;
    this.resyncAfter = resyncAfter;
    this.offset = null;
  }

  /** Notes that the state of game time `gameTime` arrived at local time `arrival` (seconds). */
  observe(gameTime, arrival) {
    const sample = arrival - gameTime / this.speed;
    // A state far later than the clock expects means the game clock stood still meanwhile (a
    // countdown after the state sent on connect, a tab in the background): start over from it.
    if (this.offset === null || sample < this.offset || sample > this.offset + this.resyncAfter) this.offset = sample;
    else this.offset += (sample - this.offset) * 0.002;
  }

  /** The game time to draw at local time `now` (seconds), or null before any state. */
  renderTime(now) {
    if (this.offset === null) return null;
    return (now - this.offset - this.delay) * this.speed;
  }

  reset() {
    this.offset = null;
  }
}

/**
 * The last states of a live session, in tick order, for interpolation. States older than
 * `horizon` game seconds behind the newest are dropped, and never more than `capacity` are
 * kept, so a tab left in the background does not grow without bound.
 */
export class StateBuffer {
  constructor(horizon = 2, capacity = 400) {
    this.horizon = horizon;
    this.capacity = capacity;
    this.states = [];
  }

  get latest() {
    return this.states.length ? this.states[this.states.length - 1] : null;
  }

  /**
   * Adds a state. A tick at or before the newest one starts a new game (a rematch, or a
   * reconnect that lost the thread): the buffer is emptied first. Returns true in that case.
   */
  push(state) {
    const last = this.latest;
    let restarted = false;
    if (last && state.tick <= last.tick) {
      // The same tick again (the state sent on reconnect) is not a new game.
      if (state.tick === last.tick && state.time === last.time) return false;
      this.states = [];
      restarted = true;
    }
    this.states.push(state);
    const oldest = state.time - this.horizon;
    let drop = 0;
    while (drop < this.states.length - 1 && this.states[drop].time < oldest) drop++;
    drop = Math.max(drop, this.states.length - this.capacity);
    if (drop > 0) this.states.splice(0, drop);
    return restarted;
  }

  clear() {
    this.states = [];
  }

  /**
   * The players at game time `t`: interpolated between the two states around it, the first
   * state before them and the last after them (no extrapolation: a late state makes the picture
   * wait, never guess). Returns `{time, players}` or null when empty.
   */
  sample(t) {
    const s = this.states;
    if (!s.length) return null;
    if (t === null || t >= s[s.length - 1].time) return { time: s[s.length - 1].time, players: s[s.length - 1].players };
    if (t <= s[0].time) return { time: s[0].time, players: s[0].players };
    // Binary search for the last state at or before t.
    let lo = 0;
    let hi = s.length - 1;
    while (hi - lo > 1) {
      const mid = (lo + hi) >> 1;
      if (s[mid].time <= t) lo = mid;
      else hi = mid;
    }
    const a = s[lo];
    const b = s[hi];
    const f = b.time > a.time ? (t - a.time) / (b.time - a.time) : 1;
    return { time: t, players: interpolatePlayers(a.players, b.players, f) };
  }
}

/** Interpolates two player lists of one game (same slots, same order). */
export function interpolatePlayers(pa, pb, f) {
  return pa.map((a, k) => {
    const b = pb[k] ?? a;
    return {
      slot: a.slot,
      role: a.role,
      x: lerp(a.x, b.x, f),
      y: lerp(a.y, b.y, f),
      heading: lerpAngle(a.heading, b.heading, f),
      // A player stops being active at the later state's tick, not halfway.
      active: f < 1 ? a.active : b.active,
    };
  });
}

/**
 * Each player's recent path, for drawing a trail that fades with age: points at least `spacing`
 * game seconds apart, and none older than `span` seconds behind the newest.
 */
export class Trails {
  constructor(span = 8, spacing = 0.05) {
    this.span = span;
    this.spacing = spacing;
    this.paths = new Map();
  }

  add(time, players) {
    for (const p of players) {
      let path = this.paths.get(p.slot);
      if (!path) this.paths.set(p.slot, (path = []));
      // Time going backwards is a new game: its trail starts afresh.
      if (path.length && time < path[path.length - 1].t) path.length = 0;
      const last = path[path.length - 1];
      // The tolerance keeps 0.05 s spacing at 0.05 s when the times are sums of 0.01 in floats.
      if (last && time - last.t < this.spacing - 1e-9) continue;
      // A captured or arrived player stands still: one point says so.
      if (last && !p.active && !last.active) continue;
      path.push({ t: time, x: p.x, y: p.y, active: p.active });
      let drop = 0;
      while (drop < path.length && path[drop].t < time - this.span) drop++;
      if (drop) path.splice(0, drop);
    }
  }

  /** The path of `slot` up to game time `t`, oldest first, each point with its `age`. */
  points(slot, t) {
    const path = this.paths.get(slot) ?? [];
    const out = [];
    for (const q of path) {
      if (q.t > t) break;
      if (q.t >= t - this.span) out.push({ x: q.x, y: q.y, age: t - q.t });
    }
    return out;
  }

  clear() {
    this.paths.clear();
  }
}

/** What a countdown shows `elapsed` seconds after a status said `countdown` seconds were left. */
export function countdownLabel(countdown, elapsed) {
  const left = countdown - elapsed;
  if (left > 0) return String(Math.ceil(left - 1e-9));
  return 'Go!';
}

// ---------------------------------------------------------------------------------------------
// Replays

/**
 * Playback of a stored trajectory (`frames[k][slot] = [x, y, heading, active]` at k * dt):
 * the position in game seconds, paused or playing at a speed, advanced by the caller.
 */
export class Replay {
  constructor(trajectory, roles) {
    this.dt = trajectory.dt;
    this.frames = trajectory.frames;
    this.roles = roles;
    this.t = 0;
    this.speed = 1;
    this.playing = false;
  }

  get duration() {
    return Math.max(0, (this.frames.length - 1) * this.dt);
  }

  /** Moves the position by `realSeconds` of wall time at the playback speed; stops at the end. */
  advance(realSeconds) {
    if (!this.playing) return;
    this.seek(this.t + realSeconds * this.speed);
    if (this.t >= this.duration) this.playing = false;
  }

  seek(t) {
    this.t = Math.min(this.duration, Math.max(0, t));
  }

  /** Play from the start again when at the end, else toggle. */
  toggle() {
    if (!this.playing && this.t >= this.duration) this.t = 0;
    this.playing = !this.playing;
  }

  /** The players at the current position, interpolated between the two frames around it. */
  players(t = this.t) {
    const n = this.frames.length;
    if (!n) return [];
    const pos = Math.min(n - 1, Math.max(0, t / this.dt));
    const k = Math.min(n - 1, Math.floor(pos));
    const f = pos - k;
    const toPlayers = (frame) =>
      frame.map(([x, y, heading, active], slot) => ({ slot, role: this.roles[slot], x, y, heading, active: !!active }));
    const a = toPlayers(this.frames[k]);
    if (k === n - 1 || f === 0) return a;
    return interpolatePlayers(a, toPlayers(this.frames[k + 1]), f);
  }

  /** Each slot's path over the last `span` seconds before `t`, one point per `step` frames. */
  trail(slot, span = 8, step = 5, t = this.t) {
    const out = [];
    const end = Math.min(this.frames.length - 1, Math.floor(t / this.dt));
    const start = Math.max(0, Math.ceil((t - span) / this.dt));
    for (let k = start; k <= end; k += step) {
      const [x, y] = this.frames[k][slot];
      out.push({ x, y, age: t - k * this.dt });
    }
    const now = this.players(t)[slot];
    if (now) out.push({ x: now.x, y: now.y, age: 0 });
    return out;
  }
}

// ---------------------------------------------------------------------------------------------
// Charts

/** Round axis bounds and tick step covering [lo, hi] with about `n` ticks. */
export function niceScale(lo, hi, n = 5) {
  if (!Number.isFinite(lo) || !Number.isFinite(hi)) return { lo: 0, hi: 1, step: 0.2 };
  if (hi - lo < 1e-9) {
    lo -= 0.5;
    hi += 0.5;
  }
  const raw = (hi - lo) / n;
  const mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((s) => s >= raw);
  return { lo: Math.floor(lo / step) * step, hi: Math.ceil(hi / step) * step, step };
}

// ---------------------------------------------------------------------------------------------
// Words

/** A sentence on how a game ended, as a player of `role` (or a spectator, role null) reads it. */
export function outcomeSentence(ended, role) {
  const pay = ended.payoff.toFixed(2);
  const opt = ended.optimal_payoff.toFixed(2);
  const what = {
    [Outcome.Captured]: 'The invader was captured',
    [Outcome.Reached]: 'The invader reached the territory',
    [Outcome.Mixed]: 'Some invaders were captured, others reached the territory',
    [Outcome.Timeout]: 'Time ran out',
  }[ended.outcome] ?? `The game ended (${ended.outcome})`;
  // Optimal play is measured from the start this very game had, drawn or the paper's.
  const optimal = `optimal play from this start reaches ${opt}`;
  let versus = `the payoff was ${pay}; ${optimal}`;
  if (role === Role.Invader) versus = `you reached ${pay}; ${optimal}`;
  if (role === Role.Guard) versus = `you kept the invader at ${pay}; ${optimal}`;
  let verdict = '';
  const diff = ended.payoff - ended.optimal_payoff;
  if (role && Math.abs(diff) >= 0.005) {
    // The invader wants a small payoff, the guards a large one.
    const better = role === Role.Invader ? diff < 0 : diff > 0;
    verdict = better ? ' Better than optimal play!' : ` ${Math.abs(diff).toFixed(2)} worse than optimal play.`;
  }
  return `${what} after ${ended.time.toFixed(1)} s: ${versus}.${verdict}`;
}

// ---------------------------------------------------------------------------------------------
// Sessions

/**
 * The `slots` of `POST /api/sessions` for a scenario's `players`: a slot with a policy in
 * `policyBySlot` plays it (FACL, learning when `learn` says so), a slot in `humanSlots` is
 * human, and every other slot plays the Apollonius policy.
 */
export function slotsFor(players, policyBySlot = {}, humanSlots = new Set(), learn = {}) {
  return players.map((p, slot) => {
    const policy = policyBySlot[slot];
    if (policy) return learn[slot] ? { kind: ControllerKind.Facl, policy, learn: true } : { kind: ControllerKind.Facl, policy };
    if (humanSlots.has(slot)) return { kind: ControllerKind.Human };
    return { kind: ControllerKind.Apollonius };
  });
}

/** The slots of every player of `role`. */
export function slotsOfRole(players, role) {
  return players.flatMap((p, slot) => (p.role === role ? [slot] : []));
}

/**
 * Where a session's games may start (`CreateSession.start`), in the lobby's order: the
 * scenario's test start (the paper's, and the server's default), a start drawn for each game
 * from the training regions, or one drawn across the whole arena.
 */
export const START_CHOICES = [
  { value: Start.Scenario, label: 'the paper’s start' },
  { value: Start.Regions, label: 'a new start each game' },
  { value: Start.Arena, label: 'anywhere' },
];

/** The lobby's choice before anyone picks one: a new start each game. */
export const DEFAULT_START = Start.Regions;

/**
 * A `CreateSession` body with where its games start: `start` (one of START_CHOICES' values)
 * and `startSeed` (the seed of drawn starts) go in when given; without them the body is left
 * as it is, and the server starts every game from the scenario's test start.
 */
export function withStart(body, { start, startSeed } = {}) {
  const out = { ...body };
  if (start) out.start = start;
  if (startSeed !== undefined && startSeed !== null) out.start_seed = startSeed;
  return out;
}

/**
 * The players to draw before a game's first state: at `starts` (one `{x, y, heading}` per slot,
 * the welcome's or a rematch's status's, for a start drawn each game), else at the scenario's own
 * starts.
 */
export function startPlayers(scenario, starts) {
  return scenario.players.map((p, slot) => {
    const s = starts?.[slot] ?? p.start;
    return { slot, role: p.role, x: s.x, y: s.y, heading: s.heading, active: true };
  });
}

/**
 * A live game as the page knows it, before any message: no welcome, watching. `starts` is the
 * current game's start, one pose per slot, once a message said it.
 */
export function initialGame() {
  return { welcome: null, scenario: null, starts: null, you: { kind: Identity.Spectator }, status: null, countdown: null, ended: null, overlay: null, error: null, reset: null, end: false };
}

function withStatus(g, s) {
  const next = { ...g, status: s };
  if (s !== SessionStatus.Countdown) next.countdown = s === SessionStatus.Waiting ? null : g.countdown;
  if (g.status === SessionStatus.Ended && (s === SessionStatus.Countdown || s === SessionStatus.Running)) {
    // A rematch: the old game's picture, outcome and messages go.
    next.ended = null;
    next.error = null;
    next.reset = 'game';
  }
  if (s === SessionStatus.Ended && !next.ended) next.end = true;
  return next;
}

/**
 * The live game's lifecycle as a pure function: the state after server message `msg`
 * (docs/protocol.md) arrives at `now` (seconds). `reset` says what the page must clear
 * (`'connection'` after a welcome: buffers and clock; `'game'` after a rematch: the old game's
 * picture and end panel); `end` that the end panel must be drawn.
 */
export function apply(g, msg, now) {
  const next = { ...g, reset: null, end: false };
  switch (msg.type) {
    case ServerMessage.Welcome:
      // A server before drawn starts sent none: its scenario's starts are the game's.
      next.starts = msg.starts?.length ? msg.starts : null;
      return withStatus({ ...next, welcome: msg, scenario: msg.scenario, you: msg.you, reset: 'connection' }, msg.status);
    case ServerMessage.Status:
      if (msg.status === SessionStatus.Countdown) next.countdown = { value: msg.countdown ?? 0, at: now };
      // A rematch's status says where the new game starts.
      if (msg.starts?.length) next.starts = msg.starts;
      return withStatus(next, msg.status);
    case ServerMessage.State:
      next.overlay = msg.overlay ?? null;
      return msg.status !== g.status ? withStatus(next, msg.status) : next;
    case ServerMessage.Ended:
      return { ...withStatus({ ...next, ended: msg }, SessionStatus.Ended), end: true };
    case ServerMessage.Error:
      return { ...next, error: `${msg.message} (${msg.code})` };
    default:
      return next;
  }
}

/**
 * One line on how the default guards fare, from the panel the server measured when it chose
 * them (`DefaultGuards.panel`); '' when it did not. A ratio is the guards' payoff over optimal
 * guards' from the same starts: 100% is as good as optimal, 0% lets the invader in. The starts
 * are drawn in the training regions and, when the panel has them (`arena_vs_*`), as many across
 * the whole arena.
 */
export function guardsFare(panel) {
  if (!panel || panel.vs_optimal == null || panel.vs_straight == null) return '';
  const pct = (r) => `${Math.round(100 * r)}%`;
  const arena = panel.arena_vs_optimal != null && panel.arena_vs_straight != null ? `, and at ${pct(panel.arena_vs_optimal)} and ${pct(panel.arena_vs_straight)} from anywhere in the arena` : '';
  return `How they fare (${panel.starts} seeded starts): an optimal invader is caught at ${pct(panel.vs_optimal)} of the distance optimal guards would keep it at, one running straight for the territory at ${pct(panel.vs_straight)} (from the training regions)${arena}.`;
}

/** The levels of `GET /api/policies/default` (`DefaultGuards`), the strongest first; an older
 * server's one pair as one level. */
export function guardLevels(defaults) {
  if (defaults?.levels?.length) return defaults.levels;
  if (!defaults?.policies?.length) return [];
  return [{ name: 'default', title: 'the server’s learned guards', strongest: true, policies: defaults.policies, panel: defaults.panel }];
}

/** A level in a line: its name, how it was trained and how it fares against an optimal invader. */
export function levelLine(level) {
  const p = level.panel;
  const pct = (r) => (r == null ? 'n/a' : `${Math.round(100 * r)}%`);
  const fare = p ? `: against an optimal invader ${pct(p.test_vs_optimal)} of optimal from the paper’s start, ${pct(p.vs_optimal)} from the training regions, ${pct(p.arena_vs_optimal)} from anywhere` : '';
  return `${level.name} (${level.title})${fare}`;
}

/** How many ratios a browser keeps per level. */
export const KEPT_RATIOS = 200;

/**
 * `history` (`{ [level]: [{ game, ratio }] }`, this browser's) with the game `game` at `level`
 * added (once: a game already there is not counted twice), the oldest dropped past
 * [`KEPT_RATIOS`].
 */
export function recordRatio(history, level, game, ratio) {
  const kept = history?.[level] ?? [];
  if (!Number.isFinite(ratio) || kept.some((r) => r.game === game)) return history ?? {};
  return { ...history, [level]: [...kept, { game, ratio }].slice(-KEPT_RATIOS) };
}

/**
 * The invader's best (smallest: nearest the territory, relative to optimal play) and median
 * ratio of payoff to the optimal payoff over `entries`, and how many; null with none.
 */
export function ratioStats(entries) {
  const xs = (entries ?? []).map((e) => e.ratio).filter(Number.isFinite).sort((a, b) => a - b);
  if (!xs.length) return null;
  const mid = Math.floor(xs.length / 2);
  const median = xs.length % 2 ? xs[mid] : (xs[mid - 1] + xs[mid]) / 2;
  return { best: xs[0], median, n: xs.length };
}

/**
 * One line of a guard pair's panel (`GET /api/policies/panel`): its ratio to optimal play
 * against each invader over the seeded starts (and from the test start), and its robustness,
 * the smallest of them all.
 */
export function panelLine(report) {
  const pct = (r) => (r == null ? 'n/a' : `${Math.round(100 * r)}%`);
  const rows = report.rows.map((r) => `${r.invader} ${pct(r.starts?.ratio)} (test start ${pct(r.test_ratio)})`);
  const n = report.rows.find((r) => r.starts)?.starts?.n;
  return `Against ${n ?? 0} seeded starts: ${rows.join(', ')}; robustness ${pct(report.robustness)}.`;
}
