// Unit tests of the owner tokens this browser keeps and of the job curve's patches (net.js), of
// drawing a thinned curve (render.js) and of fetching a long curve at one point per epoch
// (pages/training.js, against a stand-in fetch).
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { owned, mergeCurve, refusalText, api, ApiError } from '../js/net.js';
import { drawCurve, curveEpoch } from '../js/render.js';
import { fetchCurve } from '../js/pages/training.js';

function memoryStore() {
  const map = new Map();
  return { map, getItem: (k) => (map.has(k) ? map.get(k) : null), setItem: (k, v) => map.set(k, String(v)) };
}

test('owner tokens are kept per kind and id, and forgotten', () => {
  const store = memoryStore();
  assert.equal(owned.get('job', 'j-1', store), null);
  owned.save('job', 'j-1', 'tj', store);
  owned.save('session', 'j-1', 'ts', store);
  owned.save('policy', 'p-7', 'tp', store);
  // Same id, another kind: another thing.
  assert.equal(owned.get('job', 'j-1', store), 'tj');
  assert.equal(owned.get('session', 'j-1', store), 'ts');
  assert.equal(owned.get('policy', 'p-7', store), 'tp');
  // Saving again replaces the token rather than adding an entry.
  owned.save('job', 'j-1', 'tj2', store);
  assert.equal(owned.get('job', 'j-1', store), 'tj2');
  assert.equal(owned.all(store).length, 3);
  owned.forget('job', 'j-1', store);
  assert.equal(owned.get('job', 'j-1', store), null);
  assert.equal(owned.get('session', 'j-1', store), 'ts');
  // An unknown kind is the page's mistake, said at once rather than holding nothing.
  assert.throws(() => owned.save('jobs', 'j-1', 't', store), TypeError);
  assert.throws(() => owned.get('game', 'g-1', store), TypeError);
});

test('the owner store keeps the newest few hundred entries', () => {
  const store = memoryStore();
  for (let k = 0; k < owned.limit + 50; k++) owned.save('job', `j-${k}`, `t-${k}`, store);
  assert.equal(owned.all(store).length, owned.limit);
  // The 50 oldest went; the newest are there.
  assert.equal(owned.get('job', 'j-0', store), null);
  assert.equal(owned.get('job', 'j-49', store), null);
  assert.equal(owned.get('job', 'j-50', store), 't-50');
  assert.equal(owned.get('job', `j-${owned.limit + 49}`, store), `t-${owned.limit + 49}`);
  // Saving an old entry again makes it the newest, so it outlives the ones after it.
  owned.save('job', 'j-50', 't-50', store);
  owned.save('job', 'extra', 'x', store);
  assert.equal(owned.get('job', 'j-50', store), 't-50');
  assert.equal(owned.get('job', 'j-51', store), null);
});

test('a broken or refusing store holds no token and throws nothing', () => {
  const store = memoryStore();
  store.map.set(owned.key, 'not json');
  assert.equal(owned.get('job', 'j-1', store), null);
  store.map.set(owned.key, JSON.stringify({ kind: 'job' }));
  assert.equal(owned.get('job', 'j-1', store), null);
  store.map.set(owned.key, JSON.stringify([{ kind: 'job', id: 'j-1', token: 't' }, null, { kind: 'job', id: 'j-2' }]));
  assert.equal(owned.get('job', 'j-1', store), 't');
  assert.equal(owned.all(store).length, 1);
  const full = { getItem: () => null, setItem: () => { throw new Error('QuotaExceededError'); } };
  owned.save('job', 'j-1', 't', full);
  assert.equal(owned.get('job', 'j-1', full), null);
  // No storage at all (Node has no localStorage; a browser may refuse it).
  assert.equal(owned.get('job', 'j-1', null), null);
  owned.save('job', 'j-1', 't', null);
});

