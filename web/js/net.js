//! Speaks the server's protocol (docs/protocol.md): REST calls under `/api`, the live session's
//! WebSocket with reconnection, a training job's Server-Sent Events and the merge of their curve
//! patches, and the owner tokens of what this browser created. It knows the wire shapes of
//! `proto` and nothing of the page: callers get parsed messages through callbacks.

import { decodeState } from './frame.js';
import { ACTIVE_JOB_STATUSES, ClientMessage, ErrorCode, ServerMessage, SessionStatus } from './words.js';

/** The protocol this client asks for in `hello`: 2, the JSON messages with binary state frames. */
export const PROTOCOL_VERSION = 2;

/** An error answer of the API: the HTTP status plus the `ErrorBody` (code, message). */
export class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

/**
 * One REST call; resolves to the parsed JSON body (null for an empty one), rejects with ApiError.
 * `owner` is the owner token of the thing the call destroys or changes (cancel, restart, delete,
 * saving a slot's policy): it goes as `Authorization: Bearer`, which the server asks for there.
 */
export async function api(method, path, body, { owner } = {}) {
  const init = { method, headers: { Accept: 'application/json' } };
  if (body !== undefined) {
    init.headers['Content-Type'] = 'application/json';
    init.body = JSON.stringify(body);
  }
  if (owner) init.headers.Authorization = `Bearer ${owner}`;
  let res;
  try {
    res = await fetch(path, init);
  } catch (e) {
    throw new ApiError(0, 'network', `The server cannot be reached (${e.message}).`);
  }
  const text = await res.text();
  let data = null;
  if (text) {
    try {
      data = JSON.parse(text);
    } catch {
      data = null;
    }
  }
  if (!res.ok) {
    const code = data?.code ?? `http_${res.status}`;
    const message = data?.message ?? (text.trim() || res.statusText || `HTTP ${res.status}`);
    throw new ApiError(res.status, code, message);
  }
  return data;
}

export const get = (path) => api('GET', path);
export const post = (path, body, opts) => api('POST', path, body ?? {}, opts);
export const del = (path, opts) => api('DELETE', path, undefined, opts);

/**
 * What to tell a person whose call was refused: for 403 `not_owner` a sentence that says why
 * (this browser does not hold `what`'s owner token), otherwise the server's own message.
 */
export function refusalText(e, what) {
  if (e?.code === ErrorCode.NotOwner) {
    return `This browser does not hold the owner token of ${what}: only the browser that created it (or the server's operator) may do this.`;
  }
  return e?.message ?? String(e);
}

/** The WebSocket URL of a session, on the page's own host. */
export function wsUrl(wsPath, token, loc = globalThis.location) {
  const scheme = loc.protocol === 'https:' ? 'wss:' : 'ws:';
  const q = token ? `?token=${encodeURIComponent(token)}` : '';
  return `${scheme}//${loc.host}${wsPath}${q}`;
}

/** An absolute WebSocket URL (a session's `ws_url`) with the slot's token, if any. */
export function withToken(url, token) {
  if (!token) return url;
  return `${url}${url.includes('?') ? '&' : '?'}token=${encodeURIComponent(token)}`;
}

/** How long a session being handed over may be missing before the connection gives up. */
const MOVE_PATIENCE_MS = 30000;

/** Seconds to wait before reconnect attempt `n` (0-based): 0.5, 1, 2, 4, then 8 at most. */
export function backoffDelay(n) {
  return Math.min(8, 0.5 * 2 ** n);
}

/**
 * A live session's WebSocket that comes back by itself. `onMessage(msg)` gets every server
 * message; `onConnection(state, detail)` hears `connecting`, `open`, `reconnecting` (detail:
 * seconds until the next try and, when known, why), and `closed` (given up: detail says why).
 * A player's token is used up by the connection it opens; the `reconnect` token of each
 * `welcome` replaces it, so a reconnect reclaims the same slot. A session its server hands
 * over says `moved` (where it goes on) and closes with 1012: the connection follows at once,
 * says `moving`, and keeps trying while the session is being taken up there.
 */
