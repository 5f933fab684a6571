//! Finished games: the list (`#/replays`) and the playback of one (`#/replay/ID`) on the same
//! renderer as live games, with play/pause, speed and a position slider.

import { h, replace, setText, fmt, fmtDate, errorBox } from '../dom.js';
import { get } from '../net.js';
import { href } from '../route.js';
import { bindInput } from '../input.js';
import { drawGame, sizeCanvas } from '../render.js';
import { Replay, distanceToTerritory, fitAspect } from '../state.js';
import { Role, playerPhrase } from '../words.js';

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
      h(
        'div',
        { class: 'table-wrap' },
        h(
          'table',
          { id: 'games' },
          h('thead', {}, h('tr', {}, ['Game', 'Scenario', 'Players', 'Outcome', 'Payoff', 'Optimal', 'Length', 'Finished', ''].map((t) => h('th', { scope: 'col' }, t)))),
          tbody,
        ),
      ),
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
  const id = route.id;
  let alive = true;
  let replay = null;
  let record = null;
  let size = null;
  let last = null;
  let dragging = false;

  const canvas = h('canvas', { id: 'arena', role: 'img', 'aria-label': 'Replay of the game' });
  const stage = h('div', { class: 'stage' }, canvas);
  const playButton = h('button', { type: 'button', id: 'replay-play', class: 'primary', 'aria-pressed': 'false' }, 'Play');
  const speedSelect = h(
    'select',
    { id: 'replay-speed' },
    SPEEDS.map((s) => h('option', { value: String(s), selected: s === 1 }, `${s}x`)),
  );
  const slider = h('input', { type: 'range', id: 'replay-position', min: '0', max: '0', step: '0.01', value: '0' });
  const timeEl = h('dd', { id: 'replay-time' }, '–');
  const distanceEl = h('dd', { id: 'replay-distance' }, '–');
  const info = h('div', { id: 'replay-info' }, 'Loading the game…');

  replace(
    root,
    h(
      'div',
      { class: 'game-layout' },
      stage,
      h(
        'aside',
        { class: 'panel' },
        h('h1', {}, `Replay of ${id}`),
        info,
        h(
          'div',
          { class: 'controls' },
          playButton,
          h('div', { class: 'field' }, h('label', { for: 'replay-speed' }, 'Speed'), speedSelect),
          h('div', { class: 'field wide' }, h('label', { for: 'replay-position' }, 'Position'), slider),
        ),
        h('dl', { class: 'facts' }, h('dt', {}, 'Clock'), timeEl, h('dt', {}, 'Distance to territory'), distanceEl),
        h('p', { class: 'hint' }, 'Space plays or pauses; the slider (arrow keys when focused) moves through the game.'),
        h('p', { class: 'links' }, h('a', { href: href('replays') }, 'All replays'), ' · ', h('a', { href: href('lobby') }, 'Lobby')),
      ),
    ),
  );

  function setPlaying(on) {
    if (!replay) return;
    if (on !== replay.playing) replay.toggle();
    syncButton();
  }
  function syncButton() {
    playButton.setAttribute('aria-pressed', String(replay.playing));
    setText(playButton, replay.playing ? 'Pause' : replay.t >= replay.duration ? 'Play again' : 'Play');
  }
  playButton.addEventListener('click', () => setPlaying(!replay?.playing));
  speedSelect.addEventListener('change', () => {
    if (replay) replay.speed = Number(speedSelect.value);
  });
  slider.addEventListener('input', () => {
    dragging = true;
    replay?.seek(Number(slider.value));
  });
  slider.addEventListener('change', () => {
    dragging = false;
  });

  const unbind = bindInput(null, {
    onKey(code, ev) {
      if (code === 'Space' && !(ev.target?.tagName === 'BUTTON')) {
        setPlaying(!replay?.playing);
        return true;
      }
      return false;
    },
  });
  const onResize = () => {
    size = null;
  };
  window.addEventListener('resize', onResize);

  get(`/api/games/${encodeURIComponent(id)}`)
    .then((rec) => {
      if (!alive) return;
      record = rec;
      replay = new Replay(rec.trajectory, rec.scenario.players.map((p) => p.role));
      replay.speed = Number(speedSelect.value);
      slider.max = String(replay.duration);
      slider.step = String(rec.trajectory.dt);
      const g = rec.info;
      replace(
        info,
        h('p', {}, `${g.scenario}: ${playersText(g.players)}.`),
        h('p', { id: 'replay-outcome' }, `Outcome: ${g.outcome} after ${fmt(g.time, 1)} s; payoff ${fmt(g.payoff)}, optimal play reaches ${fmt(g.optimal_payoff)}.`),
      );
      app.debug.replay = replay;
      setPlaying(true);
    })
    .catch((e) => alive && replace(info, errorBox(`The game could not be loaded: ${e.message}`)));

  function frame(nowMs) {
    const dt = last === null ? 0 : Math.min(0.1, (nowMs - last) / 1000);
    last = nowMs;
    if (!replay) return;
    const wasPlaying = replay.playing;
    replay.advance(dt);
    if (wasPlaying !== replay.playing) syncButton();
    const scenario = record.scenario;
    if (!size) {
      const rect = stage.getBoundingClientRect();
      size = fitAspect(scenario.arena, Math.max(200, stage.clientWidth), Math.max(220, window.innerHeight - Math.max(0, rect.top) - 12));
      sizeCanvas(canvas, size[0], size[1]);
    }
    const ctx = canvas.getContext('2d');
    const ratio = window.devicePixelRatio || 1;
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    const players = replay.players();
    drawGame(ctx, {
      scenario,
      players,
      trail: (slot) => replay.trail(slot, TRAIL_SECONDS, 5),
      trailSpan: TRAIL_SECONDS,
      cssW: size[0],
      cssH: size[1],
    });
    if (!dragging) slider.value = String(replay.t);
    setText(timeEl, `${fmt(replay.t, 1)} s of ${fmt(replay.duration, 1)} s`);
    setText(distanceEl, players.filter((p) => p.role === Role.Invader).map((p) => fmt(distanceToTerritory(p.x, p.y, scenario.territory))).join(', '));
  }

  return {
    frame,
    unmount() {
      alive = false;
      unbind();
      window.removeEventListener('resize', onResize);
    },
  };
}