test('the owner token goes as Authorization: Bearer, and only when given', async () => {
  const seen = [];
  const saved = globalThis.fetch;
  globalThis.fetch = async (path, init) => {
    seen.push({ path, init });
    return init.headers.Authorization
      ? new Response(JSON.stringify({ id: 'j-1', status: 'cancelled' }), { status: 200 })
      : new Response(JSON.stringify({ code: 'not_owner', message: 'job j-1 needs the owner token' }), { status: 403 });
  };
  try {
    assert.deepEqual(await api('POST', '/api/jobs/j-1/cancel', {}, { owner: 'abc' }), { id: 'j-1', status: 'cancelled' });
    assert.equal(seen[0].init.headers.Authorization, 'Bearer abc');
    const refused = await api('POST', '/api/jobs/j-1/cancel', {}).catch((e) => e);
    assert.equal(seen[1].init.headers.Authorization, undefined);
    assert.ok(refused instanceof ApiError);
    assert.equal(refused.status, 403);
    assert.equal(refused.code, 'not_owner');
    assert.match(refusalText(refused, 'job j-1'), /^This browser does not hold the owner token of job j-1/);
    // Any other error keeps the server's message.
    assert.equal(refusalText(new ApiError(409, 'job_running', 'job j-1 is running'), 'job j-1'), 'job j-1 is running');
  } finally {
    globalThis.fetch = saved;
  }
});

test('curve patches merge into the whole curve', () => {
  // The stream's first event: the whole curve so far.
  let c = mergeCurve(null, { mean: [10, 9], stderr: [1, 1], optimal: 5.2, epochs: 2 });
  assert.deepEqual(c, { mean: [10, 9], stderr: [1, 1], optimal: 5.2, first: 0, stride: 1, epochs: 2 });
  // A later one: epoch 1 changed and epochs 2 and 3 are new (no `optimal` repeated is fine).
  const before = c;
  c = mergeCurve(c, { mean: [8.5, 8, 7], stderr: [0.5, 0.5, 0.5], first: 1, epochs: 4 });
  assert.deepEqual(c.mean, [10, 8.5, 8, 7]);
  assert.deepEqual(c.stderr, [1, 0.5, 0.5, 0.5]);
  assert.equal(c.epochs, 4);
  assert.equal(c.optimal, 5.2);
  assert.deepEqual(before.mean, [10, 9], 'the kept curve is not changed in place');
  // A change in the middle only, the length unchanged.
  c = mergeCurve(c, { mean: [8.2], stderr: [0.4], first: 2, epochs: 4 });
  assert.deepEqual(c.mean, [10, 8.5, 8.2, 7]);
  // A longer curve with nothing changed but its new end, which starts past what is kept (a
  // lost event): the gap is NaN until a patch fills it.
  c = mergeCurve(c, { mean: [6], stderr: [0.3], first: 5, epochs: 6 });
  assert.equal(c.mean.length, 6);
  assert.ok(Number.isNaN(c.mean[4]) && Number.isNaN(c.stderr[4]));
  assert.equal(c.mean[5], 6);
  // `epochs` is the whole curve's length: a shorter one cuts the copy.
  c = mergeCurve(c, { mean: [], stderr: [], first: 3, epochs: 3 });
  assert.deepEqual(c.mean, [10, 8.5, 8.2]);
  // A whole curve (a new stream after a reconnect) replaces whatever was kept.
  c = mergeCurve(c, { mean: [4, 3], stderr: [0, 0], epochs: 2 });
  assert.deepEqual(c.mean, [4, 3]);
  assert.equal(c.optimal, 5.2, 'the optimal payoff of the job stays known');
});

test('a curve patch that cannot give a stride-1 copy is refused', () => {
  const whole = mergeCurve(null, { mean: [1, 2, 3], stderr: [0, 0, 0], epochs: 3 });
  // Thinned: every other epoch of a longer curve.
  assert.equal(mergeCurve(whole, { mean: [1, 3], stderr: [0, 0], stride: 2, epochs: 4 }), null);
  // A partial patch with nothing (or only a thinned curve) to merge into.
  assert.equal(mergeCurve(null, { mean: [4], stderr: [0], first: 3, epochs: 4 }), null);
  assert.equal(mergeCurve({ mean: [1, 3], stderr: [0, 0], stride: 2, epochs: 4 }, { mean: [4], stderr: [0], first: 3, epochs: 4 }), null);
  // An empty stride-1 curve is something to merge into: a long curve fetched in ranges.
  const empty = { mean: [], stderr: [], first: 0, stride: 1, epochs: 0 };
  assert.deepEqual(mergeCurve(empty, { mean: [4], stderr: [0], first: 3, epochs: 5 }).mean.map((v) => (Number.isNaN(v) ? null : v)), [null, null, null, 4, null]);
  // A server without patches sent whole curves without `epochs`.
  assert.deepEqual(mergeCurve(whole, { mean: [7, 8], stderr: [0, 0] }).mean, [7, 8]);
});