export class LiveConnection {
  constructor({ sessionId, wsPath, token, slot, onMessage, onConnection }) {
    this.sessionId = sessionId;
    this.slot = slot;
    this.wsPath = wsPath ?? `/api/sessions/${encodeURIComponent(sessionId)}/ws`;
    // Where the session lives: its `ws_url`, on the node that owns it (asked once, below).
    this.url = null;
    this.asked = false;
    this.token = token ?? null;
    this.onMessage = onMessage;
    this.onConnection = onConnection ?? (() => {});
    this.ws = null;
    this.attempt = 0;
    this.timer = null;
    this.stopped = false;
    // States received as binary frames: what the page reports as `data-binary-states`.
    this.binaryStates = 0;
    // Until this time (ms) the session is being handed over: "gone" is not final yet.
    this.movingUntil = 0;
  }

  connect() {
    if (this.stopped) return;
    this.onConnection(this.attempt ? 'reconnecting' : 'connecting', {});
    if (!this.asked) {
      // In a cluster the session lives on one node, which its `ws_url` names (a proxy routes
      // there); a lone server's `ws_url` is its own address.
      this.asked = true;
      get(`/api/sessions/${encodeURIComponent(this.sessionId)}`)
        .then((info) => {
          this.url = info.ws_url || null;
        })
        .catch(() => {})
        .finally(() => this.connect());
      return;
    }
    let ws;
    try {
      ws = new WebSocket(this.url ? withToken(this.url, this.token) : wsUrl(this.wsPath, this.token));
    } catch (e) {
      this.retry(String(e.message));
      return;
    }
    this.ws = ws;
    ws.binaryType = 'arraybuffer';
    let opened = false;
    ws.onopen = () => {
      opened = true;
      ws.send(JSON.stringify({ type: ClientMessage.Hello, protocol: PROTOCOL_VERSION }));
    };
    ws.onmessage = (ev) => this.received(ev);
    ws.onclose = (ev) => this.closed(ws, ev, opened);
  }

  /** One message of the socket: a state (binary, protocol 2) or JSON text. */
  received(ev) {
    let msg;
    try {
      msg = typeof ev.data === 'string' ? JSON.parse(ev.data) : decodeState(ev.data);
    } catch {
      return;
    }
    this.binaryStates += typeof ev.data === 'string' ? 0 : 1;
    if (msg.type === ServerMessage.Welcome) {
      this.attempt = 0;
      this.movingUntil = 0;
      if (msg.reconnect) this.token = msg.reconnect;
      this.onConnection('open', {});
    }
    if (msg.type === ServerMessage.Moved) {
      // Where the game goes on (the same id), and the slot's token there.
      this.url = msg.ws_url || this.url;
      if (msg.reconnect) this.token = msg.reconnect;
      this.movingUntil = Date.now() + MOVE_PATIENCE_MS;
      this.onConnection('moving', {});
    }
    this.onMessage(msg);
  }

  /** The socket `ws` closed: reconnect, follow a hand-off, or stop with the reason. */
  closed(ws, ev, opened) {
    if (this.ws !== ws) return;
    this.ws = null;
    if (this.stopped) return;
    // 1002: the server speaks another protocol version; trying again cannot help.
    if (ev.code === 1002) {
      this.stop();
      this.onConnection('closed', { reason: ev.reason || 'The server speaks another protocol version.' });
      return;
    }
    // Handed over: go where it went on at once (the node there adopts it when asked).
    if (ev.code === 1012 && this.movingUntil) {
      clearTimeout(this.timer);
      this.timer = setTimeout(() => this.connect(), 0);
      return;
    }
    // Moving: the game is on its way to where `moved` said; nothing to ask until it is there.
    if (Date.now() < this.movingUntil) {
      this.retry('the game is moving to another server');
      return;
    }
    this.diagnose(opened).then((verdict) => {
      if (this.stopped) return;
      if (verdict.fatal) {
        this.stop();
        this.onConnection('closed', { reason: verdict.reason });
      } else {
        this.retry(verdict.reason);
      }
    });
  }

