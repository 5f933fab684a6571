// Unit tests of the pages' pure parts: the arena's box, the game page's seat, words and steering,
// the lobby's and the training pages' words and choices, and the timers that stop with a page.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { arenaBox } from '../js/pages/arena.js';
import { heldSeat, statusWords, roleSentence, desiredHeading, distanceWords } from '../js/pages/game.js';
import { defaultsStatus, policiesFor, slotController } from '../js/pages/lobby.js';
import { summaryText, guardsByTrial, curveSize } from '../js/pages/training.js';
import { Timers } from '../js/later.js';

test('the arena fits the stage width and the window below the stage, with floors', () => {
  assert.deepEqual(arenaBox(800, 900, 100), [800, 788]);
  // A stage scrolled above the window counts from the window's top.
  assert.deepEqual(arenaBox(800, 900, -300), [800, 888]);
  // A tiny window still shows an arena.
  assert.deepEqual(arenaBox(50, 100, 90), [200, 220]);
});

test('the seat a tab plays: a shared link, else the saved token, and none when watching', () => {
  const saved = { get: (id, slot) => (id === 's-1' ? { slot: Number(slot ?? 0), token: `t${slot ?? 0}` } : null) };
  assert.deepEqual(heldSeat({ page: 'game', id: 's-1', query: { token: 'abc', slot: '2' } }, saved), { slot: 2, token: 'abc' });
  assert.deepEqual(heldSeat({ page: 'game', id: 's-1', query: { token: 'abc' } }, saved), { slot: undefined, token: 'abc' });
  assert.deepEqual(heldSeat({ page: 'game', id: 's-1', query: { slot: '1' } }, saved), { slot: 1, token: 't1' });
  assert.equal(heldSeat({ page: 'game', id: 's-2', query: {} }, saved), null);
  assert.equal(heldSeat({ page: 'watch', id: 's-1', query: { token: 'abc' } }, saved), null);
});

test('a waiting session says how many players it waits for', () => {
  const slots = [
    { controller: 'human', connected: false },
    { controller: 'human', connected: false },
    { controller: 'human', connected: true },
    { controller: 'apollonius', connected: false },
  ];
  assert.equal(statusWords('waiting', { slots }), 'waiting for 2 players');
  assert.equal(statusWords('waiting', { slots: slots.slice(1) }), 'waiting for the players');
  assert.equal(statusWords('waiting', null), 'waiting for the players');
  assert.equal(statusWords('running', { slots }), 'running');
  assert.equal(statusWords(null, null), '–');
});

test('a player is told its label and its aim', () => {
  const players = [{ role: 'guard' }, { role: 'guard' }, { role: 'invader' }];
  assert.equal(roleSentence(players, { slot: 2, role: 'invader' }), 'You are I, the invader: reach the green territory, or get as close as you can.');
  assert.equal(roleSentence(players, { slot: 1, role: 'guard' }), 'You are G2, the guard: capture the invader far from the territory.');
});

test('steering: the keys heading, toward the pointer, and nothing on the player itself', () => {
  const me = { x: 1, y: 1 };
  assert.equal(desiredHeading({ mode: 'none', keyHeading: 1, aim: [5, 5] }, me), null);
  assert.equal(desiredHeading({ mode: 'keys', keyHeading: 0.5, aim: null }, me), 0.5);
  assert.ok(Math.abs(desiredHeading({ mode: 'pointer', keyHeading: null, aim: [1, 3] }, me) - Math.PI / 2) < 1e-12);
  assert.equal(desiredHeading({ mode: 'pointer', keyHeading: null, aim: [1.1, 1] }, me), null);
  assert.equal(desiredHeading({ mode: 'pointer', keyHeading: null, aim: null }, me), null);
});

test("the invaders' distances to the territory, labelled when there are several", () => {
  const territory = { center: [0, 0], radius: 1 };
  const one = [{ slot: 0, role: 'guard', x: 9, y: 9 }, { slot: 1, role: 'invader', x: 4, y: 0 }];
  assert.equal(distanceWords(one, territory), '3.00');
  const two = [...one, { slot: 2, role: 'invader', x: 0, y: 0 }];
  assert.equal(distanceWords(two, territory), 'I1 3.00, I2 0.00');
});

