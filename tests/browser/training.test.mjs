// Training from the page: a job's live progress and curve, Cancel, a small job that completes
// with its plots, and playing against the guards it learned, in Debian's Chromium.
import { describe, test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { startServer, launchBrowser, openPage, screenshot, until } from './lib.mjs';

async function startJob(page, { trials, epochs, seed, label }) {
  await page.goto(page.url().replace(/#.*$/, '') + '#/training');
  await until(page, () => document.querySelectorAll('#job-scenario option').length > 0, null, { what: 'the scenario list' });
  await page.selectOption('#job-scenario', 'paper-two-guards');
  await page.fill('#job-trials', String(trials));
  await page.fill('#job-epochs', String(epochs));
  await page.fill('#job-seed', String(seed));
  if (label) await page.fill('#job-label', label);
  await page.click('#job-start');
  await page.waitForURL(/#\/job\//);
  return until(page, () => window.__territory.job, null, { what: 'the job' });
}

describe('training from the browser', { timeout: 120000 }, () => {
  let server;
  let browser;
  let page;

  before(async () => {
    // No default guards: this file trains its own, and the bootstrap job would only compete
    // for the two cores. A step budget that admits one trial of 200000 epochs of the paper's
    // game (2 x 6000 steps x 3 players each), for the job that must outlast its test.
    server = await startServer('training', ['--no-bootstrap', '--max-job-player-steps', '8000000000']);
    browser = await launchBrowser();
    page = await openPage(browser, `${server.base}/#/training`);
  });

  after(async () => {
    await browser?.close();
    await server?.stop();
  });

  test('without learned guards the lobby says so, and a refused job shows why', async () => {
    const lobby = await openPage(browser, `${server.base}/#/lobby`);
    await until(lobby, () => /no learned guards/.test(document.querySelector('#play-status').textContent), null, { what: 'the lobby to explain' });
    assert.equal(await lobby.isDisabled('#play-invader'), true);
    assert.deepEqual(lobby.errors, []);
    await lobby.context().close();
    await until(page, () => document.querySelectorAll('#job-scenario option').length > 0, null, { what: 'the scenario list' });
    await page.fill('#job-trials', '2');
    await page.fill('#job-epochs', '150000');
    await page.click('#job-start');
    // The server allows trials x epochs up to 200000 and says so; the page shows its message.
    await page.waitForSelector('#job-form .error');
    assert.match(await page.textContent('#job-form .error'), /200000/);
    assert.match(page.url(), /#\/training$/);
    // Chromium logs the refused request itself; that line is expected here and nothing else.
    assert.equal(page.errors.length, 1, page.errors.join('\n'));
    assert.match(page.errors[0], /status of 400/);
    page.errors.length = 0;
  });

  test('a running job shows its progress and curve growing, and Cancel stops it', async () => {
    // One trial, so the mean curve (over epochs every trial has finished) grows from the start.
    // 200000 epochs (the server below allows the step budget they need): minutes of training on
    // any machine, so the job is still running when this test cancels it (20000 epochs finished
    // on CI's machine before the test reached Cancel).
    const job = await startJob(page, { trials: 1, epochs: 200000, seed: 5, label: 'long' });
    assert.equal(job.epochs, 200000);
    await until(page, () => window.__territory.job?.status === 'running', null, { what: 'the job to run' });
    const first = await until(page, () => (window.__territory.curve?.mean.length > 0 ? { done: window.__territory.job.progress.epochs_done, points: window.__territory.curve.mean.length } : false), null, { timeout: 15000, what: 'a first curve point' });
    const later = await until(
      page,
      (f) => {
        const t = window.__territory;
        return t.job.progress.epochs_done > f.done && t.curve.mean.length > f.points ? { done: t.job.progress.epochs_done, points: t.curve.mean.length } : false;
      },
      first,
      { timeout: 15000, what: 'the progress and the curve to grow' },
    );
    assert.ok(later.done > first.done && later.points > first.points);
    // The stream sent patches of the epochs that changed; merged, they make the same curve as
    // the server's whole one. With one trial an epoch's mean never changes once it is there, so
    // the page's curve is the start of the server's, read a moment later.
    const held = await until(page, () => (window.__territory.curvePatches >= 3 ? window.__territory.curve : false), null, { timeout: 15000, what: 'a few curve patches' });
    const whole = await (await fetch(`${server.base}/api/jobs/${job.id}/curve?points=10000`)).json();
    assert.equal(whole.stride ?? 1, 1);
    assert.equal(held.stride, 1);
    assert.ok(held.mean.length > 0 && held.mean.length <= whole.mean.length, `${held.mean.length} of ${whole.mean.length} epochs`);
    assert.deepEqual(held.mean, whole.mean.slice(0, held.mean.length));
    const bar = await page.$eval('#job-progress-bar', (el) => [Number(el.value), Number(el.max)]);
    assert.equal(bar[1], 200000);
    assert.ok(bar[0] > 0);
    await screenshot(page, 'training-running');
    // Another browser (a fresh context, with its own localStorage) holds no owner token of the
    // job: it is offered no Cancel, and says why.
    const other = await openPage(browser, `${server.base}/#/job/${job.id}`);
    await until(other, () => window.__territory.job?.status === 'running', null, { what: 'the job in another browser' });
    assert.equal(await other.isHidden('#job-cancel'), true);
    assert.equal(await other.isVisible('#job-owner-note'), true);
    // Given a token that is not the job's, it offers Cancel; the server refuses it (403
    // not_owner), the page says so in words and drops the token with the button.
    await other.evaluate((id) => localStorage.setItem('territory.owned', JSON.stringify([{ kind: 'job', id, token: '0'.repeat(32) }])), job.id);
    await other.reload();
    await until(other, () => window.__territory.job?.status === 'running' && !document.querySelector('#job-cancel').hidden, null, { what: 'Cancel with a wrong token' });
    await other.click('#job-cancel');
    await other.waitForSelector('#main .error');
    assert.match(await other.textContent('#main .error'), /could not be cancelled: This browser does not hold the owner token of job/);
    assert.equal(await other.isHidden('#job-cancel'), true);
    assert.equal(await other.evaluate(() => localStorage.getItem('territory.owned')), '[]');
    // The refusal stays said while the job's live events go on (each used to clear it).
    const seen = await other.evaluate(() => window.__territory.job.progress.epochs_done);
    await until(other, (n) => window.__territory.job.progress.epochs_done > n, seen, { what: 'a job event after the refusal' });
    assert.match(await other.textContent('#main .error'), /could not be cancelled/);
    // Chromium logs the refused request itself; that line is expected here and nothing else.
    assert.equal(other.errors.length, 1, other.errors.join('\n'));
    assert.match(other.errors[0], /status of 403/);
    await other.context().close();
    assert.equal((await until(page, () => window.__territory.job)).status, 'running', 'the refused cancel left the job running');
    await page.click('#job-cancel');
    await until(page, () => window.__territory.job?.status === 'cancelled', null, { timeout: 15000, what: 'the job to be cancelled' });
    assert.match(await page.textContent('#job-status'), /^cancelled/);
    assert.equal(await page.isHidden('#job-cancel'), true);
    assert.deepEqual(page.errors, []);
  });

  test('a small job completes with its curve and plots, and its guards can be played', async () => {
    const job = await startJob(page, { trials: 2, epochs: 20, seed: 3 });
    assert.equal(job.trials, 2);
    await until(page, () => window.__territory.job?.status === 'succeeded', null, { timeout: 60000, what: 'the job to succeed' });
    assert.match(await page.textContent('#job-progress'), /40 of 40 trial-epochs \(2 trials x 20 epochs, 100%\)/);
    const curve = await until(page, () => (window.__territory.curve?.mean.length === 20 ? window.__territory.curve : false), null, { what: 'the final curve' });
    assert.ok(Number.isFinite(curve.optimal) && curve.optimal > 4 && curve.optimal < 6.5, `optimal ${curve.optimal}`);
    assert.equal(await page.textContent('#job-optimal'), curve.optimal.toFixed(2));
    // Both plots load (a broken image has naturalWidth 0).
    for (const id of ['#plot-payoff', '#plot-trajectories']) {
      await page.$eval(id, (img) => img.scrollIntoView());
      await until(page, (sel) => document.querySelector(sel).complete && document.querySelector(sel).naturalWidth > 0, id, { what: `${id} to load` });
    }
    await page.waitForSelector('#job-play-card button[data-trial="0"]');
    // How trial 0's guards fare: the panel of the server, in one line.
    await page.click('#job-play-card button[data-panel-trial="0"]');
    const fare = await until(page, () => (/robustness \d+%/.test(document.querySelector('#job-panel-0').textContent) ? document.querySelector('#job-panel-0').textContent : false), null, { timeout: 30000, what: 'the panel of trial 0' });
    assert.match(fare, /Against 100 seeded starts: apollonius \d+% \(test start \d+%\), straight \d+%/);
    await screenshot(page, 'training-done');
    // The jobs list shows both jobs with their final statuses.
    await page.goto(`${server.base}/#/training`);
    await until(page, () => document.querySelectorAll('#jobs tbody tr').length === 2, null, { what: 'two jobs listed' });
    // This browser started both, so both are marked as its own.
    assert.equal(await page.$$eval('#jobs tbody tr[data-yours]', (trs) => trs.length), 2);
    const statuses = await page.$$eval('#jobs tbody tr td:nth-child(3)', (tds) => tds.map((td) => td.textContent).sort());
    assert.deepEqual(statuses, ['cancelled', 'succeeded']);
    await until(page, () => document.querySelectorAll('#policies tbody tr').length >= 2, null, { what: 'the stored policies' });
    // Play against trial 1's guards from the job page.
    await page.goto(`${server.base}/#/job/${job.id}`);
    await page.click('#job-play-card button[data-trial="1"]');
    await page.waitForURL(/#\/game\//);
    const welcome = await until(page, () => window.__territory.welcome, null, { what: 'the game' });
    assert.equal(welcome.you.role, 'invader');
    const policies = await (await fetch(`${server.base}/api/policies`)).json();
    const trial1 = policies.filter((p) => p.job === job.id && p.trial === 1 && p.role === 'guard').sort((a, b) => a.slot - b.slot);
    assert.equal(trial1.length, 2);
    assert.deepEqual(welcome.slots.map((s) => s.policy ?? null), [trial1[0].id, trial1[1].id, null]);
    assert.deepEqual(page.errors, []);
  });
});
