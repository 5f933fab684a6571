// Unit tests of the client's pure core (web/js/state.js): run with `node --test web/tests`.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import {
  apply,
  recordRatio,
  ratioStats,
  KEPT_RATIOS,
  guardLevels,
  levelLine,
  initialGame,
  wrapAngle,
  lerpAngle,
  distanceToTerritory,
  headingToward,
  apolloniusCircle,
  makeView,
  worldToCanvas,
  canvasToWorld,
  fitAspect,
  keysToHeading,
  InputThrottle,
  GameClock,
  StateBuffer,
  Trails,
  countdownLabel,
  Replay,
  niceScale,
  outcomeSentence,
  slotsFor,
  slotsOfRole,
  START_CHOICES,
  DEFAULT_START,
  withStart,
  startPlayers,
} from '../js/state.js';

const { PI } = Math;
const close = (a, b, tol = 1e-9, msg = '') => assert.ok(Math.abs(a - b) <= tol, `${msg} ${a} is not within ${tol} of ${b}`);

function st(tick, players, dt = 0.01) {
  return { type: 'state', tick, time: tick * dt, status: 'running', players };
}
function pl(slot, x, y, heading, active = true, role = 'invader') {
  return { slot, role, x, y, heading, active };
}

test('wrapAngle maps onto [-pi, pi) like the server', () => {
  close(wrapAngle(0), 0);
  close(wrapAngle(PI), -PI);
  close(wrapAngle(-PI), -PI);
  close(wrapAngle(3 * PI), -PI);
  close(wrapAngle(7), 7 - 2 * PI);
  close(wrapAngle(-7), -7 + 2 * PI);
  close(wrapAngle(1.5), 1.5);
});

test('lerpAngle takes the short way across the +-pi wrap', () => {
  // 3.0 to -3.0 is 0.283 rad through pi, not 6 rad through 0.
  const mid = lerpAngle(3.0, -3.0, 0.5);
  close(Math.abs(mid), PI, 1e-9, 'midpoint');
  close(lerpAngle(3.0, -3.0, 0.25), 3.0 + (2 * PI - 6) / 4, 1e-12);
  close(lerpAngle(-3.0, 3.0, 0.25), -3.0 - (2 * PI - 6) / 4, 1e-12);
  // Away from the wrap it is plain linear interpolation.
  close(lerpAngle(0.2, 1.0, 0.5), 0.6, 1e-12);
  close(lerpAngle(1, 2, 0), 1, 1e-12);
  close(lerpAngle(1, 2, 1), 2, 1e-12);
});

test('distance to the territory is measured to its edge and is 0 inside', () => {
  const territory = { center: [22, 8], radius: 3 };
  // The invader's test start of paper-two-guards.
  close(distanceToTerritory(5, 25, territory), Math.hypot(17, 17) - 3, 1e-12);
  close(distanceToTerritory(22, 13, territory), 2, 1e-12);
  assert.equal(distanceToTerritory(23, 9, territory), 0);
  assert.equal(distanceToTerritory(22, 8, territory), 0);
});

test('headingToward points from one point to another', () => {
  close(headingToward({ x: 0, y: 0 }, { x: 1, y: 1 }), PI / 4);
  close(headingToward({ x: 0, y: 0 }, { x: -1, y: 0 }), PI);
  close(headingToward({ x: 5, y: 25 }, { x: 22, y: 8 }), -PI / 4);
  close(headingToward({ x: 2, y: 2 }, { x: 2, y: -5 }), -PI / 2);
});

