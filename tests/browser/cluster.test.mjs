// One game through the front door of a cluster: two nodes on one PostgreSQL (the throwaway server
// tests/run starts, TERRITORY_TEST_DATABASE), HAProxy with deploy/haproxy.cfg in front. The page
// is loaded from the proxy, the session is created through it (round-robin), and the browser
// opens its WebSocket where the session's `ws_url` says: /n/<owner>/ on the proxy.
import { describe, test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { spawn, execFileSync } from 'node:child_process';
import { createServer } from 'node:net';
import { existsSync } from 'node:fs';
import { join } from 'node:path';
import { startServer, launchBrowser, openPage, screenshot, until, repoRoot } from './lib.mjs';

function freePort() {
  return new Promise((ok) => {
    const s = createServer();
    s.listen(0, '127.0.0.1', () => {
      const { port } = s.address();
      s.close(() => ok(port));
    });
  });
}

/** A database of its own on the test PostgreSQL. */
function freshDatabase() {
  const admin = process.env.TERRITORY_TEST_DATABASE;
  assert.ok(admin, 'TERRITORY_TEST_DATABASE is not set: run tests/run, which starts a throwaway PostgreSQL');
  const name = `browser_${process.pid}_${Date.now()}`;
  execFileSync('psql', [admin, '-q', '-c', `CREATE DATABASE ${name}`]);
  return admin.replace(/\/[^/]*$/, `/${name}`);
}

async function waitFor(url, ms) {
  const end = Date.now() + ms;
  for (;;) {
    try {
      const r = await fetch(url);
      if (r.ok) return;
    } catch {
      // not up yet
    }
    if (Date.now() > end) throw new Error(`${url} did not answer in ${ms} ms`);
    await new Promise((r) => setTimeout(r, 100));
  }
}

describe('a game through the proxy of a cluster', { timeout: 240000 }, () => {
  let nodes = [];
  let proxy;
  let proxyUrl;
  let browser;

  before(async () => {
    const database = freshDatabase();
    proxyUrl = `http://127.0.0.1:${await freePort()}`;
    // The nodes trust the proxy's address (127.0.0.1), from which HAProxy sends each
    // connection's client in a PROXY protocol header (deploy/haproxy.cfg's send-proxy-v2); a
    // plain request from this test, also on 127.0.0.1, goes through the proxy.
    for (const name of ['node1', 'node2']) {
      nodes.push(
        await startServer(`cluster-${name}`, ['--database', database, '--node', name, '--public-url', `${proxyUrl}/n/${name}`, '--rest-rate', '0', '--job-threads', '1', '--trusted-proxy', '127.0.0.1/32']),
      );
    }
    const haproxy = ['/usr/sbin/haproxy', '/usr/local/sbin/haproxy'].find((p) => existsSync(p)) ?? 'haproxy';
    proxy = spawn(haproxy, ['-db', '-f', join(repoRoot, 'deploy/haproxy.cfg')], {
      stdio: 'ignore',
      env: {
        ...process.env,
        PROXY_BIND: proxyUrl.replace('http://', ''),
        NODE1_ADDR: nodes[0].base.replace('http://', ''),
        NODE2_ADDR: nodes[1].base.replace('http://', ''),
        // No third node here: its server is down, and round-robin passes it by.
        NODE3_ADDR: '127.0.0.1:9',
      },
    });
    await waitFor(`${proxyUrl}/n/node1/health`, 15000);
    await waitFor(`${proxyUrl}/n/node2/health`, 15000);
    browser = await launchBrowser();
  });

  after(async () => {
    await browser?.close();
    proxy?.kill('SIGKILL');
    for (const n of nodes) await n.stop();
  });

  test('the invader plays a game from the proxy, on the socket its ws_url names', async () => {
    const page = await openPage(browser, `${proxyUrl}/`);
    const sockets = [];
    page.on('websocket', (ws) => sockets.push(ws.url()));
    // Both nodes serve the shipped ladder, the same rows in the shared store.
    await until(page, () => !document.querySelector('#play-invader').disabled, null, { timeout: 20000, what: 'the learned guards' });
    // The paper's start, from which down and right lead to the territory.
    await page.check('#play-start-scenario');
    await page.click('#play-invader');
    await page.waitForURL(/#\/game\//);
    const welcome = await until(page, () => window.__territory.welcome, null, { what: 'the welcome message' });
    // The id names no node: the session's node is looked up.
    const info = await (await fetch(`${proxyUrl}/api/sessions/${welcome.session}`)).json();
    const owner = info.node;
    assert.ok(['node1', 'node2'].includes(owner), JSON.stringify(info));
    assert.ok(sockets.length >= 1);
    assert.match(sockets[0], new RegExp(`^ws://${proxyUrl.replace('http://', '')}/n/${owner}/api/sessions/`));
    await until(page, () => window.__territory.status === 'running', null, { timeout: 10000, what: 'the game to run' });
    await page.keyboard.down('ArrowDown');
    await page.keyboard.down('ArrowRight');
    await page.waitForSelector('#outcome', { timeout: 45000 });
    await page.keyboard.up('ArrowDown');
    await page.keyboard.up('ArrowRight');
    const ended = await page.evaluate(() => window.__territory.ended);
    assert.ok(['captured', 'reached'].includes(ended.outcome), ended.outcome);
    // The finished game is in the shared store: either node serves its replay.
    for (const name of ['node1', 'node2']) {
      const r = await fetch(`${proxyUrl}/n/${name}/api/games/${ended.game}`);
      assert.equal(r.status, 200, `${name} has the game`);
    }
    await screenshot(page, 'cluster-game-ended');
    assert.deepEqual(page.errors, []);
  });
});