/** A stand-in 2D context that records every call (as in render.test.mjs). */
function recorder() {
  const calls = [];
  return new Proxy(
    {},
    {
      get(_, k) {
        if (k === 'calls') return calls;
        return (...args) => calls.push([k, ...args]);
      },
      set(_, k, v) {
        calls.push([`${String(k)}=`, v]);
        return true;
      },
    },
  );
}

/** The lineTo calls of the curve itself (its band, then its line), after the axes' grid lines. */
function curveLines(ctx) {
  const start = ctx.calls.findIndex((c) => c[0] === 'fillStyle=' && c[1] === 'rgba(28, 100, 200, 0.15)');
  assert.ok(start >= 0, 'the band is drawn');
  return ctx.calls.slice(start).filter((c) => c[0] === 'lineTo');
}

test('a thinned curve is drawn at its epochs, not at its indices', () => {
  assert.equal(curveEpoch({ mean: [] }, 0), 1);
  assert.equal(curveEpoch({ first: 100, stride: 10 }, 3), 131);
  // 50 points, every 20th epoch of a 1000-epoch curve (epochs 1, 21, ..., 981), on a
  // 1000-epoch x axis: the last point is epoch 981, near the right edge, not at epoch 50.
  const mean = Array.from({ length: 50 }, (_, k) => 10 - k / 10);
  const thin = { mean, stderr: mean.map(() => 0.5), stride: 20, epochs: 1000 };
  const ctx = recorder();
  drawCurve(ctx, 600, 300, thin, 1000);
  const lines = curveLines(ctx);
  const last = lines[lines.length - 1];
  // Plot width 600 - 48 - 24 = 528 px from x = 48; epoch e is at 48 + (e - 1) / 999 * 528.
  const at = (e) => 48 + ((e - 1) / 999) * 528;
  assert.ok(Math.abs(last[1] - at(981)) < 1e-9, `last point at x ${last[1]}, want ${at(981)}`);
  assert.ok(Math.abs(lines[0][1] - at(1)) < 1e-9);
  const texts = ctx.calls.filter((c) => c[0] === 'fillText').map((c) => c[1]);
  assert.ok(texts.includes('1000'), 'the x axis spans the 1000 planned epochs');
});

test('epochs without a value are left out of the drawing', () => {
  const ctx = recorder();
  drawCurve(ctx, 600, 300, { mean: [10, NaN, 8], stderr: [1, NaN, 1], epochs: 3 }, 20);
  const all = ctx.calls.filter((c) => c[0] === 'lineTo' || c[0] === 'moveTo');
  assert.ok(all.every((c) => Number.isFinite(c[1]) && Number.isFinite(c[2])), 'no NaN reaches the canvas');
  const lines = curveLines(ctx);
  // The band (there and back) and the line, over the two epochs with a value.
  assert.equal(lines.length, 6);
});

test('a long curve is fetched in ranges, at one point per epoch', async () => {
  const epochs = 25000;
  const whole = Array.from({ length: epochs }, (_, k) => k);
  const asked = [];
  const saved = globalThis.fetch;
  // The server's rule: a range of `to - from` epochs thinned to at most `points` points.
  globalThis.fetch = async (path) => {
    const q = new URL(path, 'http://x').searchParams;
    asked.push(path);
    const from = Number(q.get('from'));
    const to = Math.min(epochs, Number(q.get('to')));
    const stride = Math.max(1, Math.ceil((to - from) / Number(q.get('points'))));
    const mean = whole.slice(from, to).filter((_, i) => i % stride === 0);
    const body = { mean, stderr: mean.map(() => 0.1), optimal: 5, epochs };
    if (from) body.first = from;
    if (stride !== 1) body.stride = stride;
    return new Response(JSON.stringify(body), { status: 200 });
  };
  try {
    const c = await fetchCurve('j-1');
    assert.equal(asked.length, 3, asked.join('\n'));
    assert.equal(c.stride, 1);
    assert.equal(c.mean.length, epochs);
    assert.deepEqual(c.mean, whole);
    assert.equal(c.optimal, 5);
    // A short curve takes one call.
    asked.length = 0;
    const short = whole.slice(0, 20);
    globalThis.fetch = async (path) => {
      asked.push(path);
      return new Response(JSON.stringify({ mean: short, stderr: short, epochs: 20 }), { status: 200 });
    };
    assert.deepEqual((await fetchCurve('j-2')).mean, short);
    assert.equal(asked.length, 1);
  } finally {
    globalThis.fetch = saved;
  }
});
