//! Draws onto a canvas: the arena to scale, the territory, the players with their headings,
//! capture radii and fading trails, the Apollonius overlay, and the training curves. It reads
//! the plain data state.js produces and never changes it, listens to nothing and sends nothing.

import { makeView, worldToCanvas, niceScale } from './state.js';
import { Role } from './words.js';

export const COLORS = {
  background: '#f8f9fb',
  arena: '#ffffff',
  grid: '#e3e7ee',
  border: '#5b6472',
  territory: '#2f9e44',
  guards: ['#1c64c8', '#7048e8', '#0b7285', '#5c7cfa', '#1098ad', '#4263eb', '#3b5bdb', '#6741d9'],
  invaders: ['#d9480f', '#c2255c', '#e67700', '#a61e4d'],
  inactive: '#868e96',
  optimal: '#e8590c',
  text: '#1f2430',
};

/** The colour of a player: guards in blues, invaders in reds, by their index within the role. */
export function playerColor(players, slot) {
  const p = players[slot];
  if (!p) return COLORS.inactive;
  const same = players.filter((q) => q.role === p.role);
  const k = same.findIndex((q) => q.slot === slot);
  const list = p.role === Role.Guard ? COLORS.guards : COLORS.invaders;
  return list[k % list.length];
}

/** Short labels: G1, G2 for guards, I (or I1, I2) for invaders, numbered within the role. */
export function playerLabel(players, slot) {
  const p = players[slot];
  if (!p) return '?';
  const same = players.filter((q) => q.role === p.role);
  const k = same.findIndex((q) => q.slot === slot);
  if (p.role === Role.Guard) return `G${k + 1}`;
  return same.length > 1 ? `I${k + 1}` : 'I';
}

/**
 * Sizes a canvas's backing store for `cssW` x `cssH` CSS pixels at the screen's pixel ratio, so
 * lines stay sharp on phones. Returns the 2D context, scaled so that drawing is in CSS pixels.
 */
export function sizeCanvas(canvas, cssW, cssH, ratio = globalThis.devicePixelRatio || 1) {
  const w = Math.round(cssW * ratio);
  const h = Math.round(cssH * ratio);
  if (canvas.width !== w || canvas.height !== h) {
    canvas.width = w;
    canvas.height = h;
  }
  canvas.style.width = `${cssW}px`;
  canvas.style.height = `${cssH}px`;
  const ctx = canvas.getContext('2d');
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  return ctx;
}

/**
 * Draws one picture of a game. `scene`: `{scenario, players, trail(slot) -> [{x, y, age}],
 * trailSpan, overlay, you, aim, cssW, cssH}`. Returns the view used (for pointer mapping).
 */
export function drawGame(ctx, scene) {
  const { scenario, cssW, cssH } = scene;
  const view = makeView(scenario.arena, cssW, cssH, 6);
  ctx.fillStyle = COLORS.background;
  ctx.fillRect(0, 0, cssW, cssH);
  drawArena(ctx, view);

  ctx.save();
  clipToArena(ctx, view);
  drawTerritory(ctx, view, scenario.territory);
  const players = scene.players ?? [];
  for (const p of players) {
    if (p.role === Role.Guard && p.active) drawCaptureRadius(ctx, view, p, scenario.capture_radius, playerColor(players, p.slot));
  }
  if (scene.overlay) drawOverlay(ctx, view, scene.overlay, players);
  for (const p of players) {
    if (scene.trail) drawTrail(ctx, view, scene.trail(p.slot), scene.trailSpan ?? 8, playerColor(players, p.slot));
  }
  if (scene.aim) drawAim(ctx, view, scene.aim);
  for (const p of players) drawPlayer(ctx, view, p, players, p.slot === scene.you);
  ctx.restore();
  return view;
}

function clipToArena(ctx, view) {
  const [x0, y0] = worldToCanvas(view, view.arena.x_min, view.arena.y_max);
  const [x1, y1] = worldToCanvas(view, view.arena.x_max, view.arena.y_min);
  ctx.beginPath();
  ctx.rect(x0, y0, x1 - x0, y1 - y0);
  ctx.clip();
}

