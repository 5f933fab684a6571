// Unit tests of input.js with a stand-in window (an EventTarget): which keys steer, what the
// other keys do, and that the returned function unbinds everything.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { bindInput } from '../js/input.js';
import { keysToHeading } from '../js/state.js';

function key(type, code, extra = {}) {
  return Object.assign(new Event(type, { cancelable: true }), { code, repeat: false, ctrlKey: false, metaKey: false, altKey: false }, extra);
}

test('steering keys are tracked while held, other keys are passed on, unbind stops it all', () => {
  globalThis.window = new EventTarget();
  const seen = [];
  const others = [];
  const unbind = bindInput(null, {
    onSteer: (held) => seen.push(keysToHeading(held)),
    onKey: (code) => {
      others.push(code);
      return code === 'KeyO';
    },
  });
  const down = key('keydown', 'ArrowDown');
  window.dispatchEvent(down);
  assert.equal(down.defaultPrevented, true, 'arrows do not scroll the page');
  window.dispatchEvent(key('keydown', 'ArrowRight'));
  // Auto-repeat of a held key reports nothing new.
  window.dispatchEvent(key('keydown', 'ArrowRight', { repeat: true }));
  window.dispatchEvent(key('keyup', 'ArrowDown'));
  assert.deepEqual(seen, [-Math.PI / 2, -Math.PI / 4, 0]);
  // A lost focus releases every key.
  window.dispatchEvent(new Event('blur'));
  assert.deepEqual(seen.slice(3), [null]);
  const o = key('keydown', 'KeyO');
  window.dispatchEvent(o);
  const x = key('keydown', 'KeyX');
  window.dispatchEvent(x);
  assert.deepEqual(others, ['KeyO', 'KeyX']);
  assert.equal(o.defaultPrevented, true);
  assert.equal(x.defaultPrevented, false, 'unused keys keep their default');
  // Shortcuts of the browser (Ctrl+D) are left alone.
  window.dispatchEvent(key('keydown', 'KeyD', { ctrlKey: true }));
  assert.equal(seen.length, 4);
  unbind();
  window.dispatchEvent(key('keydown', 'ArrowUp'));
  window.dispatchEvent(key('keydown', 'KeyO'));
  assert.equal(seen.length, 4);
  assert.equal(others.length, 2);
  delete globalThis.window;
});
