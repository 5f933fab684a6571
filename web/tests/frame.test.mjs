// Unit tests of web/js/frame.js against frames the Rust build writes (proto/src/frame.rs keeps
// the fixtures equal to what it encodes).
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { decodeState, FrameError } from '../js/frame.js';

function fixture(name) {
  const bin = readFileSync(new URL(`./fixtures/${name}.bin`, import.meta.url));
  const buffer = bin.buffer.slice(bin.byteOffset, bin.byteOffset + bin.byteLength);
  const json = JSON.parse(readFileSync(new URL(`./fixtures/${name}.json`, import.meta.url), 'utf8'));
  return { buffer, json };
}

test('a binary state decodes to the JSON state, as the server sent it', () => {
  for (const name of ['state-v2', 'state-v2-overlay']) {
    const { buffer, json } = fixture(name);
    assert.deepEqual(decodeState(buffer), json, name);
  }
});

test('a broken frame is refused, never misread', () => {
  const { buffer } = fixture('state-v2-overlay');
  for (let k = 0; k < buffer.byteLength; k++) {
    assert.throws(() => decodeState(buffer.slice(0, k)), FrameError, `cut at ${k}`);
  }
  const long = new Uint8Array(buffer.byteLength + 1);
  long.set(new Uint8Array(buffer));
  assert.throws(() => decodeState(long.buffer), /says 132 bytes, it has 133/);
  const bad = new Uint8Array(buffer.slice(0));
  bad[0] = 9;
  assert.throws(() => decodeState(bad.buffer), /unknown frame kind 9/);
  bad[0] = 1;
  bad[1] = 7;
  assert.throws(() => decodeState(bad.buffer), /unknown status code 7/);
});
