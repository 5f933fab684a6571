// The client in Firefox: Debian's firefox-esr driven over WebDriver BiDi by puppeteer-core (which
// downloads no browser). The Chromium suite covers every page in depth; this one checks that the
// same code runs in Firefox: the lobby loads without errors, "Play the invader" starts a game
// whose canvas moves, and the arrow keys steer the invader as the server reports it.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { existsSync, mkdirSync, mkdtempSync, rmSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import puppeteer from 'puppeteer-core';
import { startServer, screenshotDir, sleep } from './lib.mjs';

const FIREFOX = '/usr/bin/firefox-esr';

test('firefox: the lobby, a game that moves, keys that steer', { skip: !existsSync(FIREFOX) && 'firefox-esr is not installed' }, async () => {
  const server = await startServer('firefox');
  const profile = mkdtempSync(join(tmpdir(), 'territory-firefox-'));
  const browser = await puppeteer.launch({
    browser: 'firefox',
    executablePath: FIREFOX,
    headless: true,
    userDataDir: profile,
    extraPrefsFirefox: { 'network.proxy.type': 0, 'app.update.enabled': false, 'browser.shell.checkDefaultBrowser': false },
  });
  const errors = [];
  try {
    const page = await browser.newPage();
    await page.setViewport({ width: 1280, height: 900 });
    page.on('pageerror', (e) => errors.push(String(e)));
    page.on('console', (m) => {
      if (m.type() === 'error') errors.push(m.text());
    });
    await page.goto(`${server.base}/#/lobby`);
    // A fresh server serves the shipped guards: the button is enabled at once.
    const play = await page.waitForSelector('#play-invader:not([disabled])', { timeout: 90000 });
    mkdirSync(screenshotDir, { recursive: true });
    writeFileSync(join(screenshotDir, 'firefox-lobby.png'), await page.screenshot());
    // The paper's start, where the invader's heading is 0 (a drawn start's is anything).
    await page.click('#play-start-scenario');
    await play.click();
    await page.waitForFunction(() => window.__territory?.state?.status === 'running', { timeout: 20000 });
    const a = await page.$eval('#arena', (c) => c.toDataURL());
    await sleep(500);
    const b = await page.$eval('#arena', (c) => c.toDataURL());
    assert.notEqual(a, b, 'the canvas changes from frame to frame');
    const heading = () => page.evaluate(() => window.__territory.state.players.find((p) => p.role === 'invader').heading);
    const before = await heading();
    await page.keyboard.down('ArrowDown');
    await page.waitForFunction((h0) => {
      const h = window.__territory.state.players.find((p) => p.role === 'invader').heading;
      // Down is heading -pi/2; the invader starts at 0 and nothing else steers it.
      return h < h0 - 0.3 && window.__territory.sentHeading !== undefined && Math.abs(window.__territory.sentHeading + Math.PI / 2) < 1e-9;
    }, { timeout: 10000 }, before);
    await page.keyboard.up('ArrowDown');
    writeFileSync(join(screenshotDir, 'firefox-game.png'), await page.screenshot());
    assert.deepEqual(errors, [], 'no errors in the console');
  } finally {
    await browser.close();
    await server.stop();
    // The profile is this run's alone: it does not outlive it.
    rmSync(profile, { recursive: true, force: true });
  }
});
