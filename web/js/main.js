//! Wires the pages under one requestAnimationFrame loop and a hash router. It owns no game
//! logic: each page module mounts itself into the main element and may give a `frame(now)`
//! that the loop calls once per display frame.

import { parseRoute } from './route.js';
import { h, replace } from './dom.js';
import * as lobby from './pages/lobby.js';
import * as game from './pages/game.js';
import * as training from './pages/training.js';
import * as replays from './pages/replays.js';

const PAGES = {
  lobby: { mount: lobby.mount, nav: 'lobby', title: 'Lobby' },
  game: { mount: game.mount, nav: 'lobby', title: 'Game' },
  watch: { mount: game.mount, nav: 'lobby', title: 'Watching' },
  training: { mount: training.mountTraining, nav: 'training', title: 'Training' },
  job: { mount: training.mountJob, nav: 'training', title: 'Training job' },
  replays: { mount: replays.mountList, nav: 'replays', title: 'Replays' },
  replay: { mount: replays.mountPlayback, nav: 'replays', title: 'Replay' },
  notfound: {
    mount(root) {
      replace(root, h('section', { class: 'card' }, h('h1', {}, 'No such page'), h('p', {}, h('a', { href: '#/lobby' }, 'Go to the lobby'))));
      return {};
    },
    nav: null,
    title: 'Not found',
  },
};

// What the page shows, for tests and for curious people at the console: the latest server
// messages, the heading last sent, the page's route.
const debug = {};
window.__territory = debug;

const root = document.getElementById('main');
let current = null;

function show() {
  const route = parseRoute(location.hash);
  const page = PAGES[route.page] ?? PAGES.notfound;
  try {
    current?.unmount?.();
  } catch (e) {
    console.warn('unmount failed', e);
  }
  for (const k of Object.keys(debug)) delete debug[k];
  debug.route = route;
  debug.page = route.page;
  document.title = `${page.title} · Territory`;
  for (const a of document.querySelectorAll('nav a[data-nav]')) {
    if (a.dataset.nav === page.nav) a.setAttribute('aria-current', 'page');
    else a.removeAttribute('aria-current');
  }
  root.replaceChildren();
  current = page.mount(root, route, { debug }) ?? {};
  root.focus({ preventScroll: true });
  window.scrollTo(0, 0);
}

function loop(now) {
  try {
    current?.frame?.(now);
  } catch (e) {
    // One bad frame must not stop the loop; the error still reaches the console.
    console.error(e);
  }
  requestAnimationFrame(loop);
}

// The skip link moves the focus without touching the hash, which the router owns.
document.getElementById('skip')?.addEventListener('click', (ev) => {
  ev.preventDefault();
  root.focus();
});

window.addEventListener('hashchange', show);
show();
requestAnimationFrame(loop);
