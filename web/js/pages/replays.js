//! Finished games: the list (`#/replays`) and the playback of one (`#/replay/ID`) on the same
//! renderer as live games, with play/pause, speed and a position slider.

import { h, replace, setText, fmt, fmtDate, errorBox, facts, links, table } from '../dom.js';
import { get } from '../net.js';
import { href } from '../route.js';
import { bindInput } from '../input.js';
import { Replay, distanceToTerritory } from '../state.js';
import { Role, playerPhrase } from '../words.js';
import { mountGameLayout } from './arena.js';

const TRAIL_SECONDS = 8;
export const SPEEDS = [0.5, 1, 2, 4];

export function mountList(root, _route, app) {
  let alive = true;
  const tbody = h('tbody');
  const note = h('p', { class: 'hint', 'aria-live': 'polite' }, 'Loading the finished games…');
  replace(
    root,
    h(
      'section',
      { class: 'card' },
      h('h1', {}, 'Replays'),
      h('p', {}, 'Every finished game, newest first. The payoff is the invader’s distance to the territory when the game ended; the optimal payoff is what optimal play by everyone reaches from the same start.'),
      table('games', ['Game', 'Scenario', 'Players', 'Outcome', 'Payoff', 'Optimal', 'Length', 'Finished', ''], tbody),
      note,
    ),
  );
  get('/api/games')
    .then((games) => {
      if (!alive) return;
      app.debug.games = games;
      games.sort((a, b) => (b.finished_ms ?? 0) - (a.finished_ms ?? 0));
      setText(note, games.length ? '' : 'No finished games yet: play one from the lobby.');
      replace(
        tbody,
        games.map((g) =>
          h(
            'tr',
            { 'data-game': g.id },
            h('td', { class: 'mono' }, g.id),
            h('td', {}, g.scenario),
            h('td', {}, playersText(g.players)),
            h('td', {}, g.outcome),
            h('td', { class: 'num' }, fmt(g.payoff)),
            h('td', { class: 'num' }, fmt(g.optimal_payoff)),
            h('td', { class: 'num' }, `${fmt(g.time, 1)} s`),
            h('td', {}, fmtDate(g.finished_ms)),
            h('td', {}, h('a', { class: 'button', href: href('replay', g.id), 'aria-label': `Replay game ${g.id}` }, 'replay')),
          ),
        ),
      );
    })
    .catch((e) => alive && replace(note, errorBox(`The games could not be loaded: ${e.message}`)));
  return {
    unmount() {
      alive = false;
    },
  };
}

/** A game's players for a person: each one's role and what played it (words.js's `playerPhrase`). */
function playersText(players) {
  return players.map(playerPhrase).join(', ');
}

export function mountPlayback(root, route, app) {
  const page = { id: route.id, alive: true, replay: null, record: null, last: null, dragging: false };
  page.els = playbackPanel(page.id);
  page.arena = mountGameLayout(root, { canvasAttrs: { role: 'img', 'aria-label': 'Replay of the game' }, panel: page.els.panel }).arena;
  bindControls(page);
  const unbind = bindInput(null, {
    onKey(code, ev) {
      if (code === 'Space' && !(ev.target?.tagName === 'BUTTON')) {
        setPlaying(page, !page.replay?.playing);
        return true;
      }
      return false;
    },
  });
  loadGame(page, app);
  return {
    frame: (nowMs) => frame(page, nowMs),
    unmount() {
      page.alive = false;
      unbind();
      page.arena.stop();
    },
  };
}