function drawArena(ctx, view) {
  const a = view.arena;
  const [x0, y0] = worldToCanvas(view, a.x_min, a.y_max);
  const [x1, y1] = worldToCanvas(view, a.x_max, a.y_min);
  ctx.fillStyle = COLORS.arena;
  ctx.fillRect(x0, y0, x1 - x0, y1 - y0);
  // A grid line every 5 units (every unit when the arena is small) gives the scale.
  const span = Math.max(a.x_max - a.x_min, a.y_max - a.y_min);
  const step = span > 12 ? 5 : 1;
  ctx.strokeStyle = COLORS.grid;
  ctx.lineWidth = 1;
  ctx.beginPath();
  for (let x = Math.ceil(a.x_min / step) * step; x <= a.x_max; x += step) {
    const [px] = worldToCanvas(view, x, 0);
    ctx.moveTo(px, y0);
    ctx.lineTo(px, y1);
  }
  for (let y = Math.ceil(a.y_min / step) * step; y <= a.y_max; y += step) {
    const [, py] = worldToCanvas(view, 0, y);
    ctx.moveTo(x0, py);
    ctx.lineTo(x1, py);
  }
  ctx.stroke();
  ctx.strokeStyle = COLORS.border;
  ctx.lineWidth = 2;
  ctx.strokeRect(x0, y0, x1 - x0, y1 - y0);
}

function drawTerritory(ctx, view, t) {
  const [cx, cy] = worldToCanvas(view, t.center[0], t.center[1]);
  ctx.beginPath();
  ctx.arc(cx, cy, t.radius * view.scale, 0, 2 * Math.PI);
  ctx.fillStyle = 'rgba(47, 158, 68, 0.18)';
  ctx.fill();
  ctx.strokeStyle = COLORS.territory;
  ctx.lineWidth = 2;
  ctx.stroke();
  ctx.fillStyle = COLORS.territory;
  ctx.font = `600 ${Math.max(10, Math.min(14, view.scale * 0.8))}px system-ui, sans-serif`;
  ctx.textAlign = 'center';
  ctx.textBaseline = 'middle';
  ctx.fillText('territory', cx, cy);
}

function drawCaptureRadius(ctx, view, p, radius, color) {
  const [cx, cy] = worldToCanvas(view, p.x, p.y);
  ctx.beginPath();
  ctx.arc(cx, cy, radius * view.scale, 0, 2 * Math.PI);
  ctx.fillStyle = withAlpha(color, 0.08);
  ctx.fill();
  ctx.setLineDash([4, 4]);
  ctx.strokeStyle = withAlpha(color, 0.6);
  ctx.lineWidth = 1;
  ctx.stroke();
  ctx.setLineDash([]);
}

function drawTrail(ctx, view, points, span, color) {
  if (!points || points.length < 2) return;
  ctx.lineWidth = 2;
  ctx.lineCap = 'round';
  for (let k = 1; k < points.length; k++) {
    const a = points[k - 1];
    const b = points[k];
    // Older segments are fainter; the newest is nearly opaque.
    const alpha = Math.max(0, 0.75 * (1 - b.age / span));
    if (alpha <= 0.01) continue;
    const [ax, ay] = worldToCanvas(view, a.x, a.y);
    const [bx, by] = worldToCanvas(view, b.x, b.y);
    ctx.strokeStyle = withAlpha(color, alpha);
    ctx.beginPath();
    ctx.moveTo(ax, ay);
    ctx.lineTo(bx, by);
    ctx.stroke();
  }
}

