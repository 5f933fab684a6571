//! Speaks the server's protocol (docs/protocol.md): REST calls under `/api`, the live session's
//! WebSocket with reconnection, and a training job's Server-Sent Events. It knows the wire
//! shapes of `proto` and nothing of the page: callers get parsed messages through callbacks.

import { decodeState } from './frame.js';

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

/** One REST call; resolves to the parsed JSON body (null for an empty one), rejects with ApiError. */
export async function api(method, path, body) {
  const init = { method, headers: { Accept: 'application/json' } };
  if (body !== undefined) {
    init.headers['Content-Type'] = 'application/json';
    init.body = JSON.stringify(body);
  }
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
export const post = (path, body) => api('POST', path, body ?? {});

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

/** Seconds to wait before reconnect attempt `n` (0-based): 0.5, 1, 2, 4, then 8 at most. */
export function backoffDelay(n) {
  return Math.min(8, 0.5 * 2 ** n);
}

/**
 * A live session's WebSocket that comes back by itself. `onMessage(msg)` gets every server
 * message; `onConnection(state, detail)` hears `connecting`, `open`, `reconnecting` (detail:
 * seconds until the next try and, when known, why), and `closed` (given up: detail says why).
 * A player's token is used up by the connection it opens; the `reconnect` token of each
 * `welcome` replaces it, so a reconnect reclaims the same slot.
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
      ws.send(JSON.stringify({ type: 'hello', protocol: PROTOCOL_VERSION }));
    };
    ws.onmessage = (ev) => {
      let msg;
      try {
        // Binary frames are states (protocol 2); everything else is JSON text.
        msg = typeof ev.data === 'string' ? JSON.parse(ev.data) : decodeState(ev.data);
      } catch {
        return;
      }
      this.binaryStates += typeof ev.data === 'string' ? 0 : 1;
      if (msg.type === 'welcome') {
        this.attempt = 0;
        if (msg.reconnect) this.token = msg.reconnect;
        this.onConnection('open', {});
      }
      this.onMessage(msg);
    };
    ws.onclose = (ev) => {
      if (this.ws !== ws) return;
      this.ws = null;
      if (this.stopped) return;
      // 1002: the server speaks another protocol version; trying again cannot help.
      if (ev.code === 1002) {
        this.stop();
        this.onConnection('closed', { reason: ev.reason || 'The server speaks another protocol version.' });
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
    };
  }

  /**
   * Why the socket closed, asked of the REST API (a browser sees no status code of a refused
   * upgrade): a session that is gone ends the retries; a slot held by another connection (409
   * at the upgrade) is said so and retried.
   */
  async diagnose(opened) {
    try {
      const info = await get(`/api/sessions/${encodeURIComponent(this.sessionId)}`);
      if (info.status === 'lost') {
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
    this.onConnection('reconnecting', { delay, reason, attempt: this.attempt });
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
 * Follows a training job's events (`GET /api/jobs/{id}/events`): `onJob(JobInfo)` and
 * `onCurve(JobCurve)`. The server ends the stream once the job is final; an `EventSource`
 * would reconnect by itself, so it is closed here as soon as a final status is seen.
 * Returns a function that stops following.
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

export function isFinalJob(status) {
  return !['queued', 'running'].includes(status);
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