  /**
   * Why the socket closed, asked of the REST API (a browser sees no status code of a refused
   * upgrade): a session that is gone ends the retries; a slot held by another connection (409
   * at the upgrade) is said so and retried.
   */
  async diagnose(opened) {
    try {
      const info = await get(`/api/sessions/${encodeURIComponent(this.sessionId)}`);
      if (info.status === SessionStatus.Lost) {
        return { fatal: true, reason: 'The server that ran this game stopped: the game is lost.' };
      }
      if (!opened && this.token && this.slot !== undefined) {
        const s = info.slots?.find((x) => x.slot === this.slot);
        if (s?.connected) return { fatal: false, reason: 'another window controls this slot' };
        // Refused while nobody holds the slot: the token was used up elsewhere, or the slot
        // was left for longer than the server keeps it (403 token_used, 410 token_expired).
        if (s?.connected === false) {
          return { fatal: true, reason: `This tab's token no longer opens slot ${this.slot}: it was used by another window, or the slot was left for too long.` };
        }
      }
      return { fatal: false, reason: '' };
    } catch (e) {
      if (e.status === 404) return { fatal: true, reason: 'This session no longer exists.' };
      return { fatal: false, reason: e.code === 'network' ? 'the server cannot be reached' : '' };
    }
  }

  retry(reason) {
    // Not known yet where the session lives: ask again before the next attempt.
    if (!this.url) this.asked = false;
    const delay = backoffDelay(this.attempt++);
    this.onConnection('reconnecting', { delay, reason, attempt: this.attempt, moving: Date.now() < this.movingUntil });
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.connect(), delay * 1000);
  }

  /** Sends a client message; false when the socket is not open (the message is dropped). */
  send(msg) {
    if (!this.ws || this.ws.readyState !== 1) return false;
    this.ws.send(JSON.stringify(msg));
    return true;
  }

  stop() {
    this.stopped = true;
    clearTimeout(this.timer);
    const ws = this.ws;
    this.ws = null;
    if (ws && ws.readyState <= 1) ws.close(1000);
  }
}

/**
 * Follows a training job's events (`GET /api/jobs/{id}/events`): `onJob(JobInfo)` when the job
 * changed, and `onCurve(JobCurve)` with a curve patch: the first holds the whole curve so far,
 * each later one only the epochs that changed since (merge them with `mergeCurve`). The server
 * ends the stream once the job is final; an `EventSource` would reconnect by itself, so it is
 * closed here as soon as a final status is seen (a reconnected stream starts over with the whole
 * curve, so no patch is lost in between). Returns a function that stops following.
 */
export function followJob(id, { onJob, onCurve, onTrouble }) {
  const es = new EventSource(`/api/jobs/${encodeURIComponent(id)}/events`);
  let final = false;
  es.addEventListener('job', (ev) => {
    const job = JSON.parse(ev.data);
    onJob(job);
    if (isFinalJob(job.status)) {
      final = true;
      // Let a curve event that follows in the same burst arrive before closing.
      setTimeout(() => es.close(), 300);
    }
  });
  es.addEventListener('curve', (ev) => onCurve(JSON.parse(ev.data)));
  es.onerror = () => {
    if (final) es.close();
    else onTrouble?.();
  };
  return () => es.close();
}

/** Whether a job's status is its last word (any status but `queued` and `running`). */
export function isFinalJob(status) {
  return !ACTIVE_JOB_STATUSES.includes(status);
}

/**
 * A `JobCurve` patch merged into the whole curve the page keeps: `patch.mean[i]` (and stderr) is
 * epoch index `first + i` of a curve `epochs` long, so it is written there and the copy is cut or
 * extended to `epochs`. The result is a new stride-1 curve from epoch 0; `base` is not changed.
 * A patch from epoch 0 that covers the whole curve replaces whatever was kept. A thinned patch
 * (stride above 1), or a partial one on top of no stride-1 curve, cannot give a stride-1 copy:
 * the answer is null and the caller fetches the curve again. Epochs no patch has given yet (a
 * patch that starts past the end of the copy) are NaN, which the drawing leaves out.
 */
export function mergeCurve(base, patch) {
  const first = patch.first ?? 0;
  if ((patch.stride ?? 1) !== 1) return null;
  const mean = patch.mean ?? [];
  const se = patch.stderr ?? [];
  // A server without patches sent no `epochs`: its curves were whole.
  const epochs = patch.epochs ?? first + mean.length;
  const whole = first === 0 && mean.length >= epochs;
  const usable = base && (base.stride ?? 1) === 1 && (base.first ?? 0) === 0;
  if (!whole && !usable) return null;
  const out = {
    mean: whole ? [] : base.mean.slice(0, epochs),
    stderr: whole ? [] : (base.stderr ?? []).slice(0, epochs),
    optimal: patch.optimal ?? base?.optimal,
    first: 0,
    stride: 1,
    epochs,
  };
  if (!Number.isFinite(out.optimal)) delete out.optimal;
  for (let k = out.mean.length; k < epochs; k++) out.mean.push(NaN);
  for (let k = out.stderr.length; k < epochs; k++) out.stderr.push(NaN);
  for (let i = 0; i < mean.length && first + i < epochs; i++) {
    out.mean[first + i] = mean[i];
    out.stderr[first + i] = se[i] ?? NaN;
  }
  return out;
}