function drawPlayer(ctx, view, p, players, isYou) {
  const [cx, cy] = worldToCanvas(view, p.x, p.y);
  const color = p.active ? playerColor(players, p.slot) : COLORS.inactive;
  const size = Math.max(8, Math.min(14, view.scale * 0.55));
  // Canvas y points down, so a world heading h is drawn at angle -h.
  const h = -p.heading;
  ctx.save();
  ctx.translate(cx, cy);
  if (isYou) {
    ctx.beginPath();
    ctx.arc(0, 0, size * 1.7, 0, 2 * Math.PI);
    ctx.strokeStyle = withAlpha(color, 0.9);
    ctx.lineWidth = 2;
    ctx.stroke();
  }
  // Heading: a line ahead of the player, then the body (a disc for guards, a dart for invaders).
  ctx.rotate(h);
  ctx.strokeStyle = color;
  ctx.lineWidth = 2;
  ctx.beginPath();
  ctx.moveTo(0, 0);
  ctx.lineTo(size * 2.4, 0);
  ctx.stroke();
  ctx.fillStyle = color;
  ctx.beginPath();
  if (p.role === Role.Guard) {
    ctx.arc(0, 0, size * 0.8, 0, 2 * Math.PI);
  } else {
    ctx.moveTo(size * 1.1, 0);
    ctx.lineTo(-size * 0.8, size * 0.7);
    ctx.lineTo(-size * 0.4, 0);
    ctx.lineTo(-size * 0.8, -size * 0.7);
    ctx.closePath();
  }
  ctx.fill();
  ctx.strokeStyle = '#ffffff';
  ctx.lineWidth = 1.5;
  ctx.stroke();
  ctx.restore();
  if (!p.active) {
    ctx.strokeStyle = COLORS.text;
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(cx - size, cy - size);
    ctx.lineTo(cx + size, cy + size);
    ctx.moveTo(cx + size, cy - size);
    ctx.lineTo(cx - size, cy + size);
    ctx.stroke();
  }
  ctx.fillStyle = COLORS.text;
  ctx.font = `600 ${Math.max(11, Math.round(size * 1.1))}px system-ui, sans-serif`;
  ctx.textAlign = 'left';
  ctx.textBaseline = 'bottom';
  ctx.fillText(playerLabel(players, p.slot) + (isYou ? ' (you)' : ''), cx + size * 1.2, cy - size * 0.9);
}

function drawAim(ctx, view, aim) {
  const [x, y] = worldToCanvas(view, aim[0], aim[1]);
  ctx.strokeStyle = 'rgba(31, 36, 48, 0.55)';
  ctx.lineWidth = 1.5;
  ctx.beginPath();
  ctx.arc(x, y, 7, 0, 2 * Math.PI);
  ctx.moveTo(x - 11, y);
  ctx.lineTo(x + 11, y);
  ctx.moveTo(x, y - 11);
  ctx.lineTo(x, y + 11);
  ctx.stroke();
}

function drawOverlay(ctx, view, overlay, players) {
  for (const c of overlay.circles ?? []) {
    const color = playerColor(players, c.guard);
    ctx.strokeStyle = withAlpha(color, 0.85);
    ctx.lineWidth = 1.5;
    ctx.setLineDash([8, 5]);
    ctx.beginPath();
    if (c.kind === 'circle' && Number.isFinite(c.radius)) {
      const [cx, cy] = worldToCanvas(view, c.centre[0], c.centre[1]);
      ctx.arc(cx, cy, c.radius * view.scale, 0, 2 * Math.PI);
    } else if (c.kind === 'line' && c.normal) {
      // The bisector runs perpendicular to its normal; the arena clip trims it.
      const far = 4 * Math.max(view.arena.x_max - view.arena.x_min, view.arena.y_max - view.arena.y_min);
      const [nx, ny] = c.normal;
      const [ax, ay] = worldToCanvas(view, c.centre[0] - ny * far, c.centre[1] + nx * far);
      const [bx, by] = worldToCanvas(view, c.centre[0] + ny * far, c.centre[1] - nx * far);
      ctx.moveTo(ax, ay);
      ctx.lineTo(bx, by);
    }
    ctx.stroke();
    ctx.setLineDash([]);
  }
  for (const o of overlay.optimal ?? []) {
    const [x, y] = worldToCanvas(view, o.point[0], o.point[1]);
    const inv = players[o.invader];
    if (inv) {
      const [ix, iy] = worldToCanvas(view, inv.x, inv.y);
      ctx.strokeStyle = withAlpha(COLORS.optimal, 0.6);
      ctx.setLineDash([2, 4]);
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      ctx.moveTo(ix, iy);
      ctx.lineTo(x, y);
      ctx.stroke();
      ctx.setLineDash([]);
    }
    drawStar(ctx, x, y, 8, COLORS.optimal);
    ctx.fillStyle = COLORS.optimal;
    ctx.font = '600 12px system-ui, sans-serif';
    ctx.textAlign = 'left';
    ctx.textBaseline = 'top';
    ctx.fillText(`optimal ${o.payoff.toFixed(2)}`, x + 9, y + 4);
  }
}