test('Apollonius circle: centre (G - l^2 I)/(1 - l^2), radius l|G-I|/|1-l^2|', () => {
  // A case worked by hand: G = (0, 0), I = (4, 0), lambda = 1/2 -> centre (-4/3, 0), radius 8/3.
  const c = apolloniusCircle([0, 0], [4, 0], 0.5);
  assert.equal(c.kind, 'circle');
  close(c.centre[0], -4 / 3, 1e-12);
  close(c.centre[1], 0, 1e-12);
  close(c.radius, 8 / 3, 1e-12);

  // The paper's speeds: lambda = 1 / 1.3. Every point of the circle is reached by both at
  // the same time: |PG| = lambda |PI|.
  const g = [5, 5];
  const i = [5, 25];
  const lambda = 1 / 1.3;
  const a = apolloniusCircle(g, i, lambda);
  const l2 = lambda * lambda;
  close(a.centre[0], 5, 1e-12);
  close(a.centre[1], (5 - l2 * 25) / (1 - l2), 1e-12);
  close(a.radius, (lambda * 20) / (1 - l2), 1e-12);
  for (let k = 0; k < 12; k++) {
    const t = (k * 2 * PI) / 12;
    const p = [a.centre[0] + a.radius * Math.cos(t), a.centre[1] + a.radius * Math.sin(t)];
    const ratio = Math.hypot(p[0] - g[0], p[1] - g[1]) / Math.hypot(p[0] - i[0], p[1] - i[1]);
    close(ratio, lambda, 1e-9, `angle ${t}`);
  }
  // The guard is inside its circle, the invader outside.
  assert.ok(Math.hypot(g[0] - a.centre[0], g[1] - a.centre[1]) < a.radius);
  assert.ok(Math.hypot(i[0] - a.centre[0], i[1] - a.centre[1]) > a.radius);
});

test('Apollonius circle at equal speeds is the perpendicular bisector', () => {
  const c = apolloniusCircle([0, 0], [4, 2], 1);
  assert.equal(c.kind, 'line');
  assert.deepEqual(c.centre, [2, 1]);
  close(c.normal[0], -4 / Math.hypot(4, 2), 1e-12);
  close(c.normal[1], -2 / Math.hypot(4, 2), 1e-12);
});

test('world <-> canvas: to scale, y up, centred, and inverse of each other', () => {
  const arena = { x_min: 0, x_max: 30, y_min: 0, y_max: 30 };
  const v = makeView(arena, 300, 300, 0);
  close(v.scale, 10);
  assert.deepEqual(worldToCanvas(v, 0, 0), [0, 300]);
  assert.deepEqual(worldToCanvas(v, 30, 30), [300, 0]);
  assert.deepEqual(worldToCanvas(v, 22, 8), [220, 220]);
  // A wide canvas: the square arena is centred with 50 px on each side.
  const w = makeView(arena, 400, 300, 0);
  close(w.scale, 10);
  assert.deepEqual(worldToCanvas(w, 0, 30), [50, 0]);
  // Padding shrinks the scale: (300 - 2 * 6) / 30.
  const p = makeView(arena, 300, 300, 6);
  close(p.scale, 9.6, 1e-12);
  assert.deepEqual(worldToCanvas(p, 0, 30), [6, 6]);
  // An arena that does not start at 0.
  const off = makeView({ x_min: -10, x_max: 10, y_min: 5, y_max: 15 }, 200, 100, 0);
  close(off.scale, 10);
  assert.deepEqual(worldToCanvas(off, -10, 15), [0, 0]);
  assert.deepEqual(worldToCanvas(off, 10, 5), [200, 100]);
  for (const [x, y] of [[3.3, 7.7], [-9, 14], [0, 10]]) {
    const [px, py] = worldToCanvas(off, x, y);
    const [bx, by] = canvasToWorld(off, px, py);
    close(bx, x, 1e-12);
    close(by, y, 1e-12);
  }
});

test('fitAspect keeps the arena ratio inside a box', () => {
  const square = { x_min: 0, x_max: 30, y_min: 0, y_max: 30 };
  assert.deepEqual(fitAspect(square, 800, 500), [500, 500]);
  assert.deepEqual(fitAspect(square, 320, 900), [320, 320]);
  const wide = { x_min: 0, x_max: 40, y_min: 0, y_max: 20 };
  assert.deepEqual(fitAspect(wide, 300, 500), [300, 150]);
  assert.deepEqual(fitAspect(wide, 1000, 200), [400, 200]);
});

