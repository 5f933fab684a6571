//! Protocol 2's binary state frame (docs/protocol.md, `proto/src/frame.rs`): decoded with a
//! DataView into the very object a JSON `state` message parses to, numbers rounded to f32 as
//! sent. Pure: no DOM, no socket.

import { SESSION_STATUSES, ROLES, ServerMessage } from './words.js';

// The status and role bytes index the schemas' lists, in their order.
const STATUS = SESSION_STATUSES;
const ROLE = ROLES;
const HEADER = 16;
const PLAYER = 16;
const CIRCLE = 24;
const POINT = 16;

/** Why bytes are not a state frame. */
export class FrameError extends Error {}

function need(view, bytes) {
  if (view.byteLength < bytes) {
    throw new FrameError(`the frame says ${bytes} bytes, it has ${view.byteLength}`);
  }
}

function code(table, c, field) {
  const v = table[c];
  if (v === undefined) throw new FrameError(`unknown ${field} code ${c}`);
  return v;
}

/** The `state` message a binary frame (an ArrayBuffer) carries; throws FrameError when it is not one. */
export function decodeState(buffer) {
  const v = new DataView(buffer);
  if (v.byteLength < HEADER) {
    throw new FrameError(`a state frame is at least ${HEADER} bytes, this one ${v.byteLength}`);
  }
  const kind = v.getUint8(0);
  if (kind !== 1 && kind !== 2) throw new FrameError(`unknown frame kind ${kind}`);
  const status = code(STATUS, v.getUint8(1), 'status');
  const n = v.getUint16(2, true);
  const msg = { type: ServerMessage.State, tick: v.getUint32(4, true), time: v.getFloat64(8, true), status, players: [] };
  let at = HEADER;
  need(v, at + PLAYER * n);
  for (let k = 0; k < n; k++, at += PLAYER) {
    const active = v.getUint8(at + 3);
    if (active > 1) throw new FrameError(`unknown active code ${active}`);
    msg.players.push({
      slot: v.getUint16(at, true),
      role: code(ROLE, v.getUint8(at + 2), 'role'),
      x: v.getFloat32(at + 4, true),
      y: v.getFloat32(at + 8, true),
      heading: v.getFloat32(at + 12, true),
      active: active === 1,
    });
  }
  if (kind === 2) {
    need(v, at + 4);
    const c = v.getUint16(at, true);
    const m = v.getUint16(at + 2, true);
    at += 4;
    need(v, at + CIRCLE * c + POINT * m);
    const circles = [];
    for (let k = 0; k < c; k++, at += CIRCLE) {
      const shape = v.getUint8(at + 4);
      if (shape > 1) throw new FrameError(`unknown shape code ${shape}`);
      const circle = {
        guard: v.getUint16(at, true),
        invader: v.getUint16(at + 2, true),
        kind: shape === 0 ? 'circle' : 'line',
        centre: [v.getFloat32(at + 8, true), v.getFloat32(at + 12, true)],
      };
      const a = v.getFloat32(at + 16, true);
      const b = v.getFloat32(at + 20, true);
      if (shape === 0) circle.radius = a;
      else circle.normal = [a, b];
      circles.push(circle);
    }
    const optimal = [];
    for (let k = 0; k < m; k++, at += POINT) {
      optimal.push({
        invader: v.getUint16(at, true),
        point: [v.getFloat32(at + 4, true), v.getFloat32(at + 8, true)],
        payoff: v.getFloat32(at + 12, true),
      });
    }
    msg.overlay = { circles, optimal };
  }
  if (at !== v.byteLength) throw new FrameError(`the frame says ${at} bytes, it has ${v.byteLength}`);
  return msg;
}
