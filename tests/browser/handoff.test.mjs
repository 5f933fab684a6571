// A game outlives its server: the game page keeps playing across a hand-off. The server is
// stopped (SIGTERM) mid-game: the page is told `moved`, says so, and reconnects; the same server
// started again on the same data and port resumes the game at the tick it stopped, and the page
// plays on from there, in Debian's Chromium.
import { describe, test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { startServer, launchBrowser, openPage, screenshot, until } from './lib.mjs';

const FLAGS = ['--no-bootstrap', '--drain-secs', '1', '--checkpoint-secs', '0.5'];

describe('a game across a hand-off', { timeout: 120000 }, () => {
  let server;
  let browser;

  before(async () => {
    server = await startServer('handoff-1', FLAGS);
    browser = await launchBrowser();
  });

  after(async () => {
    await browser?.close();
    await server?.stop();
  });

  test('the page follows the game to the restarted server and plays on from the same tick', async () => {
    const created = await (
      await fetch(`${server.base}/api/sessions`, {
        method: 'POST',
        headers: { 'Content-Type': 'application/json' },
        body: JSON.stringify({ scenario: 'paper-two-guards', countdown: 0, slots: [{ kind: 'apollonius' }, { kind: 'apollonius' }, { kind: 'human' }] }),
      })
    ).json();
    const { slot, token } = created.tokens[0];
    const id = created.session.id;
    const page = await openPage(browser, `${server.base}/#/game/${id}?token=${token}&slot=${slot}`);
    await until(page, () => window.__territory.status === 'running' && window.__territory.state?.tick > 100, null, { timeout: 15000, what: 'the game to run' });

    // SIGTERM: the drain's second, then the hand-off; the page says the game moved.
    const port = new URL(server.base).port;
    const data = server.data;
    const exit = server.terminate();
    await until(page, () => (window.__territory.moves ?? 0) >= 1, null, { timeout: 10000, what: 'the page to be told moved' });
    assert.match(await page.textContent('.banner'), /moved to another server/i);
    const last = await page.evaluate(() => window.__territory.state.tick);
    assert.equal(await exit, 0, 'a drained server exits 0');
    await server.stop({ keepData: true });

    // The same server again, on the same data and port: the page reconnects and the game goes
    // on at the tick it stopped.
    server = await startServer('handoff-2', FLAGS, { data, bind: `127.0.0.1:${port}` });
    const resumed = await until(page, () => window.__territory.resumed, null, { timeout: 20000, what: 'the resumed game' });
    assert.equal(resumed.rewound, false);
    assert.ok(resumed.tick >= last && resumed.tick - last <= 1, `resumed at ${resumed.tick}, the page had ${last}`);
    await until(page, (t) => window.__territory.connection === 'open' && window.__territory.state.tick > t + 50, resumed.tick, { timeout: 10000, what: 'the game to go on' });
    const welcome = await page.evaluate(() => window.__territory.welcome);
    assert.equal(welcome.you.slot, slot, 'the same seat');
    assert.match(await page.textContent('#message'), /moved to another server/i);
    assert.equal(await page.isHidden('.banner'), true);
    await screenshot(page, 'handoff-resumed');
    // While the server is down the browser logs each refused try; nothing else may go wrong.
    const refused = /ERR_CONNECTION_REFUSED|WebSocket connection to .* failed/;
    assert.deepEqual(page.errors.filter((e) => !refused.test(e)), []);
  });
});