/** Saving a human slot's token so a reload or a reconnect reclaims the slot (per browser tab). */
export const tokens = {
  key: (sessionId) => `territory.tokens.${sessionId}`,
  all(sessionId, store = globalThis.sessionStorage) {
    try {
      return JSON.parse(store.getItem(this.key(sessionId)) ?? '{}');
    } catch {
      return {};
    }
  },
  save(sessionId, slot, token, store = globalThis.sessionStorage) {
    const all = this.all(sessionId, store);
    all[slot] = token;
    store.setItem(this.key(sessionId), JSON.stringify(all));
  },
  /** The token of `slot`, or of the lowest slot held when `slot` is not given. */
  get(sessionId, slot, store = globalThis.sessionStorage) {
    const all = this.all(sessionId, store);
    if (slot !== undefined && slot !== null) return all[slot] ? { slot: Number(slot), token: all[slot] } : null;
    const slots = Object.keys(all).map(Number).sort((a, b) => a - b);
    return slots.length ? { slot: slots[0], token: all[slots[0]] } : null;
  },
};

/** What this browser can own: the kinds of thing whose creation answers an owner token. */
export const OWNED_KINDS = ['session', 'job', 'policy'];

/**
 * The owner tokens of what this browser created (sessions, jobs, uploaded policies), kept in
 * localStorage so a reload, another tab or tomorrow may still cancel or delete them: the server
 * shows a token only in the creation answer and keeps only its hash. One JSON list under one
 * key, oldest first, at most `limit` entries: past that the oldest are dropped, since a browser
 * that created hundreds of things cares least about the first ones. `store` is injectable for
 * tests; a browser that refuses storage (private mode, quota) just holds no token, and the
 * controls that need one stay hidden.
 */
export const owned = {
  key: 'territory.owned',
  limit: 300,
  all(store = localStore()) {
    try {
      const list = JSON.parse(store?.getItem(this.key) ?? '[]');
      return Array.isArray(list) ? list.filter((e) => e && OWNED_KINDS.includes(e.kind) && typeof e.id === 'string' && typeof e.token === 'string') : [];
    } catch {
      return [];
    }
  },
  write(list, store) {
    try {
      store?.setItem(this.key, JSON.stringify(list));
    } catch {
      // Storage full or refused: the token is lost, which only hides a control.
    }
  },
  save(kind, id, token, store = localStore()) {
    checkKind(kind);
    if (!id || !token) return;
    const list = this.all(store).filter((e) => !(e.kind === kind && e.id === id));
    list.push({ kind, id, token });
    this.write(list.slice(-this.limit), store);
  },
  /** The owner token of `kind` `id`, or null when this browser did not create it. */
  get(kind, id, store = localStore()) {
    checkKind(kind);
    return this.all(store).find((e) => e.kind === kind && e.id === id)?.token ?? null;
  },
  forget(kind, id, store = localStore()) {
    checkKind(kind);
    const list = this.all(store);
    const kept = list.filter((e) => !(e.kind === kind && e.id === id));
    if (kept.length !== list.length) this.write(kept, store);
  },
};

function checkKind(kind) {
  // A misspelt kind would silently hold nothing; it is a mistake in the page, said at once.
  if (!OWNED_KINDS.includes(kind)) throw new TypeError(`unknown owned kind ${kind}`);
}

/**
 * A JSON value this browser remembers under `key` (the chosen level, the ratios of past games):
 * `fallback` when there is none, it cannot be read or storage is refused.
 */
export const remembered = {
  get(key, fallback, store = localStore()) {
    try {
      return JSON.parse(store?.getItem(key) ?? 'null') ?? fallback;
    } catch {
      return fallback;
    }
  },
  set(key, value, store = localStore()) {
    try {
      store?.setItem(key, JSON.stringify(value));
    } catch {
      // Storage full or refused: only a convenience is lost.
    }
  },
};

// Reading `localStorage` itself throws where the browser refuses storage to the page.
function localStore() {
  try {
    return globalThis.localStorage ?? null;
  } catch {
    return null;
  }
}
