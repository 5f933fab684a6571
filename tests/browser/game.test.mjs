// The lobby, a live game against the learned guards (steering, the end, play again), a
// spectator of the same session, and the replay of the finished game, in Debian's Chromium.
import { describe, test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { startServer, launchBrowser, openPage, screenshot, until, canvasData, sleep, worldToPage } from './lib.mjs';
import { apolloniusCircle, headingToward } from '../../web/js/state.js';

describe('playing the invader', { timeout: 240000 }, () => {
  let server;
  let browser;
  let player;
  let spectator;
  let sessionId;
  let slot;

  before(async () => {
    server = await startServer('game');
    browser = await launchBrowser();
  });

  after(async () => {
    await browser?.close();
    await server?.stop();
  });

  test('the lobby loads without console errors and offers the learned guards', async () => {
    player = await openPage(browser, `${server.base}/`);
    await player.waitForSelector('#play-invader');
    // A fresh server serves the ladder shipped with it: the button is alive at once.
    await until(player, () => !document.querySelector('#play-invader').disabled, null, { timeout: 10000, what: 'the learned guards' });
    const defaults = await player.evaluate(() => window.__territory.defaultGuards);
    assert.equal(defaults.scenario, 'paper-two-guards');
    assert.equal(defaults.policies.length, 2);
    assert.deepEqual(defaults.levels.map((l) => l.name), ['strongest', 'hard', 'medium', 'easy']);
    // One radio button per level, the strongest chosen, each saying in a line how it was
    // trained and how it fares against an optimal invader.
    const levels = await player.$$eval('#play-level input[type="radio"]', (els) => els.map((e) => [e.value, e.checked, e.labels[0]?.textContent]));
    assert.deepEqual(levels.map(([v, c]) => [v, c]), [['strongest', true], ['hard', false], ['medium', false], ['easy', false]]);
    for (const [name, , label] of levels) {
      assert.match(label, new RegExp(`^${name} \\(.+\\): against an optimal invader \\d+% of optimal from the paper’s start, \\d+% from the training regions, \\d+% from anywhere$`));
    }
    assert.match(await player.textContent('#play-status'), /at 4 levels from the strongest to the easiest/);
    // Beside the button, where the game starts: three radio buttons, a new start each game first.
    const choices = await player.$$eval('#play-start input[type="radio"]', (els) => els.map((e) => [e.value, e.checked, e.labels[0]?.textContent]));
    assert.deepEqual(choices, [
      ['scenario', false, 'the paper’s start'],
      ['regions', true, 'a new start each game'],
      ['arena', false, 'anywhere'],
    ]);
    assert.equal(await player.textContent('#play-start legend'), 'Where the game starts');
    // The scenario list and the sessions table are there too.
    await until(player, () => document.querySelectorAll('#custom-scenario option').length >= 2, null, { what: 'the scenarios' });
    await until(player, () => document.querySelectorAll('#custom-slots select').length === 3, null, { what: 'the slot controllers' });
    await screenshot(player, 'lobby');
    assert.deepEqual(player.errors, []);
  });

  test('"Play the invader" starts a game that moves on the canvas', async () => {
    // The paper's start, where the tests below know the invader is: (5, 25), heading 0.
    await player.check('#play-start-scenario');
    await player.click('#play-invader');
    await player.waitForURL(/#\/game\//);
    const welcome = await until(player, () => window.__territory.welcome, null, { what: 'the welcome message' });
    assert.equal(welcome.you.kind, 'player');
    assert.equal(welcome.you.role, 'invader');
    sessionId = welcome.session;
    slot = welcome.you.slot;
    const slots = welcome.slots.map((s) => s.controller);
    assert.deepEqual(slots, ['facl-frozen', 'facl-frozen', 'human']);
    const info = await (await fetch(`${server.base}/api/sessions/${sessionId}`)).json();
    assert.equal(info.start, 'scenario');
    assert.equal(info.start_seed, undefined);
    assert.deepEqual(info.starts[slot], { x: 5, y: 25, heading: 0 });
    assert.deepEqual(welcome.starts, info.starts);
    // The session's owner token, shown only in the creation answer, is kept in this browser.
    const kept = await player.evaluate(() => JSON.parse(localStorage.getItem('territory.owned') ?? '[]'));
    assert.deepEqual(kept.map((e) => [e.kind, e.id, /^[0-9a-f]{32}$/.test(e.token)]), [['session', sessionId, true]]);
    // A 3 s countdown, then the game runs.
    await until(player, () => window.__territory.status === 'running', null, { timeout: 10000, what: 'the game to run' });
    const a = await canvasData(player);
    await sleep(250);
    const b = await canvasData(player);
    assert.notEqual(a, b, 'the picture changes from frame to frame');
    const t1 = await player.evaluate(() => window.__territory.state.time);
    await sleep(300);
    const t2 = await player.evaluate(() => window.__territory.state.time);
    // 100 ticks a second at speed 1: 0.3 s of waiting is 0.3 s of game time, give or take the
    // scheduling of a 2-core machine.
    assert.ok(t2 - t1 > 0.15 && t2 - t1 < 0.6, `game time advanced ${t2 - t1} s in 0.3 s`);
    // The client asked for protocol 2: after the first state, states come as binary frames.
    const binary = await player.evaluate(() => window.__territory.binaryStates);
    assert.ok(binary > 10, `${binary} states as binary frames`);
    const clock = await player.textContent('#clock');
    assert.match(clock, /^\d+\.\d s of 60 s$/);
    const distance = Number(await player.textContent('#distance'));
    assert.ok(distance > 0 && distance < 22, `distance ${distance}`);
    await screenshot(player, 'game-running');
    assert.deepEqual(player.errors, []);
  });

  test('the arrow keys steer: the server reports the new heading', async () => {
    // Down is -y: heading -pi/2. With steering gain 1 the heading closes on it exponentially,
    // so after a second it has turned about 63% of the way (from about 0 toward -1.57).
    await player.keyboard.down('ArrowDown');
    const sent = await until(player, () => window.__territory.sentHeading, null, { what: 'an input to be sent' });
    assert.ok(Math.abs(sent + Math.PI / 2) < 1e-9, `sent ${sent}`);
    const heading = await until(
      player,
      (s) => {
        const h = window.__territory.state?.players[s].heading;
        return h < -0.8 && h > -Math.PI / 2 - 0.05 ? h : false;
      },
      slot,
      { timeout: 5000, what: 'the server to report a heading near -pi/2' },
    );
    await player.keyboard.up('ArrowDown');
    assert.ok(heading < -0.8, `heading ${heading}`);
    // Left, held: heading pi. The server's heading moves away from -pi/2 toward -pi (the short way).
    await player.keyboard.down('ArrowLeft');
    await until(player, () => Math.abs(window.__territory.sentHeading - Math.PI) < 1e-9, null, { what: 'heading pi to be sent' });
    await player.keyboard.up('ArrowLeft');
    assert.deepEqual(player.errors, []);
  });

  test('the mouse steers toward the pointer', async () => {
    // Point at the territory's centre: the heading sent is the direction from the invader's
    // drawn position to it. The drawn position lags the newest state by the interpolation
    // delay (about 0.1 unit at speed 1.3), which turns the direction by well under 0.05 rad
    // at a distance of more than 10 units.
    const [x, y] = await worldToPage(player, 22, 8);
    await player.mouse.move(x, y);
    await until(player, () => Math.abs(window.__territory.sentHeading - Math.PI) > 0.01, null, { what: 'a pointer heading to be sent' });
    await sleep(100);
    const [sent, me] = await player.evaluate((s) => [window.__territory.sentHeading, window.__territory.state.players[s]], slot);
    const want = headingToward(me, { x: 22, y: 8 });
    assert.ok(Math.abs(sent - want) < 0.05, `sent ${sent}, toward the territory ${want}`);
    assert.deepEqual(player.errors, []);
  });

  test('a dropped connection is shown and comes back on the same slot', async () => {
    await player.evaluate(() => window.__territory.connectionObject.ws.close());
    await until(player, () => window.__territory.connection === 'reconnecting', null, { what: 'the page to notice' });
    assert.match(await player.textContent('.banner'), /reconnecting/i);
    await until(player, () => window.__territory.connection === 'open', null, { timeout: 10000, what: 'the reconnect' });
    const welcome = await player.evaluate(() => window.__territory.welcome);
    assert.equal(welcome.you.kind, 'player');
    assert.equal(welcome.you.slot, slot);
    assert.equal(await player.isHidden('.banner'), true);
    assert.deepEqual(player.errors, []);
  });

  test('a spectator on a phone sees the same session, and the overlay', async () => {
    spectator = await openPage(browser, `${server.base}/#/watch/${sessionId}`, { viewport: { width: 390, height: 844 }, isMobile: true, hasTouch: true, deviceScaleFactor: 2 });
    const welcome = await until(spectator, () => window.__territory.welcome, null, { what: 'the spectator welcome' });
    assert.equal(welcome.you.kind, 'spectator');
    assert.equal(welcome.session, sessionId);
    await until(spectator, () => window.__territory.state?.status === 'running', null, { what: 'running states' });
    const [p, s] = await Promise.all([
      player.evaluate(() => window.__territory.state),
      spectator.evaluate(() => window.__territory.state),
    ]);
    // The two pages read the same game at nearly the same moment: no player is further apart
    // than its speed (1.3 at most) times the difference of their game times, plus rounding.
    const dt = Math.abs(p.time - s.time);
    assert.ok(dt < 0.5, `game times ${p.time} and ${s.time}`);
    for (let k = 0; k < p.players.length; k++) {
      const d = Math.hypot(p.players[k].x - s.players[k].x, p.players[k].y - s.players[k].y);
      assert.ok(d <= 1.3 * dt + 1e-6, `slot ${k}: ${d} apart after ${dt} s`);
    }
    assert.equal(await spectator.$('#controls-help'), null, 'a spectator gets no steering help');
    // The canvas fits the phone's width and the page does not scroll sideways.
    const [canvasWidth, scrollWidth] = await spectator.evaluate(() => [document.querySelector('#arena').getBoundingClientRect().width, document.documentElement.scrollWidth]);
    assert.ok(canvasWidth > 300 && canvasWidth <= 390, `canvas ${canvasWidth} px wide`);
    assert.ok(scrollWidth <= 390, `page ${scrollWidth} px wide`);
    // O asks for the overlay: one Apollonius circle per guard and the optimal point. Each circle
    // is eqs. (29)-(30) for the positions of the same state, lambda = 1 / 1.3.
    await spectator.keyboard.press('o');
    const withOverlay = await until(spectator, () => (window.__territory.state?.overlay ? window.__territory.state : false), null, { what: 'an overlay' });
    assert.equal(withOverlay.overlay.circles.length, 2);
    assert.equal(withOverlay.overlay.optimal.length, 1);
    // The page speaks protocol 2, whose frames carry 32-bit floats: each position is within half
    // an ulp of 32 (9.5e-7) of the server's, which the circle's centre (g - l^2 i) / (1 - l^2)
    // amplifies by (1 + l^2) / (1 - l^2) = 3.9 per coordinate, and the centre sent is itself
    // rounded (half an ulp of 64, 3.8e-6): at most 1.1e-5 apart; the radius l |g - i| / (1 - l^2)
    // at most 6e-6. 2e-5 bounds both.
    const tol = 2e-5;
    for (const c of withOverlay.overlay.circles) {
      const g = withOverlay.players[c.guard];
      const i = withOverlay.players[c.invader];
      const mine = apolloniusCircle([g.x, g.y], [i.x, i.y], 1 / 1.3);
      assert.equal(c.kind, 'circle');
      assert.ok(Math.hypot(mine.centre[0] - c.centre[0], mine.centre[1] - c.centre[1]) < tol, `centre ${c.centre} vs ${mine.centre}`);
      assert.ok(Math.abs(mine.radius - c.radius) < tol, `radius ${c.radius} vs ${mine.radius}`);
    }
    assert.equal(await spectator.getAttribute('#overlay-toggle', 'aria-pressed'), 'true');
    await sleep(100);
    await screenshot(spectator, 'spectator-phone-overlay');
    assert.deepEqual(spectator.errors, []);
  });

  test('holding a course for the territory ends the game with an outcome', async () => {
    // Down and right together: heading -pi/4, straight from the invader's start at (5, 25)
    // to the territory's centre (22, 8).
    await player.keyboard.down('ArrowDown');
    await player.keyboard.down('ArrowRight');
    await player.waitForSelector('#outcome', { timeout: 45000 });
    await player.keyboard.up('ArrowDown');
    await player.keyboard.up('ArrowRight');
    const ended = await player.evaluate(() => window.__territory.ended);
    assert.ok(['captured', 'reached'].includes(ended.outcome), ended.outcome);
    const text = await player.textContent('#outcome');
    assert.match(text, new RegExp(`you reached ${ended.payoff.toFixed(2)}; optimal play from this start reaches ${ended.optimal_payoff.toFixed(2)}`));
    assert.equal(await player.textContent('#payoff'), ended.payoff.toFixed(2));
    assert.ok(ended.optimal_payoff > 4 && ended.optimal_payoff < 6.5, `optimal ${ended.optimal_payoff}`);
    await player.waitForSelector('#play-again');
    await screenshot(player, 'game-ended');
    // The spectator saw the same end.
    const seen = await until(spectator, () => window.__territory.ended, null, { what: 'the spectator to see the end' });
    assert.equal(seen.game, ended.game);
    assert.equal(await spectator.$('#play-again'), null, 'spectators cannot ask for a rematch');
    assert.deepEqual(player.errors, []);
    assert.deepEqual(spectator.errors, []);
  });

  test('a replay of the finished game plays', async () => {
    const ended = await player.evaluate(() => window.__territory.ended);
    const page = await openPage(browser, `${server.base}/#/replays`);
    await page.waitForSelector(`tr[data-game="${ended.game}"] a`);
    await page.click(`tr[data-game="${ended.game}"] a`);
    await page.waitForURL(new RegExp(`#/replay/${ended.game}$`));
    await until(page, () => window.__territory.replay?.playing, null, { what: 'the replay to play' });
    const duration = await page.evaluate(() => window.__territory.replay.duration);
    assert.ok(Math.abs(duration - ended.time) < 0.02, `replay ${duration} s, game ${ended.time} s`);
    await page.selectOption('#replay-speed', '4');
    const a = await canvasData(page);
    const t1 = await page.evaluate(() => window.__territory.replay.t);
    await sleep(300);
    const b = await canvasData(page);
    const t2 = await page.evaluate(() => window.__territory.replay.t);
    assert.notEqual(a, b, 'the replay moves');
    assert.ok(t2 > t1, `position ${t1} -> ${t2}`);
    await page.click('#replay-play');
    assert.equal(await page.evaluate(() => window.__territory.replay.playing), false, 'paused');
    // The slider seeks.
    await page.$eval('#replay-position', (el, v) => {
      el.value = String(v);
      el.dispatchEvent(new Event('input', { bubbles: true }));
    }, duration / 2);
    const t3 = await page.evaluate(() => window.__territory.replay.t);
    assert.ok(Math.abs(t3 - duration / 2) < 0.02, `seeked to ${t3}`);
    await screenshot(page, 'replay');
    assert.deepEqual(page.errors, []);
  });

  test('the easiest level, chosen in the lobby, plays; its game names it and the end panel says how this browser fares there', async () => {
    const page = await openPage(browser, `${server.base}/`);
    await until(page, () => !document.querySelector('#play-invader').disabled, null, { what: 'the learned guards' });
    await page.check('#play-level-easy');
    await page.check('#play-start-scenario');
    await page.click('#play-invader');
    await page.waitForURL(/#\/game\//);
    const welcome = await until(page, () => window.__territory.welcome, null, { what: 'the welcome message' });
    const easy = (await (await fetch(`${server.base}/api/policies/default`)).json()).levels.find((l) => l.name === 'easy');
    assert.deepEqual(welcome.slots.map((x) => [x.policy, x.level]), [[easy.policies[0], 'easy'], [easy.policies[1], 'easy'], [undefined, undefined]]);
    assert.equal(await page.textContent('#game-title'), 'Game: paper-two-guards, the easy guards');
    const ended = [];
    for (const game of [1, 2]) {
      if (game === 2) await page.click('#play-again');
      await until(page, () => window.__territory.status === 'running' && !window.__territory.ended, null, { timeout: 10000, what: `game ${game} to run` });
      // Straight for the territory (down and right from the paper's start) until the game ends.
      await page.keyboard.down('ArrowDown');
      await page.keyboard.down('ArrowRight');
      await page.waitForSelector('#level-record', { timeout: 45000 });
      await page.keyboard.up('ArrowDown');
      await page.keyboard.up('ArrowRight');
      const e = await page.evaluate(() => window.__territory.ended);
      ended.push(e);
      const ratio = Math.round((100 * e.payoff) / e.optimal_payoff);
      const text = await page.textContent('#level-record');
      assert.match(text, new RegExp(`^Against the easy guards you got to ${ratio}% of the distance an optimal invader is caught at`));
      if (game === 1) assert.match(text, /Your first game in this browser at this level\.$/);
      else {
        const ratios = ended.map((x) => x.payoff / x.optimal_payoff);
        const pct = (r) => `${Math.round(100 * r)}%`;
        const median = (ratios[0] + ratios[1]) / 2;
        assert.match(text, new RegExp(`Your 2 games in this browser at this level: best ${pct(Math.min(...ratios))}, median ${pct(median)}\\.$`));
      }
    }
    await screenshot(page, 'level-record');
    // The stored game names the level, and so does its replay.
    const rec = await (await fetch(`${server.base}/api/games/${ended[0].game}`)).json();
    assert.deepEqual(rec.info.players.map((p) => p.level), ['easy', 'easy', undefined]);
    await page.goto(`${server.base}/#/replays`);
    await page.waitForSelector(`tr[data-game="${ended[0].game}"]`);
    assert.match(await page.textContent(`tr[data-game="${ended[0].game}"]`), /level easy.*level easy/);
    // The lobby remembers the choice.
    await page.goto(`${server.base}/`);
    await until(page, () => document.querySelector('#play-level-easy')?.checked, null, { what: 'the remembered level' });
    assert.deepEqual(page.errors, []);
    await page.context().close();
  });

  test('a shared link with a token plays the slot by touch', async () => {
    const res = await fetch(`${server.base}/api/sessions`, {
      method: 'POST',
      headers: { 'Content-Type': 'application/json' },
      body: JSON.stringify({ scenario: 'paper-one-guard', slots: [{ kind: 'apollonius' }, { kind: 'human' }], countdown: 0 }),
    });
    assert.equal(res.status, 201);
    const created = await res.json();
    const { slot: s, token } = created.tokens[0];
    const phone = await openPage(browser, `${server.base}/#/game/${created.session.id}?token=${token}`, { viewport: { width: 412, height: 915 }, isMobile: true, hasTouch: true });
    const welcome = await until(phone, () => window.__territory.welcome, null, { what: 'the welcome' });
    assert.deepEqual(welcome.you, { kind: 'player', slot: s, role: 'invader' });
    // The token left the address bar and waits in this tab's sessionStorage.
    assert.ok(!phone.url().includes(token), phone.url());
    await until(phone, () => window.__territory.status === 'running' && window.__territory.view, null, { what: 'the game to run' });
    // A finger on the point (5, 5), below the invader's start at (5, 25): the heading sent is
    // the direction from the invader's drawn position to it, about -pi/2, and follows the
    // invader as it moves (the tolerance as for the mouse).
    const [x, y] = await worldToPage(phone, 5, 5);
    await phone.touchscreen.tap(x, y);
    await until(phone, () => window.__territory.sentHeading, null, { what: 'a touch heading' });
    await sleep(100);
    const [sent, me] = await phone.evaluate((k) => [window.__territory.sentHeading, window.__territory.state.players[k]], s);
    const want = headingToward(me, { x: 5, y: 5 });
    assert.ok(Math.abs(sent - want) < 0.05, `sent ${sent}, toward (5, 5) ${want}`);
    assert.ok(Math.abs(sent + Math.PI / 2) < 0.3, `sent ${sent}`);
    await screenshot(phone, 'phone-touch');
    assert.deepEqual(phone.errors, []);
    await phone.context().close();
    // The link's token was used up by the phone: opened again it steers nothing, and says so.
    const late = await openPage(browser, `${server.base}/#/game/${created.session.id}?token=${token}&slot=${s}`);
    await until(late, () => window.__territory.connection === 'closed', null, { timeout: 10000, what: 'the refusal' });
    assert.match(await late.textContent('.banner'), /no longer opens slot/);
    assert.equal(await late.evaluate(() => window.__territory.welcome), null);
    await late.context().close();
  });

  test('"Play again" starts a rematch', async () => {
    await player.click('#play-again');
    await until(player, () => ['countdown', 'running'].includes(window.__territory.status) && !window.__territory.ended, null, { what: 'the rematch' });
    assert.equal(await player.isHidden('#end'), true);
    assert.deepEqual(player.errors, []);
  });

  test('a game from anywhere in the arena is stored with its start and the optimal payoff from there', async () => {
    // A start the server does not know is refused, naming the field.
    const bad = await fetch(`${server.base}/api/sessions`, {
      method: 'POST',
      headers: { 'Content-Type': 'application/json' },
      body: JSON.stringify({ scenario: 'paper-one-guard', start: 'nowhere' }),
    });
    assert.ok([400, 422].includes(bad.status), `status ${bad.status}`);
    assert.match((await bad.json()).message, /start/);

    const page = await openPage(browser, `${server.base}/`);
    await until(page, () => !document.querySelector('#play-invader').disabled, null, { what: 'the learned guards' });
    assert.equal(await page.isChecked('#play-start-regions'), true, 'a new start each game is the default');
    await page.check('#play-start-arena');
    await page.click('#play-invader');
    await page.waitForURL(/#\/game\//);
    const welcome = await until(page, () => window.__territory.welcome, null, { what: 'the welcome message' });
    const id = welcome.session;
    const me = welcome.you.slot;
    const info = await (await fetch(`${server.base}/api/sessions/${id}`)).json();
    assert.equal(info.start, 'arena');
    assert.equal(typeof info.start_seed, 'number');
    assert.equal(info.starts.length, 3);
    // The welcome says the same start, in its own field and in its scenario's players.
    assert.deepEqual(welcome.starts, info.starts);
    assert.deepEqual(welcome.scenario.players.map((p) => p.start), info.starts);
    assert.deepEqual(await page.evaluate(() => window.__territory.starts), info.starts);
    const paper = await (await fetch(`${server.base}/api/scenarios/paper-two-guards`)).json();
    assert.notDeepEqual(info.starts, paper.players.map((p) => p.start), 'not the paper\'s start');
    assert.notDeepEqual(info.starts[me], paper.players[me].start, 'the invader starts elsewhere');
    // The state sent on connect, before the countdown ends, stands there (32-bit floats).
    const first = await until(page, () => window.__territory.state, null, { what: 'the first state' });
    assert.equal(first.time, 0);
    first.players.forEach((p, k) => {
      assert.ok(Math.abs(p.x - info.starts[k].x) < 1e-4 && Math.abs(p.y - info.starts[k].y) < 1e-4, `slot ${k} at ${p.x}, ${p.y}, starts ${JSON.stringify(info.starts[k])}`);
    });

    // The pointer on the territory's centre: the invader heads straight there until it is caught
    // or arrives. It starts at least 17 units from the centre (halfway from the territory's edge
    // to the farthest corner), so arriving takes about 11 to 22 s at speed 1.3; a capture is sooner.
    await until(page, () => window.__territory.status === 'running' && window.__territory.view, null, { timeout: 10000, what: 'the game to run' });
    const [x, y] = await worldToPage(page, 22, 8);
    await page.mouse.move(x, y);
    await page.waitForSelector('#outcome', { timeout: 40000 });
    const ended = await page.evaluate(() => window.__territory.ended);
    assert.ok(['captured', 'reached'].includes(ended.outcome), ended.outcome);
    const shownPayoff = await page.textContent('#payoff');
    const shownOptimal = await page.textContent('#optimal-payoff');
    assert.match(await page.textContent('#end'), /Optimal payoff from this start/);
    assert.match(await page.textContent('#outcome'), new RegExp(`optimal play from this start reaches ${shownOptimal}`));
    await screenshot(page, 'game-ended-arena');

    // The stored game: the same payoffs, played from the session's start.
    assert.ok(ended.game, `not stored: ${ended.not_stored}`);
    const record = await (await fetch(`${server.base}/api/games/${ended.game}`)).json();
    assert.equal(record.info.session, id);
    assert.equal(record.info.optimal_payoff.toFixed(2), shownOptimal);
    assert.equal(record.info.payoff.toFixed(2), shownPayoff);
    assert.deepEqual(record.scenario.players.map((p) => p.start), info.starts);
    record.trajectory.frames[0].forEach(([x, y], k) => {
      assert.ok(Math.abs(x - info.starts[k].x) < 1e-4 && Math.abs(y - info.starts[k].y) < 1e-4, `frame 0, slot ${k}`);
    });

    // Play again: the rematch's status brings the next start, which the session reports too.
    await page.click('#play-again');
    const next = await until(page, (old) => (JSON.stringify(window.__territory.starts) !== old ? window.__territory.starts : false), JSON.stringify(info.starts), { what: 'the new game\'s start' });
    const again = await (await fetch(`${server.base}/api/sessions/${id}`)).json();
    assert.deepEqual(again.starts, next);
    assert.equal(again.start_seed, info.start_seed);
    assert.notDeepEqual(next, info.starts);
    assert.deepEqual(page.errors, []);
    await page.context().close();
  });
});