function drawStar(ctx, x, y, r, color) {
  ctx.beginPath();
  for (let k = 0; k < 10; k++) {
    const a = -Math.PI / 2 + (k * Math.PI) / 5;
    const rr = k % 2 ? r * 0.45 : r;
    ctx.lineTo(x + rr * Math.cos(a), y + rr * Math.sin(a));
  }
  ctx.closePath();
  ctx.fillStyle = color;
  ctx.fill();
  ctx.strokeStyle = '#ffffff';
  ctx.lineWidth = 1;
  ctx.stroke();
}

/** `#rrggbb` at an opacity. */
export function withAlpha(hex, alpha) {
  const n = parseInt(hex.slice(1), 16);
  return `rgba(${(n >> 16) & 255}, ${(n >> 8) & 255}, ${n & 255}, ${alpha.toFixed(3)})`;
}

/** The epoch number (1-based) of point `i` of a `JobCurve`, which may be a thinned range. */
export function curveEpoch(curve, i) {
  return (curve.first ?? 0) + i * (curve.stride ?? 1) + 1;
}

/**
 * Draws a training curve: the mean test payoff per epoch with a band of one standard error,
 * and the optimal payoff as a dashed line. `curve` is a `JobCurve`: `mean[i]` is epoch
 * `curveEpoch(curve, i)`, so a range or a thinned curve lands where its epochs are. `epochs`
 * fixes the x range (the job's planned epochs), so the curve visibly grows toward the right
 * edge. Points without a value (NaN: epochs not received yet) are left out.
 */
export function drawCurve(ctx, cssW, cssH, curve, epochs) {
  ctx.fillStyle = '#ffffff';
  ctx.fillRect(0, 0, cssW, cssH);
  const plot = curvePlot(cssW, cssH, curve, epochs);
  drawCurveAxes(ctx, plot, cssW);
  if (curve?.mean?.length) drawCurveLine(ctx, plot, curve);
  if (Number.isFinite(curve?.optimal)) drawOptimalLine(ctx, plot, curve.optimal);
}

/**
 * Where a training curve goes on a `cssW` x `cssH` canvas: the plot's margins `m` and size
 * `w` x `h`, the last epoch of the x axis `n`, the axes' scales `xs` and `ys` (niceScale's), and
 * `px(epoch)`, `py(value)` in canvas pixels. Pure.
 */
export function curvePlot(cssW, cssH, curve, epochs) {
  const m = { l: 48, r: 24, t: 12, b: 34 };
  const w = cssW - m.l - m.r;
  const h = cssH - m.t - m.b;
  const mean = curve?.mean ?? [];
  const se = curve?.stderr ?? [];
  // The last epoch drawn: of a thinned curve, the epoch of its last point, not its length.
  const done = mean.length ? curveEpoch(curve, mean.length - 1) : 0;
  // The x axis spans the planned epochs while the curve fills most of it; for a long job it
  // spans a little more than the epochs done, so the curve stays readable as it grows.
  const n = Math.max(2, done, Math.min(epochs || 0, Math.ceil(Math.max(20, done * 1.25))));
  // A loop, not Math.min(...values): a long job's curve has more points than a call takes
  // arguments. The y axis starts at 0, the payoff's floor.
  let lo = 0;
  let hi = -Infinity;
  const note = (v) => {
    if (!Number.isFinite(v)) return;
    if (v < lo) lo = v;
    if (v > hi) hi = v;
  };
  mean.forEach((v, k) => {
    note(v - (se[k] || 0));
    note(v + (se[k] || 0));
  });
  note(curve?.optimal);
  const ys = niceScale(lo, Number.isFinite(hi) ? hi : 10, 5);
  const xs = niceScale(1, n, 6);
  const px = (k) => m.l + ((k - 1) / Math.max(1, n - 1)) * w;
  const py = (v) => m.t + h - ((v - ys.lo) / (ys.hi - ys.lo)) * h;
  return { m, w, h, n, xs, ys, px, py };
}

