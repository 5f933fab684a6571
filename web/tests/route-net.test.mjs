// Unit tests of the hash routes and of net.js's pure parts (no socket is opened).
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { parseRoute, href } from '../js/route.js';
import { backoffDelay, wsUrl, withToken, tokens, isFinalJob } from '../js/net.js';

test('routes', () => {
  assert.deepEqual(parseRoute(''), { page: 'lobby', id: null, query: {} });
  assert.deepEqual(parseRoute('#/'), { page: 'lobby', id: null, query: {} });
  assert.deepEqual(parseRoute('#/lobby'), { page: 'lobby', id: null, query: {} });
  assert.deepEqual(parseRoute('#/game/s-12?slot=2'), { page: 'game', id: 's-12', query: { slot: '2' } });
  assert.deepEqual(parseRoute('#/game/s-1?token=ab%20c'), { page: 'game', id: 's-1', query: { token: 'ab c' } });
  assert.equal(parseRoute('#/watch/s-1').page, 'watch');
  assert.equal(parseRoute('#/replay/g-9').id, 'g-9');
  assert.equal(parseRoute('#/replays').page, 'replays');
  assert.equal(parseRoute('#/training').page, 'training');
  assert.equal(parseRoute('#/job/j-3').id, 'j-3');
  assert.equal(parseRoute('#/game').page, 'notfound');
  assert.equal(parseRoute('#/nothing/here').page, 'notfound');
  assert.equal(href('game', 's 1'), '#/game/s%201');
  assert.equal(parseRoute(href('game', 's 1')).id, 's 1');
  assert.equal(href('lobby'), '#/lobby');
});

test('reconnect backoff doubles from 0.5 s up to 8 s', () => {
  assert.deepEqual([0, 1, 2, 3, 4, 5, 10].map(backoffDelay), [0.5, 1, 2, 4, 8, 8, 8]);
});

test('WebSocket URL on the page host, with the token escaped', () => {
  const loc = { protocol: 'http:', host: '127.0.0.1:8080' };
  assert.equal(wsUrl('/api/sessions/s-1/ws', null, loc), 'ws://127.0.0.1:8080/api/sessions/s-1/ws');
  assert.equal(wsUrl('/api/sessions/s-1/ws', 'a+b', loc), 'ws://127.0.0.1:8080/api/sessions/s-1/ws?token=a%2Bb');
  assert.equal(wsUrl('/x', 't', { protocol: 'https:', host: 'h' }), 'wss://h/x?token=t');
  // A session's ws_url (on the node that owns it, through a proxy's prefix) takes the token too.
  assert.equal(withToken('ws://p:8080/n/node2/api/sessions/s-1.node2/ws', 'a+b'), 'ws://p:8080/n/node2/api/sessions/s-1.node2/ws?token=a%2Bb');
  assert.equal(withToken('ws://h/x', null), 'ws://h/x');
});

test('tokens are kept per session and slot', () => {
  const map = new Map();
  const store = { getItem: (k) => (map.has(k) ? map.get(k) : null), setItem: (k, v) => map.set(k, String(v)) };
  assert.equal(tokens.get('s-1', undefined, store), null);
  tokens.save('s-1', 2, 'aa', store);
  tokens.save('s-1', 0, 'bb', store);
  tokens.save('s-2', 1, 'cc', store);
  assert.deepEqual(tokens.get('s-1', undefined, store), { slot: 0, token: 'bb' });
  assert.deepEqual(tokens.get('s-1', '2', store), { slot: 2, token: 'aa' });
  assert.equal(tokens.get('s-1', 1, store), null);
  assert.deepEqual(tokens.get('s-2', undefined, store), { slot: 1, token: 'cc' });
  map.set(tokens.key('s-3'), 'not json');
  assert.equal(tokens.get('s-3', undefined, store), null);
});

test('final job statuses', () => {
  assert.equal(isFinalJob('queued'), false);
  assert.equal(isFinalJob('running'), false);
  for (const s of ['succeeded', 'failed', 'cancelled', 'interrupted']) assert.equal(isFinalJob(s), true);
});