test('keys give the eight compass directions, up being +y', () => {
  close(keysToHeading(new Set(['ArrowUp'])), PI / 2);
  close(keysToHeading(new Set(['KeyW'])), PI / 2);
  close(keysToHeading(new Set(['ArrowRight'])), 0);
  close(keysToHeading(new Set(['KeyD'])), 0);
  close(keysToHeading(new Set(['ArrowLeft'])), PI);
  close(keysToHeading(new Set(['KeyS'])), -PI / 2);
  close(keysToHeading(new Set(['ArrowDown', 'ArrowRight'])), -PI / 4);
  close(keysToHeading(new Set(['KeyW', 'KeyA'])), (3 * PI) / 4);
  close(keysToHeading(new Set(['ArrowDown', 'KeyA'])), (-3 * PI) / 4);
  // The same direction on two keys counts once: still straight up, not a longer up.
  close(keysToHeading(new Set(['ArrowUp', 'KeyW', 'ArrowRight'])), PI / 4);
  // Opposites cancel; three keys leave the odd one out.
  assert.equal(keysToHeading(new Set(['ArrowLeft', 'ArrowRight'])), null);
  close(keysToHeading(new Set(['ArrowLeft', 'ArrowRight', 'ArrowUp'])), PI / 2);
  assert.equal(keysToHeading(new Set()), null);
  assert.equal(keysToHeading(new Set(['KeyQ', 'Space'])), null);
});

test('the input throttle sends changes only, at most every 1/30 s', () => {
  const t = new InputThrottle(1000 / 30, 0.003);
  assert.equal(t.offer(0, 0), true);
  assert.equal(t.offer(0.5, 10), false, 'too soon');
  assert.equal(t.offer(0.5, 34), true, 'after 1/30 s');
  assert.equal(t.offer(0.501, 100), false, 'unchanged within epsilon');
  assert.equal(t.offer(0.6, 100), true);
  assert.equal(t.offer(null, 1000), false);
  assert.equal(t.offer(Number.NaN, 1000), false);
  // Across the wrap, pi - 0.001 and -pi + 0.001 are 0.002 apart: no change.
  const w = new InputThrottle(0, 0.003);
  assert.equal(w.offer(PI - 0.001, 0), true);
  assert.equal(w.offer(-PI + 0.001, 1), false);
  assert.equal(w.offer(-PI + 0.01, 2), true);
  // After a reset the same heading goes out again (a reconnected socket needs it).
  w.reset();
  assert.equal(w.offer(-PI + 0.01, 3), true);
});

test('game clock: earliest arrival wins, delay and speed apply, a long gap resyncs', () => {
  const c = new GameClock(1, 0.05);
  assert.equal(c.renderTime(1), null);
  c.observe(0.0, 10.02);
  c.observe(0.01, 10.01 + 0.0);
  // Second state arrived with less delay: offset 10.0.
  close(c.offset, 10.0, 1e-12);
  close(c.renderTime(10.1), 0.05, 1e-12);
  // A slower arrival only nudges the offset up.
  c.observe(0.02, 10.05);
  assert.ok(c.offset > 10.0 && c.offset < 10.001, `${c.offset}`);
  // States 5 s late after a countdown: the clock starts over from them.
  c.observe(0.03, 15.03);
  close(c.offset, 15.0, 1e-12);
  close(c.renderTime(15.1), 0.05, 1e-12);
  // At speed 2 a real second shows two game seconds.
  const f = new GameClock(2, 0.05);
  f.observe(1.0, 10);
  close(f.renderTime(10), (10 - 9.5 - 0.05) * 2, 1e-12);
  close(f.renderTime(11) - f.renderTime(10), 2, 1e-12);
});

test('state buffer interpolates positions and headings by time', () => {
  const b = new StateBuffer(2, 400);
  b.push(st(1, [pl(0, 0, 0, 3.1), pl(1, 10, 10, 0, true, 'guard')]));
  b.push(st(2, [pl(0, 1, 2, -3.1), pl(1, 10, 11, 1, true, 'guard')]));
  b.push(st(3, [pl(0, 2, 4, -3.0), pl(1, 10, 12, 2, true, 'guard')]));
  const s = b.sample(0.015);
  close(s.time, 0.015, 1e-12);
  close(s.players[0].x, 0.5, 1e-9);
  close(s.players[0].y, 1.0, 1e-9);
  // Halfway between 3.1 and -3.1 through pi, not through 0.
  close(Math.abs(s.players[0].heading), PI, 1e-9);
  close(s.players[1].y, 10.5, 1e-9);
  close(s.players[1].heading, 0.5, 1e-9);
  const q = b.sample(0.0275);
  close(q.players[0].x, 1.75, 1e-9);
  close(q.players[1].heading, 1.75, 1e-9);
  // Before the first state and after the last the picture holds, it never extrapolates.
  assert.equal(b.sample(0).players[0].x, 0);
  assert.equal(b.sample(0.5).players[0].x, 2);
  assert.equal(b.sample(null).players[0].x, 2);
  close(b.sample(0.5).time, 0.03, 1e-12);
});

