//! Hash routes of the single page: `#/lobby`, `#/game/ID`, `#/watch/ID`, `#/training`,
//! `#/job/ID`, `#/replays`, `#/replay/ID`. Pure string handling; it never reads `location`.

const PAGES_WITH_ID = new Set(['game', 'watch', 'job', 'replay']);
const PAGES = new Set(['lobby', 'training', 'replays']);

/** `#/game/s-1?token=ab` -> `{page: 'game', id: 's-1', query: {token: 'ab'}}`. */
export function parseRoute(hash) {
  const raw = (hash || '').replace(/^#/, '');
  const [path, qs = ''] = raw.split('?');
  const parts = path.split('/').filter(Boolean).map(decodeURIComponent);
  const query = Object.fromEntries(new URLSearchParams(qs));
  if (parts.length === 0) return { page: 'lobby', id: null, query };
  const [page, id] = parts;
  if (PAGES.has(page) && parts.length === 1) return { page, id: null, query };
  if (PAGES_WITH_ID.has(page) && parts.length === 2) return { page, id, query };
  return { page: 'notfound', id: null, query, path };
}

/** The hash of a page: `href('game', 's-1')` -> `#/game/s-1`. */
export function href(page, id) {
  return id ? `#/${page}/${encodeURIComponent(id)}` : `#/${page}`;
}
