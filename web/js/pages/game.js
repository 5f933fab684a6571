//! The game page: a live session drawn at the display's frame rate, steered by the pointer,
//! a finger or the keys when this tab holds a slot's token (`#/game/ID`), watched otherwise
//! (`#/watch/ID`). It wires state.js, render.js, input.js and net.js; the game logic is theirs.

import { h, replace, setText, fmt } from '../dom.js';
import { LiveConnection, tokens } from '../net.js';
import { href } from '../route.js';
import { bindInput } from '../input.js';
import { drawGame, sizeCanvas, playerLabel } from '../render.js';
import {
  apply,
  initialGame,
  StateBuffer,
  GameClock,
  Trails,
  InputThrottle,
  keysToHeading,
  headingToward,
  distanceToTerritory,
  canvasToWorld,
  fitAspect,
  countdownLabel,
  outcomeSentence,
  startPlayers,
} from '../state.js';
import { ClientMessage, ControllerLabel, Identity, Role, ServerMessage, SessionStatus } from '../words.js';

const TRAIL_SECONDS = 8;
// A pointer this close to one's own player gives no direction worth following.
const AIM_DEAD_ZONE = 0.15;

export function mount(root, route, app) {
  const id = route.id;
  let held = null;
  if (route.page === 'game') {
    if (route.query.token) {
      // A shared link carries the token; keep it in this tab and take it out of the address.
      held = { slot: route.query.slot !== undefined ? Number(route.query.slot) : undefined, token: route.query.token };
    } else {
      held = tokens.get(id, route.query.slot);
    }
  }

  // --- What the page knows ----------------------------------------------------------------
  const buffer = new StateBuffer(2, 400);
  const trails = new Trails(TRAIL_SECONDS, 0.05);
  const throttle = new InputThrottle();
  let clock = new GameClock(1);
  // The game's lifecycle is state.js's pure `apply`; these are views of its state for drawing.
  let game = initialGame();
  let { welcome, scenario, starts, you, status, countdown, ended, overlay } = game;
  let overlayOn = false;
  const steer = { mode: 'none', keyHeading: null, aim: null };
  let view = null;
  let size = null;

  const debug = app.debug;
  Object.assign(debug, { session: id, state: null, welcome: null, status: null, ended: null, starts: null, sentHeading: null, connection: 'connecting', view: null });

  // --- The page ---------------------------------------------------------------------------
  const canvas = h('canvas', { id: 'arena', tabindex: 0, role: 'img', 'aria-label': 'The arena: territory, guards and invader' });
  const countdownEl = h('div', { class: 'countdown', 'aria-live': 'assertive', hidden: true });
  const banner = h('div', { class: 'banner', role: 'status', 'aria-live': 'polite', hidden: true });
  const stage = h('div', { class: 'stage' }, canvas, countdownEl, banner);
  const title = h('h1', {}, held ? 'Game' : 'Watching a game');
  const roleEl = h('p', { class: 'role', id: 'role' }, held ? 'Connecting to your seat…' : 'You are watching: nothing you do steers.');
  const statusEl = h('dd', { id: 'status' }, '–');
  const clockEl = h('dd', { id: 'clock' }, '–');
  const distanceEl = h('dd', { id: 'distance' }, '–');
  const overlayButton = h('button', { type: 'button', id: 'overlay-toggle', 'aria-pressed': 'false' }, 'Show optimal play (O)');
  const endBox = h('section', { class: 'end card', id: 'end', hidden: true, 'aria-live': 'polite' });
  const messageEl = h('p', { class: 'hint', id: 'message', 'aria-live': 'polite' });
  const help = held
    ? h(
        'div',
        { class: 'help', id: 'controls-help' },
        h('h2', {}, 'Steering'),
        h(
          'ul',
          {},
          h('li', {}, 'Mouse: point where to go; your player heads for the pointer.'),
          h('li', {}, 'Touch: put a finger where to go and slide it.'),
          h('li', {}, 'Keys: the arrow keys or W A S D head up, left, down, right; two at once head diagonally (eight directions). The heading holds when you let go.'),
          h('li', {}, 'O shows or hides the Apollonius circles and the optimal point.'),
        ),
      )
    : h('div', { class: 'help' }, h('p', {}, 'O shows or hides the Apollonius circles and the optimal point.'));

  replace(
    root,
    h(
      'div',
      { class: 'game-layout' },
      stage,
      h(
        'aside',
        { class: 'panel' },
        title,
        roleEl,
        h('dl', { class: 'facts' }, h('dt', {}, 'Status'), statusEl, h('dt', {}, 'Clock'), clockEl, h('dt', {}, 'Distance to territory'), distanceEl),
        overlayButton,
        endBox,
        messageEl,
        help,
        otherSeats(),
        h(
          'p',
          { class: 'links' },
          h('a', { href: href('watch', id) }, 'Link for spectators'),
          ' · ',
          h('a', { href: href('lobby') }, 'Lobby'),
        ),
      ),
    ),
  );

  /**
   * The other human seats of this session that this tab created: a link to play each here, and
   * one with its token for another device or person (whoever opens it steers that slot).
   */
  function otherSeats() {
    const all = tokens.all(id);
    const others = Object.keys(all)
      .map(Number)
      .filter((s) => s !== held?.slot)
      .sort((a, b) => a - b);
    if (!held || !others.length) return null;
    return h(
      'div',
      { class: 'seats' },
      h('h2', {}, 'Other seats'),
      h(
        'ul',
        {},
        others.map((s) =>
          h(
            'li',
            {},
            h('a', { href: `${href('game', id)}?slot=${s}` }, `Play slot ${s} here`),
            ' · ',
            h('a', { href: `${location.origin}${location.pathname}${href('game', id)}?token=${encodeURIComponent(all[s])}&slot=${s}` }, `invitation link for slot ${s}`),
          ),
        ),
      ),
    );
  }

  // --- The connection ---------------------------------------------------------------------
  const conn = new LiveConnection({
    sessionId: id,
    token: held?.token,
    slot: held?.slot,
    onMessage,
    onConnection(state, detail) {
      debug.connection = state;
      if (state === 'open') {
        banner.hidden = true;
      } else if (state === 'connecting') {
        banner.hidden = false;
        replace(banner, 'Connecting…');
      } else if (state === 'reconnecting') {
        banner.hidden = false;
        const why = detail.reason ? ` (${detail.reason})` : '';
        replace(banner, detail.delay ? `Connection lost${why}: reconnecting in ${fmt(detail.delay, 1)} s…` : 'Reconnecting…');
        // A seat that was never granted after a few tries may have a stale token.
        if (held && !welcome && detail.attempt >= 3) banner.append(' ', h('a', { href: href('watch', id) }, 'Watch instead'));
      } else if (state === 'closed') {
        banner.hidden = false;
        replace(banner, detail.reason || 'The connection is closed.', ' ', h('a', { href: href('lobby') }, 'Back to the lobby'));
        if (held) banner.append(' · ', h('a', { href: href('watch', id) }, 'Watch instead'));
      }
    },
  });

  function onMessage(msg) {
    const now = performance.now() / 1000;
    const before = game;
    game = apply(game, msg, now);
    ({ welcome, scenario, starts, you, status, countdown, ended, overlay } = game);
    if (game.reset === 'connection') clock = new GameClock(msg.speed || 1);
    if (game.reset) {
      buffer.clear();
      trails.clear();
      throttle.reset();
      if (game.reset === 'game') {
        clock.reset();
        endBox.hidden = true;
      }
    }
    if (game.error !== before.error) setText(messageEl, game.error ? `The server said: ${game.error}` : '');
    if (msg.type === ServerMessage.Welcome) welcomed(msg);
    if (msg.type === ServerMessage.State) {
      if (buffer.push(msg)) {
        trails.clear();
        clock.reset();
      }
      clock.observe(msg.time, now);
      trails.add(msg.time, msg.players);
      debug.state = msg;
      // How many states came as protocol 2's binary frames (the tests look).
      debug.binaryStates = conn.binaryStates;
    }
    Object.assign(debug, { status, ended, starts });
    setText(statusEl, statusWords(status));
    if (game.end) showEnd();
  }

  function welcomed(msg) {
    debug.welcome = msg;
    if (you.kind === Identity.Player) {
      // The token this connection presented is used up; the welcome's replaces it.
      held.token = conn.token;
      tokens.save(id, you.slot, held.token);
      held.slot = you.slot;
      conn.slot = you.slot;
      if (route.query.token) history.replaceState(null, '', `${href('game', id)}?slot=${you.slot}`);
      setText(title, `Game: ${scenario.name}`);
      setText(roleEl, `You are ${playerLabel(msg.scenario.players.map((p, slot) => ({ ...p, slot })), you.slot)}, the ${you.role}${you.role === Role.Invader ? ': reach the green territory, or get as close as you can.' : ': capture the invader far from the territory.'}`);
    } else {
      setText(title, `Watching: ${scenario.name}`);
      setText(roleEl, held ? 'Your seat could not be claimed, so you are watching.' : 'You are watching: nothing you do steers.');
    }
    if (overlayOn) conn.send({ type: ClientMessage.Overlay, enabled: true });
    size = null;
  }

  function statusWords(s) {
    if (s === SessionStatus.Waiting) {
      const open = (welcome?.slots ?? []).filter((x) => x.controller === ControllerLabel.Human && !x.connected).length;
      return open > 1 ? `waiting for ${open} players` : 'waiting for the players';
    }
    return s ?? '–';
  }

  function showEnd() {
    endBox.hidden = false;
    const role = you.kind === Identity.Player ? you.role : null;
    const children = [h('h2', {}, 'Game over')];
    if (ended) {
      children.push(h('p', { class: 'outcome', id: 'outcome', 'data-outcome': ended.outcome }, outcomeSentence(ended, role)));
      children.push(
        h('dl', { class: 'facts' }, h('dt', {}, 'Payoff'), h('dd', { id: 'payoff' }, fmt(ended.payoff)), h('dt', {}, 'Optimal payoff from this start'), h('dd', { id: 'optimal-payoff' }, fmt(ended.optimal_payoff))),
      );
    } else {
      children.push(h('p', { class: 'outcome', id: 'outcome' }, 'This game is over.'));
    }
    const buttons = h('p', { class: 'buttons' });
    if (you.kind === Identity.Player) {
      const again = h('button', { type: 'button', class: 'primary', id: 'play-again' }, 'Play again');
      again.addEventListener('click', () => {
        again.disabled = true;
        if (!conn.send({ type: ClientMessage.Rematch })) {
          again.disabled = false;
          setText(messageEl, 'Not connected: try again in a moment.');
        }
      });
      buttons.append(again, ' ');
      queueMicrotask(() => again.focus());
    }
    if (ended?.game) buttons.append(h('a', { class: 'button', href: href('replay', ended.game), id: 'watch-replay' }, 'Watch the replay'));
    children.push(buttons);
    replace(endBox, children);
  }

  overlayButton.addEventListener('click', toggleOverlay);
  function toggleOverlay() {
    overlayOn = !overlayOn;
    overlayButton.setAttribute('aria-pressed', String(overlayOn));
    setText(overlayButton, overlayOn ? 'Hide optimal play (O)' : 'Show optimal play (O)');
    if (!overlayOn) overlay = null;
    conn.send({ type: ClientMessage.Overlay, enabled: overlayOn });
  }

  // --- Input ------------------------------------------------------------------------------
  const unbind = bindInput(canvas, {
    onSteer: held
      ? (keys) => {
          const heading = keysToHeading(keys);
          if (heading !== null) {
            steer.mode = 'keys';
            steer.keyHeading = heading;
          }
        }
      : undefined,
    onAim: held
      ? (px, py) => {
          if (!view) return;
          steer.mode = 'pointer';
          steer.aim = canvasToWorld(view, px, py);
        }
      : undefined,
    onKey(code) {
      if (code === 'KeyO') {
        toggleOverlay();
        return true;
      }
      return false;
    },
  });

  // The canvas fills the stage's width and the window's height below the stage's top.
  function measure() {
    if (!scenario) return null;
    const rect = stage.getBoundingClientRect();
    const maxH = Math.max(220, window.innerHeight - Math.max(0, rect.top) - 12);
    return fitAspect(scenario.arena, Math.max(200, stage.clientWidth), maxH);
  }
  const onResize = () => {
    size = null;
  };
  window.addEventListener('resize', onResize);

  function desiredHeading(me) {
    if (steer.mode === 'keys') return steer.keyHeading;
    if (steer.mode === 'pointer' && steer.aim) {
      const [ax, ay] = steer.aim;
      if (Math.hypot(ax - me.x, ay - me.y) < AIM_DEAD_ZONE) return null;
      return headingToward(me, { x: ax, y: ay });
    }
    return null;
  }

  function frame(nowMs) {
    if (!scenario) return;
    if (!size) {
      size = measure();
      if (!size) return;
      sizeCanvas(canvas, size[0], size[1]);
    }
    const ctx = canvas.getContext('2d');
    const t = clock.renderTime(nowMs / 1000);
    const sample = buffer.sample(t);
    // Before the game's first state: where it starts (a rematch's status says where, for
    // starts drawn each game), else the scenario's starts.
    const players = sample?.players ?? startPlayers(scenario, starts);
    const time = sample?.time ?? 0;
    const me = you.kind === Identity.Player ? players[you.slot] : null;

    let desired = null;
    if (me && me.active && (status === SessionStatus.Running || status === SessionStatus.Countdown)) {
      desired = desiredHeading(me);
      if (throttle.offer(desired, nowMs) && conn.send({ type: ClientMessage.Input, heading: desired })) debug.sentHeading = desired;
    }

    const devicePixelRatio = window.devicePixelRatio || 1;
    ctx.setTransform(devicePixelRatio, 0, 0, devicePixelRatio, 0, 0);
    view = debug.view = drawGame(ctx, {
      scenario,
      players,
      trail: (slot) => {
        const pts = trails.points(slot, time);
        const p = players[slot];
        if (p) pts.push({ x: p.x, y: p.y, age: 0 });
        return pts;
      },
      trailSpan: TRAIL_SECONDS,
      overlay: overlayOn ? overlay : null,
      you: me ? you.slot : null,
      aim: me && steer.mode === 'pointer' ? steer.aim : null,
      cssW: size[0],
      cssH: size[1],
    });

    setText(clockEl, `${fmt(time, 1)} s of ${fmt(scenario.time_limit, 0)} s`);
    const invaders = players.filter((p) => p.role === Role.Invader);
    setText(
      distanceEl,
      invaders
        .map((p) => {
          const d = fmt(distanceToTerritory(p.x, p.y, scenario.territory));
          return invaders.length > 1 ? `${playerLabel(players, p.slot)} ${d}` : d;
        })
        .join(', '),
    );

    countdownEl.classList.toggle('small', status === SessionStatus.Waiting);
    if (status === SessionStatus.Countdown && countdown) {
      countdownEl.hidden = false;
      setText(countdownEl, countdownLabel(countdown.value, nowMs / 1000 - countdown.at));
    } else if (status === SessionStatus.Waiting) {
      countdownEl.hidden = false;
      setText(countdownEl, you.kind === Identity.Player ? 'Waiting for the other players…' : 'Waiting for the players…');
    } else {
      countdownEl.hidden = true;
    }
  }

  // Tests drop the socket through this to watch the page reconnect.
  debug.connectionObject = conn;
  conn.connect();

  return {
    frame,
    unmount() {
      conn.stop();
      unbind();
      window.removeEventListener('resize', onResize);
    },
  };
}