test('state buffer: a player turns inactive at the state that says so', () => {
  const b = new StateBuffer();
  b.push(st(1, [pl(0, 0, 0, 0, true)]));
  b.push(st(2, [pl(0, 1, 0, 0, false)]));
  assert.equal(b.sample(0.015).players[0].active, true);
  assert.equal(b.sample(0.02).players[0].active, false);
});

test('state buffer drops states older than its horizon and beyond its capacity', () => {
  const b = new StateBuffer(0.1, 400);
  for (let k = 1; k <= 100; k++) b.push(st(k, [pl(0, k, 0, 0)]));
  const times = b.states.map((s) => s.time);
  assert.ok(times[0] >= 1.0 - 0.1 - 1e-9, `oldest ${times[0]}`);
  assert.equal(b.states.length, 11);
  assert.equal(b.latest.tick, 100);
  const c = new StateBuffer(100, 5);
  for (let k = 1; k <= 50; k++) c.push(st(k, [pl(0, k, 0, 0)]));
  assert.deepEqual(c.states.map((s) => s.tick), [46, 47, 48, 49, 50]);
});

test('state buffer: an earlier tick starts a new game, a repeated one is ignored', () => {
  const b = new StateBuffer();
  b.push(st(10, [pl(0, 1, 0, 0)]));
  b.push(st(11, [pl(0, 2, 0, 0)]));
  assert.equal(b.push(st(11, [pl(0, 2, 0, 0)])), false);
  assert.equal(b.states.length, 2);
  assert.equal(b.push(st(1, [pl(0, 5, 25, 0)])), true);
  assert.equal(b.states.length, 1);
  assert.equal(b.sample(0.5).players[0].x, 5);
});

test('trails keep spaced points of the last span seconds, and restart with a new game', () => {
  const t = new Trails(1, 0.05);
  for (let k = 0; k <= 300; k++) t.add(k * 0.01, [pl(0, k, 0, 0)]);
  const pts = t.points(0, 3.0);
  assert.ok(pts.length >= 19 && pts.length <= 21, `${pts.length} points`);
  assert.ok(pts.every((p) => p.age <= 1 + 1e-9));
  assert.ok(pts[0].age > pts[pts.length - 1].age, 'oldest first');
  // Points after the drawn time are not shown yet.
  assert.ok(t.points(0, 2.5).every((p) => p.x <= 250));
  t.add(0, [pl(0, 99, 99, 0)]);
  assert.deepEqual(t.points(0, 0).map((p) => [p.x, p.y]), [[99, 99]]);
});

test('countdown shows 3, 2, 1 and then Go', () => {
  assert.equal(countdownLabel(3, 0), '3');
  assert.equal(countdownLabel(3, 0.5), '3');
  assert.equal(countdownLabel(3, 1.2), '2');
  assert.equal(countdownLabel(3, 2.9), '1');
  assert.equal(countdownLabel(3, 3.0), 'Go!');
  assert.equal(countdownLabel(2.5, 0), '3');
});

test('replay interpolates frames, plays at a speed and stops at the end', () => {
  const r = new Replay(
    {
      dt: 0.5,
      frames: [
        [[0, 0, 3.0, 1], [10, 10, 0, 1]],
        [[1, 2, -3.0, 1], [10, 11, 0, 1]],
        [[2, 4, -3.0, 0], [10, 12, 0, 1]],
      ],
    },
    ['invader', 'guard'],
  );
  close(r.duration, 1.0);
  const p = r.players(0.25);
  close(p[0].x, 0.5, 1e-12);
  close(p[0].y, 1.0, 1e-12);
  close(Math.abs(p[0].heading), PI, 1e-9);
  assert.equal(p[0].role, 'invader');
  assert.equal(p[1].role, 'guard');
  assert.equal(r.players(1.0)[0].active, false);
  assert.equal(r.players(0.75)[0].active, true);
  r.advance(1);
  assert.equal(r.t, 0, 'paused does not move');
  r.speed = 2;
  r.toggle();
  r.advance(0.25);
  close(r.t, 0.5, 1e-12);
  r.advance(10);
  close(r.t, 1.0, 1e-12);
  assert.equal(r.playing, false, 'stops at the end');
  r.toggle();
  assert.equal(r.t, 0, 'play at the end starts over');
  assert.equal(r.playing, true);
  r.seek(-3);
  assert.equal(r.t, 0);
  r.seek(0.6);
  const trail = r.trail(0, 8, 1);
  assert.deepEqual(trail.map((q) => q.x), [0, 1, 1.2]);
});

