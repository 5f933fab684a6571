// Shared helpers of the browser tests: start `territory serve` on a free port with a fresh data
// directory, launch Debian's Chromium through playwright-core (never a downloaded browser),
// collect console errors, save screenshots under tests/artifacts/screenshots/.
import { spawn } from 'node:child_process';
import { mkdtempSync, mkdirSync, rmSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join, resolve, dirname } from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

export const repoRoot = resolve(dirname(fileURLToPath(import.meta.url)), '../..');
export const screenshotDir = join(repoRoot, 'tests/artifacts/screenshots');

const CHROMIUM_ARGS = [
  '--headless=new',
  '--no-sandbox',
  '--disable-gpu',
  '--disable-quic',
  '--no-first-run',
  '--disable-background-networking',
  '--disable-component-update',
  '--disable-sync',
];

/**
 * Starts the server as a user would and resolves once it printed its address. `stop()` kills
 * it, keeps the end of its log in tests/artifacts/NAME-server.log (for CI failures) and removes
 * its data directory.
 */
export async function startServer(name, extraArgs = [], { data: given, bind = '127.0.0.1:0' } = {}) {
  const bin = process.env.TERRITORY_BIN || join(repoRoot, 'target/release/territory');
  const data = given ?? mkdtempSync(join(tmpdir(), 'territory-browser-'));
  const proc = spawn(bin, ['serve', '--bind', bind, '--data', data, ...extraArgs], {
    cwd: repoRoot,
    stdio: ['ignore', 'pipe', 'pipe'],
    env: { ...process.env, RUST_LOG: process.env.RUST_LOG ?? 'info' },
  });
  let stderr = '';
  proc.stderr.on('data', (d) => {
    stderr += d;
    if (stderr.length > 20000) stderr = stderr.slice(-20000);
  });
  const base = await new Promise((ok, fail) => {
    let out = '';
    const timer = setTimeout(() => fail(new Error(`the server did not start in 30 s; stderr:\n${stderr}`)), 30000);
    proc.stdout.on('data', (d) => {
      out += d;
      const m = out.match(/territory listening on (http:\/\/127\.0\.0\.1:\d+)/);
      if (m) {
        clearTimeout(timer);
        ok(m[1]);
      }
    });
    proc.on('exit', (code) => {
      clearTimeout(timer);
      fail(new Error(`the server exited with ${code} before listening; stderr:\n${stderr}`));
    });
  });
  return {
    base,
    data,
    stderr: () => stderr,
    /** SIGTERM, and the exit code once it exited (no SIGKILL: a drain may take its time). */
    async terminate() {
      const exited = new Promise((r) => proc.once('exit', r));
      proc.kill('SIGTERM');
      return exited;
    },
    async stop({ keepData = false } = {}) {
      if (proc.exitCode === null) {
        const exited = new Promise((r) => proc.once('exit', r));
        proc.kill('SIGTERM');
        const t = setTimeout(() => proc.kill('SIGKILL'), 5000);
        await exited;
        clearTimeout(t);
      }
      mkdirSync(join(repoRoot, 'tests/artifacts'), { recursive: true });
      writeFileSync(join(repoRoot, 'tests/artifacts', `${name}-server.log`), stderr);
      if (!keepData) rmSync(data, { recursive: true, force: true });
    },
  };
}

export async function launchBrowser() {
  return chromium.launch({ executablePath: '/usr/bin/chromium', headless: true, args: CHROMIUM_ARGS });
}

/**
 * A new page in a fresh context, with every console error and uncaught exception collected in
 * `page.errors` (a test asserts it stays empty).
 */
export async function openPage(browser, url, contextOptions = {}) {
  const context = await browser.newContext({ viewport: { width: 1280, height: 860 }, ...contextOptions });
  const page = await context.newPage();
  page.errors = [];
  page.on('console', (m) => {
    if (m.type() === 'error') page.errors.push(`console: ${m.text()} (${m.location()?.url ?? ''})`);
  });
  page.on('pageerror', (e) => page.errors.push(`pageerror: ${e.message}`));
  await page.goto(url);
  return page;
}

export async function screenshot(page, name) {
  mkdirSync(screenshotDir, { recursive: true });
  await page.screenshot({ path: join(screenshotDir, `${name}.png`), fullPage: true });
}

/** Polls `fn` (in the page when `page` is given) until it returns a truthy value. */
export async function until(page, fn, arg, { timeout = 10000, what = 'the condition' } = {}) {
  try {
    const handle = await page.waitForFunction(fn, arg, { timeout, polling: 50 });
    return await handle.jsonValue();
  } catch (e) {
    throw new Error(`timed out after ${timeout} ms waiting for ${what}: ${e.message.split('\n')[0]}`);
  }
}

/** The arena canvas as a data URL, to tell whether two frames differ. */
export function canvasData(page, selector = '#arena') {
  return page.$eval(selector, (c) => c.toDataURL());
}

export const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

/** Page coordinates of world point (x, y) on the game canvas, from the view the page drew with. */
export function worldToPage(page, x, y) {
  return page.evaluate(
    ([wx, wy]) => {
      const v = window.__territory.view;
      const r = document.querySelector('#arena').getBoundingClientRect();
      return [r.left + v.left + (wx - v.arena.x_min) * v.scale, r.top + v.top + (v.arena.y_max - wy) * v.scale];
    },
    [x, y],
  );
}