/** The grid, the ticks and their labels, the axes' names and the frame. */
function drawCurveAxes(ctx, { m, w, h, n, xs, ys, px, py }, cssW) {
  ctx.strokeStyle = COLORS.grid;
  ctx.fillStyle = COLORS.text;
  ctx.lineWidth = 1;
  ctx.font = '11px system-ui, sans-serif';
  ctx.textAlign = 'right';
  ctx.textBaseline = 'middle';
  for (let v = ys.lo; v <= ys.hi + 1e-9; v += ys.step) {
    ctx.beginPath();
    ctx.moveTo(m.l, py(v));
    ctx.lineTo(m.l + w, py(v));
    ctx.stroke();
    ctx.fillText(formatTick(v, ys.step), m.l - 6, py(v));
  }
  ctx.textAlign = 'center';
  ctx.textBaseline = 'top';
  for (let k = Math.max(xs.step, 1); k <= n; k += xs.step) {
    // The last label would stick out of the canvas when centred on the right edge.
    ctx.textAlign = px(k) > cssW - 30 ? 'right' : 'center';
    ctx.fillText(formatTick(k, xs.step), Math.min(px(k), cssW - 2), m.t + h + 6);
  }
  ctx.textAlign = 'center';
  ctx.fillText('epoch', m.l + w / 2, m.t + h + 19);
  ctx.save();
  ctx.translate(11, m.t + h / 2);
  ctx.rotate(-Math.PI / 2);
  ctx.fillText('mean test payoff', 0, -4);
  ctx.restore();
  ctx.strokeStyle = COLORS.border;
  ctx.strokeRect(m.l, m.t, w, h);
}

/** The mean per epoch and its band of one standard error. */
function drawCurveLine(ctx, { w, px, py }, curve) {
  const { mean } = curve;
  const se = curve.stderr ?? [];
  const x = (k) => px(curveEpoch(curve, k));
  // A long job has far more epochs than pixels: about two points per pixel are enough, and
  // the last epoch is always drawn.
  const stride = Math.max(1, Math.floor(mean.length / (2 * w)));
  const ks = [];
  for (let k = 0; k < mean.length; k += stride) ks.push(k);
  if (ks[ks.length - 1] !== mean.length - 1) ks.push(mean.length - 1);
  // A point without a value would make the whole path invalid; the line bridges it instead.
  const shown = ks.filter((k) => Number.isFinite(mean[k]));
  ctx.fillStyle = 'rgba(28, 100, 200, 0.15)';
  ctx.beginPath();
  for (const k of shown) ctx.lineTo(x(k), py(mean[k] + (se[k] || 0)));
  for (let j = shown.length - 1; j >= 0; j--) ctx.lineTo(x(shown[j]), py(mean[shown[j]] - (se[shown[j]] || 0)));
  ctx.closePath();
  ctx.fill();
  ctx.strokeStyle = COLORS.guards[0];
  ctx.lineWidth = 2;
  ctx.beginPath();
  for (const k of shown) ctx.lineTo(x(k), py(mean[k]));
  ctx.stroke();
}

/** The optimal payoff as a dashed line, labelled. */
function drawOptimalLine(ctx, { m, w, py }, optimal) {
  ctx.strokeStyle = COLORS.optimal;
  ctx.setLineDash([6, 4]);
  ctx.lineWidth = 1.5;
  ctx.beginPath();
  ctx.moveTo(m.l, py(optimal));
  ctx.lineTo(m.l + w, py(optimal));
  ctx.stroke();
  ctx.setLineDash([]);
  ctx.fillStyle = COLORS.optimal;
  ctx.textAlign = 'right';
  ctx.textBaseline = 'bottom';
  ctx.fillText(`optimal ${optimal.toFixed(2)}`, m.l + w - 4, py(optimal) - 2);
}

function formatTick(v, step) {
  const digits = step >= 1 ? 0 : Math.min(3, Math.ceil(-Math.log10(step)));
  return v.toFixed(digits);
}