test('nice axis scales', () => {
  // At most n steps: 5.3 / 5 = 1.06 rounds up to a step of 2.
  assert.deepEqual(niceScale(0, 5.3, 5), { lo: 0, hi: 6, step: 2 });
  assert.deepEqual(niceScale(0, 5.3, 6), { lo: 0, hi: 6, step: 1 });
  assert.deepEqual(niceScale(1, 500, 6), { lo: 0, hi: 500, step: 100 });
  const s = niceScale(4, 4, 5);
  assert.ok(s.lo < 4 && s.hi > 4);
});

test('outcome sentences compare the payoff with optimal play', () => {
  const ended = { outcome: 'captured', payoff: 6.1, optimal_payoff: 5.17, time: 12.4 };
  const inv = outcomeSentence(ended, 'invader');
  assert.match(inv, /^The invader was captured after 12\.4 s/);
  assert.match(inv, /you reached 6\.10; optimal play from this start reaches 5\.17/);
  assert.match(inv, /0\.93 worse than optimal play/);
  assert.match(outcomeSentence(ended, 'guard'), /Better than optimal play/);
  assert.match(outcomeSentence({ ...ended, outcome: 'reached', payoff: 0 }, null), /reached the territory.*payoff was 0\.00/);
});

test('session slots from policies and human seats', () => {
  const players = [{ role: 'guard' }, { role: 'guard' }, { role: 'invader' }];
  assert.deepEqual(slotsOfRole(players, 'guard'), [0, 1]);
  assert.deepEqual(slotsFor(players, { 0: 'p-1', 1: 'p-2' }, new Set([2])), [
    { kind: 'facl', policy: 'p-1' },
    { kind: 'facl', policy: 'p-2' },
    { kind: 'human' },
  ]);
  assert.deepEqual(slotsFor(players, { 2: 'p-3' }, new Set([0]), { 2: true }), [
    { kind: 'human' },
    { kind: 'apollonius' },
    { kind: 'facl', policy: 'p-3', learn: true },
  ]);
});

test('the live game: welcome, countdown, running, ended, rematch, as a pure reducer', () => {
  const welcome = { type: 'welcome', status: 'waiting', scenario: { name: 'paper-two-guards' }, you: { kind: 'player', slot: 2, role: 'invader' }, speed: 1 };
  let g = apply(initialGame(), welcome, 0);
  assert.equal(g.status, 'waiting');
  assert.equal(g.reset, 'connection');
  assert.deepEqual(g.you, welcome.you);
  g = apply(g, { type: 'status', status: 'countdown', countdown: 3 }, 10);
  assert.deepEqual(g.countdown, { value: 3, at: 10 });
  assert.equal(g.reset, null);
  g = apply(g, { type: 'state', status: 'running', time: 0, players: [] }, 13);
  assert.equal(g.status, 'running');
  const ended = { type: 'ended', outcome: 'captured', payoff: 6.1, optimal_payoff: 5.17, time: 12.4 };
  g = apply(g, ended, 25);
  assert.equal(g.status, 'ended');
  assert.equal(g.end, true);
  assert.equal(g.ended, ended);
  // A repeated status is no news; the end panel is not drawn again.
  g = apply(g, { type: 'status', status: 'ended' }, 26);
  assert.equal(g.end, false);
  assert.equal(g.ended, ended);
  // A rematch clears the old game.
  g = apply(g, { type: 'status', status: 'countdown', countdown: 3 }, 30);
  assert.equal(g.reset, 'game');
  assert.equal(g.ended, null);
  assert.equal(g.status, 'countdown');
});

