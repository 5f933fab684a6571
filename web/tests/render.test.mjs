// Unit tests of render.js against a recording 2D context: what is drawn where, in canvas pixels.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { drawGame, drawCurve, curvePlot, playerLabel, playerColor, withAlpha, COLORS } from '../js/render.js';
import { makeView, worldToCanvas } from '../js/state.js';

/** A stand-in for CanvasRenderingContext2D that records every call and property set. */
function recorder() {
  const calls = [];
  const state = {};
  return new Proxy(
    {},
    {
      get(_, k) {
        if (k === 'calls') return calls;
        if (k in state) return state[k];
        return (...args) => calls.push([k, ...args]);
      },
      set(_, k, v) {
        state[k] = v;
        calls.push([`${String(k)}=`, v]);
        return true;
      },
    },
  );
}

const scenario = {
  arena: { x_min: 0, x_max: 30, y_min: 0, y_max: 30 },
  territory: { center: [22, 8], radius: 3 },
  capture_radius: 2,
};
const players = [
  { slot: 0, role: 'guard', x: 5, y: 5, heading: 0, active: true },
  { slot: 1, role: 'guard', x: 25, y: 25, heading: -Math.PI / 2, active: true },
  { slot: 2, role: 'invader', x: 5, y: 25, heading: 0, active: true },
];

test('labels and colours by role', () => {
  assert.deepEqual(players.map((p) => playerLabel(players, p.slot)), ['G1', 'G2', 'I']);
  const two = [...players, { slot: 3, role: 'invader', x: 0, y: 0, heading: 0, active: true }];
  assert.deepEqual(two.map((p) => playerLabel(two, p.slot)), ['G1', 'G2', 'I1', 'I2']);
  assert.equal(playerColor(players, 0), COLORS.guards[0]);
  assert.equal(playerColor(players, 1), COLORS.guards[1]);
  assert.equal(playerColor(players, 2), COLORS.invaders[0]);
  assert.equal(withAlpha('#1c64c8', 0.5), 'rgba(28, 100, 200, 0.500)');
});

test('the territory and the capture radii are drawn to scale where the view puts them', () => {
  const ctx = recorder();
  const view = drawGame(ctx, { scenario, players, cssW: 312, cssH: 312 });
  const want = makeView(scenario.arena, 312, 312, 6);
  assert.equal(view.scale, want.scale);
  // 300 px for 30 units: 10 px a unit.
  assert.equal(view.scale, 10);
  const arcs = ctx.calls.filter((c) => c[0] === 'arc').map((c) => c.slice(1, 4));
  const [tx, ty] = worldToCanvas(view, 22, 8);
  assert.deepEqual([tx, ty], [226, 226]);
  assert.ok(arcs.some(([x, y, r]) => x === tx && y === ty && r === 30), 'territory: radius 3 units = 30 px');
  for (const g of players.filter((p) => p.role === 'guard')) {
    const [gx, gy] = worldToCanvas(view, g.x, g.y);
    assert.ok(arcs.some(([x, y, r]) => x === gx && y === gy && r === 20), `capture radius of guard ${g.slot}`);
  }
  // The invader's body is drawn rotated by minus its heading (canvas y points down).
  const rotations = ctx.calls.filter((c) => c[0] === 'rotate').map((c) => c[1]);
  assert.deepEqual(rotations.map((r) => r + 0), [-0, Math.PI / 2, -0].map((r) => r + 0));
});

test('the overlay draws one dashed circle per guard and the optimal point', () => {
  const ctx = recorder();
  const overlay = {
    circles: [
      { guard: 0, invader: 2, kind: 'circle', centre: [5, -10], radius: 20 },
      { guard: 1, invader: 2, kind: 'line', centre: [15, 25], normal: [1, 0] },
    ],
    optimal: [{ invader: 2, point: [12, 12], payoff: 5.2 }],
  };
  drawGame(ctx, { scenario, players, overlay, cssW: 312, cssH: 312 });
  const arcs = ctx.calls.filter((c) => c[0] === 'arc');
  assert.ok(arcs.some((c) => c[1] === 56 && c[2] === 406 && c[3] === 200), 'the circle, centre below the arena');
  const texts = ctx.calls.filter((c) => c[0] === 'fillText').map((c) => c[1]);
  assert.ok(texts.includes('optimal 5.20'), texts.join('|'));
  // The bisector is vertical (normal along x): both its ends have canvas x 156.
  const moves = ctx.calls.filter((c) => c[0] === 'moveTo' || c[0] === 'lineTo');
  assert.ok(moves.some((c) => c[0] === 'moveTo' && Math.abs(c[1] - 156) < 1e-9), 'the line');
});

test('the curve shows the optimal payoff label', () => {
  const ctx = recorder();
  drawCurve(ctx, 600, 300, { mean: [12, 11, 9], stderr: [1, 1, 1], optimal: 5.17 }, 20);
  const texts = ctx.calls.filter((c) => c[0] === 'fillText').map((c) => c[1]);
  assert.ok(texts.includes('optimal 5.17'));
  assert.ok(texts.includes('epoch'));
  assert.ok(texts.includes('20'), 'the x axis spans the planned 20 epochs');
});

test('a long curve is thinned to about two points per pixel, keeping the last epoch', () => {
  const ctx = recorder();
  const mean = Array.from({ length: 100000 }, (_, k) => 10 - k / 20000);
  drawCurve(ctx, 600, 300, { mean, stderr: mean.map(() => 0.5) }, 100000);
  const lines = ctx.calls.filter((c) => c[0] === 'lineTo');
  // Plot width 600 - 48 - 24 = 528 px: stride floor(100000 / 1056) = 94, so 1064 points per
  // pass plus the last epoch; the band takes two passes and the line one.
  assert.ok(lines.length < 4000, `${lines.length} segments`);
  const last = lines[lines.length - 1];
  assert.equal(last[1], 600 - 24, 'the line reaches the last epoch at the right edge');
});

test("the curve's axes: x to the planned epochs or a little past those done, y from 0 over band and optimal", () => {
  const curve = (n, v) => ({ mean: Array(n).fill(v), stderr: Array(n).fill(1), first: 0, stride: 1, optimal: 3 });
  // A short job: the x axis spans its planned epochs from the start.
  assert.equal(curvePlot(400, 300, curve(5, 2), 100).n, 20);
  assert.equal(curvePlot(400, 300, curve(90, 2), 100).n, 100);
  // A long job: a quarter past the epochs done, so the curve stays readable as it grows.
  assert.equal(curvePlot(400, 300, curve(1000, 2), 200000).n, 1250);
  const plot = curvePlot(400, 300, curve(10, 8), 100);
  assert.equal(plot.ys.lo, 0);
  assert.ok(plot.ys.hi >= 9, 'the band reaches 9');
  // Epoch 1 is the plot's left edge and the scale's top its top edge.
  assert.equal(plot.px(1), plot.m.l);
  assert.equal(plot.py(plot.ys.hi), plot.m.t);
  assert.equal(plot.w, 400 - plot.m.l - plot.m.r);
});