test('timers run while the page is shown, and none runs after it is left', async () => {
  const ran = [];
  const timers = new Timers();
  timers.later(() => ran.push('a'), 1);
  await new Promise((r) => setTimeout(r, 20));
  timers.later(() => ran.push('b'), 1);
  timers.later(() => ran.push('c'), 50);
  timers.stop();
  timers.later(() => ran.push('d'), 1);
  await new Promise((r) => setTimeout(r, 80));
  assert.deepEqual(ran, ['a']);
  assert.equal(timers.pending.size, 0);
});

test('the lobby says why the learned guards are not there yet, and when to ask again', () => {
  const ready = defaultsStatus({ policies: ['p-1', 'p-2'], scenario: 'two-guards', panel: null, job: 'j-1' }, null);
  assert.equal(ready.retryMs, null);
  assert.match(ready.text, /^Two guards trained with fuzzy actor-critic learning on two-guards\. Steer with/);
  const none = defaultsStatus({ policies: [], job: null }, null);
  assert.match(none.text, /no learned guards yet and is not training any/);
  assert.ok(none.retryMs > 0);
  const failed = defaultsStatus({ policies: [], job: 'j-1' }, { status: 'failed', error: 'boom', progress: {} });
  assert.equal(failed.text, 'Training the learned guards failed (boom). Set up a game against the Apollonius guards below instead.');
  const training = defaultsStatus({ policies: [], job: 'j-1' }, { status: 'running', progress: { epochs_done: 30, epochs_total: 200 } });
  assert.equal(training.text, 'The server is still training the guards (15% done). The button comes alive when they are ready.');
  // Without the job (it could not be had), the same sentence without the progress.
  assert.equal(defaultsStatus({ policies: [], job: 'j-1' }, null).text, 'The server is still training the guards. The button comes alive when they are ready.');
});

test("a slot's stored policies come best fitting first, then newest", () => {
  const policies = [
    { id: 'a', role: 'guard', scenario: 'other', slot: 0, created_ms: 5 },
    { id: 'b', role: 'guard', scenario: 'here', slot: 1, created_ms: 1 },
    { id: 'c', role: 'guard', scenario: 'here', slot: 0, created_ms: 1 },
    { id: 'd', role: 'guard', scenario: 'here', slot: 0, created_ms: 2 },
    { id: 'e', role: 'invader', scenario: 'here', slot: 0, created_ms: 9 },
  ];
  assert.deepEqual(policiesFor(policies, 'guard', 'here', 0).map((p) => p.id), ['d', 'c', 'b', 'a']);
  assert.deepEqual(policiesFor(policies, 'invader', 'here', 0).map((p) => p.id), ['e']);
});

test("a slot's choice becomes its controller", () => {
  assert.deepEqual(slotController('human', false), { kind: 'human' });
  assert.deepEqual(slotController('apollonius', true), { kind: 'apollonius' });
  assert.deepEqual(slotController('policy:p-1', true), { kind: 'facl', policy: 'p-1', learn: true });
  assert.deepEqual(slotController('policy:p-2', false), { kind: 'facl', policy: 'p-2', learn: false });
});

test("a job's summary in words, and its guards by trial", () => {
  const s = { final_mean_payoff: 1.234, final_stderr: 0.1, final_window: 10, trials: 2, optimal_payoff: 2, optimal_outcome: 'captured', final_outcomes: { captured: 1, reached: 1, timeout: 0, mixed: 0 } };
  assert.equal(summaryText(s), 'Final mean test payoff 1.23 ± 0.10 (mean of the last 10 epochs over 2 trials); optimal play reaches 2.00 (captured). Last epoch: 1 captured, 1 reached, 0 timed out.');
  assert.match(summaryText({ ...s, final_outcomes: { ...s.final_outcomes, mixed: 3 } }), /0 timed out, 3 mixed\.$/);
  const guards = [{ id: 'x', trial: 1 }, { id: 'y' }, { id: 'z', trial: 1 }];
  assert.deepEqual(guardsByTrial(guards).map(([t, ps]) => [t, ps.map((p) => p.id)]), [[0, ['y']], [1, ['x', 'z']]]);
});

test("the curve's canvas follows its box's width, within bounds", () => {
  assert.deepEqual(curveSize(100), [260, 200]);
  assert.deepEqual(curveSize(600), [600, 270]);
  assert.deepEqual(curveSize(2000), [2000, 360]);
});