test('the live game: the start poses of the welcome and of a rematch\'s status', () => {
  const a = [{ x: 5, y: 5, heading: 0 }, { x: 25, y: 25, heading: 1 }];
  const b = [{ x: 7, y: 3, heading: -1 }, { x: 2, y: 28, heading: 2 }];
  const welcome = { type: 'welcome', status: 'running', scenario: { name: 'paper-one-guard' }, you: { kind: 'spectator' }, starts: a };
  let g = apply(initialGame(), welcome, 0);
  assert.equal(initialGame().starts, null);
  assert.deepEqual(g.starts, a);
  // Statuses and states without starts keep them.
  g = apply(g, { type: 'state', status: 'running', time: 0, players: [] }, 1);
  g = apply(g, { type: 'ended', outcome: 'captured', payoff: 6.1, optimal_payoff: 5.17, time: 12.4 }, 2);
  g = apply(g, { type: 'status', status: 'ended' }, 3);
  assert.deepEqual(g.starts, a);
  // The rematch's status carries the new game's start.
  g = apply(g, { type: 'status', status: 'countdown', countdown: 3, starts: b }, 4);
  assert.equal(g.reset, 'game');
  assert.deepEqual(g.starts, b);
  g = apply(g, { type: 'status', status: 'running' }, 7);
  assert.deepEqual(g.starts, b);
  // A welcome from a server that sends no starts leaves the scenario's.
  assert.equal(apply(g, { ...welcome, starts: undefined }, 8).starts, null);
  assert.equal(apply(g, { ...welcome, starts: [] }, 8).starts, null);
});

test('players before the first state stand at the game\'s start, else the scenario\'s', () => {
  const scenario = {
    players: [
      { role: 'guard', start: { x: 5, y: 5, heading: 0 } },
      { role: 'invader', start: { x: 5, y: 25, heading: 0 } },
    ],
  };
  assert.deepEqual(startPlayers(scenario, null), [
    { slot: 0, role: 'guard', x: 5, y: 5, heading: 0, active: true },
    { slot: 1, role: 'invader', x: 5, y: 25, heading: 0, active: true },
  ]);
  assert.deepEqual(startPlayers(scenario, [{ x: 12, y: 9, heading: -2 }, { x: 28.5, y: 1, heading: 3 }]), [
    { slot: 0, role: 'guard', x: 12, y: 9, heading: -2, active: true },
    { slot: 1, role: 'invader', x: 28.5, y: 1, heading: 3, active: true },
  ]);
});

test('where a quick game starts goes into the CreateSession body', () => {
  assert.deepEqual(START_CHOICES.map((c) => c.value), ['scenario', 'regions', 'arena']);
  assert.deepEqual(START_CHOICES.map((c) => c.label), ['the paper’s start', 'a new start each game', 'anywhere']);
  assert.ok(START_CHOICES.some((c) => c.value === DEFAULT_START));
  assert.equal(DEFAULT_START, 'regions');
  const body = { scenario: 'paper-two-guards', slots: [{ kind: 'human' }] };
  assert.deepEqual(withStart(body), body);
  assert.deepEqual(withStart(body, {}), body);
  assert.deepEqual(withStart(body, { start: 'arena' }), { ...body, start: 'arena' });
  assert.deepEqual(withStart(body, { start: 'regions', startSeed: 0 }), { ...body, start: 'regions', start_seed: 0 });
  assert.equal(body.start, undefined, 'the body given is not changed');
});

test('the live game: a status of ended without its ended message still shows the end', () => {
  let g = apply(initialGame(), { type: 'status', status: 'ended' }, 0);
  assert.equal(g.end, true);
  assert.equal(g.ended, null);
  g = apply(g, { type: 'error', code: 'not_ended', message: 'the game has not ended' }, 1);
  assert.equal(g.error, 'the game has not ended (not_ended)');
  // Waiting clears a countdown that was shown.
  g = apply(apply(initialGame(), { type: 'status', status: 'countdown', countdown: 2 }, 0), { type: 'status', status: 'waiting' }, 1);
  assert.equal(g.countdown, null);
});

