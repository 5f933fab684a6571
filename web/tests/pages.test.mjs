// Unit tests of the pages' pure parts: the arena's box, the game page's seat, words and steering,
// and the timers that stop with a page.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { arenaBox } from '../js/pages/arena.js';
import { heldSeat, statusWords, roleSentence, desiredHeading, distanceWords } from '../js/pages/game.js';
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
