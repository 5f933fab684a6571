//! Binds the keyboard, the mouse and touch to callbacks in canvas CSS pixels and key codes; it
//! knows nothing of the game or the network. `bindInput` returns the function that unbinds it all.

import { STEER_KEYS } from './state.js';

/** Whether a key event belongs to a form control that uses the keys itself. */
function typingInto(target) {
  if (!target || !target.tagName) return false;
  if (target.isContentEditable) return true;
  const tag = target.tagName.toLowerCase();
  if (tag === 'textarea' || tag === 'select') return true;
  if (tag !== 'input') return false;
  // Checkboxes and buttons do not use arrows; text, number and range inputs do.
  return !['checkbox', 'radio', 'button', 'submit', 'reset'].includes(target.type);
}

/**
 * Handlers, each optional:
 * - `onSteer(held)`: the set of steering key codes held changed (arrows, WASD).
 * - `onAim(x, y, pointerType)`: the pointer moved over the canvas (a mouse anywhere on it, a
 *   finger or pen while touching), in canvas CSS pixels.
 * - `onKey(code, event)`: any other key press; return true when it was used (its default
 *   action is then prevented).
 */
export function bindInput(canvas, { onSteer, onAim, onKey } = {}) {
  const held = new Set();
  const controllers = new AbortController();
  const opts = { signal: controllers.signal };

  window.addEventListener(
    'keydown',
    (ev) => {
      if (ev.ctrlKey || ev.metaKey || ev.altKey || typingInto(ev.target)) return;
      if (onSteer && STEER_KEYS[ev.code]) {
        ev.preventDefault();
        if (!held.has(ev.code)) {
          held.add(ev.code);
          onSteer(new Set(held));
        }
        return;
      }
      if (onKey && !ev.repeat && onKey(ev.code, ev)) ev.preventDefault();
    },
    opts,
  );
  window.addEventListener(
    'keyup',
    (ev) => {
      if (held.delete(ev.code)) onSteer?.(new Set(held));
    },
    opts,
  );
  // A key released while the window was not focused sends no keyup: forget every key.
  window.addEventListener(
    'blur',
    () => {
      if (held.size) {
        held.clear();
        onSteer?.(new Set());
      }
    },
    opts,
  );

  if (canvas && onAim) {
    const aim = (ev) => {
      const r = canvas.getBoundingClientRect();
      onAim(ev.clientX - r.left, ev.clientY - r.top, ev.pointerType);
    };
    canvas.addEventListener(
      'pointermove',
      (ev) => {
        if (ev.pointerType === 'mouse' || ev.buttons) aim(ev);
      },
      opts,
    );
    canvas.addEventListener(
      'pointerdown',
      (ev) => {
        // Keep receiving a finger's moves even when it slides off the canvas.
        if (ev.pointerType !== 'mouse') canvas.setPointerCapture?.(ev.pointerId);
        aim(ev);
      },
      opts,
    );
  }
  return () => controllers.abort();
}