test('the lobby says how the default guards fare, and nothing when it was not measured', async () => {
  const { guardsFare } = await import('../js/state.js');
  assert.equal(guardsFare(undefined), '');
  assert.equal(guardsFare({ starts: 100, vs_optimal: null, vs_straight: 0.5 }), '');
  const line = guardsFare({ starts: 100, seed: 1, vs_optimal: 0.3149, vs_straight: 0.625, robustness: 0 });
  assert.equal(
    line,
    'How they fare (100 seeded starts): an optimal invader is caught at 31% of the distance optimal guards would keep it at, one running straight for the territory at 63% (from the training regions).',
  );
  // With the arena's starts measured too, both figures.
  const both = guardsFare({ starts: 100, seed: 1, vs_optimal: 0.72, vs_straight: 0.625, robustness: 0, arena_vs_optimal: 0.3149, arena_vs_straight: 0.5 });
  assert.equal(
    both,
    'How they fare (100 seeded starts): an optimal invader is caught at 72% of the distance optimal guards would keep it at, one running straight for the territory at 63% (from the training regions), and at 31% and 50% from anywhere in the arena.',
  );
  // Half of the arena's figures is none of them.
  assert.equal(guardsFare({ starts: 100, vs_optimal: 0.3149, vs_straight: 0.625, arena_vs_optimal: 0.2, arena_vs_straight: null }), line);
});

test('a pair\'s panel reads as one line, each invader over the starts and from the test start', async () => {
  const { panelLine } = await import('../js/state.js');
  const report = {
    rows: [
      { invader: 'apollonius', test_ratio: 0, starts: { n: 100, ratio: 0.4049 } },
      { invader: 'straight', test_ratio: 0.7449, starts: { n: 100, ratio: 0.8351 } },
      { invader: 'p-1', test_ratio: null, starts: { n: 100, ratio: null } },
    ],
    robustness: 0,
  };
  assert.equal(
    panelLine(report),
    'Against 100 seeded starts: apollonius 40% (test start 0%), straight 84% (test start 74%), p-1 n/a (test start n/a); robustness 0%.',
  );
});

test('a level ratio is kept once per game, the oldest dropped, and summed up as best and median', () => {
  let h = recordRatio({}, 'easy', 'g-1', 0.5);
  h = recordRatio(h, 'easy', 'g-1', 0.5);
  assert.deepEqual(h, { easy: [{ game: 'g-1', ratio: 0.5 }] }, 'the same game is counted once (a reload of its end panel)');
  h = recordRatio(h, 'easy', 'g-2', 0.1);
  h = recordRatio(h, 'hard', 'g-3', 0.9);
  h = recordRatio(h, 'easy', 'g-4', Number.NaN);
  assert.deepEqual(ratioStats(h.easy), { best: 0.1, median: 0.3, n: 2 }, 'the best is the smallest: the invader nearest the territory');
  assert.deepEqual(ratioStats(h.hard), { best: 0.9, median: 0.9, n: 1 });
  assert.equal(ratioStats(undefined), null);
  for (let k = 0; k < KEPT_RATIOS + 5; k++) h = recordRatio(h, 'easy', `x-${k}`, k);
  assert.equal(h.easy.length, KEPT_RATIOS);
  assert.equal(h.easy[0].game, 'x-5', 'the oldest go first');
  assert.deepEqual(recordRatio(null, 'easy', 'g', 1), { easy: [{ game: 'g', ratio: 1 }] }, 'nothing remembered yet');
});

test('the default guards read as levels, an older server’s one pair as one', () => {
  const panel = { test_vs_optimal: 0.91, vs_optimal: 0.85, arena_vs_optimal: 0.8 };
  const levels = [{ name: 'strongest', title: 'long', strongest: true, policies: ['a', 'b'], panel }];
  assert.equal(guardLevels({ policies: ['a', 'b'], levels }), levels);
  assert.deepEqual(guardLevels({ policies: ['a', 'b'], panel })[0].policies, ['a', 'b']);
  assert.deepEqual(guardLevels({ policies: [] }), []);
  assert.equal(levelLine(levels[0]), 'strongest (long): against an optimal invader 91% of optimal from the paper’s start, 85% from the training regions, 80% from anywhere');
});