/** The elements of the playback that change, and the panel's children. */
function playbackPanel(id) {
  const els = {
    play: h('button', { type: 'button', id: 'replay-play', class: 'primary', 'aria-pressed': 'false' }, 'Play'),
    speed: h(
      'select',
      { id: 'replay-speed' },
      SPEEDS.map((s) => h('option', { value: String(s), selected: s === 1 }, `${s}x`)),
    ),
    slider: h('input', { type: 'range', id: 'replay-position', min: '0', max: '0', step: '0.01', value: '0' }),
    time: h('dd', { id: 'replay-time' }, '–'),
    distance: h('dd', { id: 'replay-distance' }, '–'),
    info: h('div', { id: 'replay-info' }, 'Loading the game…'),
  };
  els.panel = [
    h('h1', {}, `Replay of ${id}`),
    els.info,
    h(
      'div',
      { class: 'controls' },
      els.play,
      h('div', { class: 'field' }, h('label', { for: 'replay-speed' }, 'Speed'), els.speed),
      h('div', { class: 'field wide' }, h('label', { for: 'replay-position' }, 'Position'), els.slider),
    ),
    facts(['Clock', els.time], ['Distance to territory', els.distance]),
    h('p', { class: 'hint' }, 'Space plays or pauses; the slider (arrow keys when focused) moves through the game.'),
    links([href('replays'), 'All replays'], [href('lobby'), 'Lobby']),
  ];
  return els;
}

function bindControls(page) {
  const { play, speed, slider } = page.els;
  play.addEventListener('click', () => setPlaying(page, !page.replay?.playing));
  speed.addEventListener('change', () => {
    if (page.replay) page.replay.speed = Number(speed.value);
  });
  slider.addEventListener('input', () => {
    page.dragging = true;
    page.replay?.seek(Number(slider.value));
  });
  slider.addEventListener('change', () => {
    page.dragging = false;
  });
}

function setPlaying(page, on) {
  if (!page.replay) return;
  if (on !== page.replay.playing) page.replay.toggle();
  syncButton(page.els.play, page.replay);
}

function syncButton(button, replay) {
  button.setAttribute('aria-pressed', String(replay.playing));
  setText(button, replay.playing ? 'Pause' : replay.t >= replay.duration ? 'Play again' : 'Play');
}

function loadGame(page, app) {
  const { els } = page;
  get(`/api/games/${encodeURIComponent(page.id)}`)
    .then((rec) => {
      if (!page.alive) return;
      page.record = rec;
      const replay = (page.replay = new Replay(rec.trajectory, rec.scenario.players.map((p) => p.role)));
      replay.speed = Number(els.speed.value);
      els.slider.max = String(replay.duration);
      els.slider.step = String(rec.trajectory.dt);
      const g = rec.info;
      replace(
        els.info,
        h('p', {}, `${g.scenario}: ${playersText(g.players)}.`),
        h('p', { id: 'replay-outcome' }, `Outcome: ${g.outcome} after ${fmt(g.time, 1)} s; payoff ${fmt(g.payoff)}, optimal play reaches ${fmt(g.optimal_payoff)}.`),
      );
      app.debug.replay = replay;
      setPlaying(page, true);
    })
    .catch((e) => page.alive && replace(els.info, errorBox(`The game could not be loaded: ${e.message}`)));
}

function frame(page, nowMs) {
  const dt = page.last === null ? 0 : Math.min(0.1, (nowMs - page.last) / 1000);
  page.last = nowMs;
  const { replay, els } = page;
  if (!replay) return;
  const wasPlaying = replay.playing;
  replay.advance(dt);
  if (wasPlaying !== replay.playing) syncButton(els.play, replay);
  const scenario = page.record.scenario;
  const players = replay.players();
  page.arena.draw({ scenario, players, trail: (slot) => replay.trail(slot, TRAIL_SECONDS, 5), trailSpan: TRAIL_SECONDS });
  if (!page.dragging) els.slider.value = String(replay.t);
  setText(els.time, `${fmt(replay.t, 1)} s of ${fmt(replay.duration, 1)} s`);
  setText(els.distance, players.filter((p) => p.role === Role.Invader).map((p) => fmt(distanceToTerritory(p.x, p.y, scenario.territory))).join(', '));
}
