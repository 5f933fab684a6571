//! Small helpers to build the pages' DOM. Text always goes in as text nodes, never as HTML, so
//! what the server sends cannot inject markup.

/**
 * `h('button', {class: 'primary', onclick: f}, 'Play')`: an element with attributes (`on*`
 * functions become listeners, `false`/`null` attributes are left out) and children (strings
 * become text; arrays are flattened; null is skipped).
 */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs ?? {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k.startsWith('on') && typeof v === 'function') el.addEventListener(k.slice(2), v);
    else if (k === 'class') el.className = v;
    else if (k === 'text') el.textContent = v;
    else if (k in el && typeof v !== 'string') el[k] = v;
    else el.setAttribute(k, v === true ? '' : String(v));
  }
  append(el, children);
  return el;
}

function append(el, children) {
  for (const c of children) {
    if (c === null || c === undefined || c === false) continue;
    if (Array.isArray(c)) append(el, c);
    else el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
}

/** Replaces an element's children. */
export function replace(el, ...children) {
  el.replaceChildren();
  append(el, children);
}

/** Sets text only when it changed, so a 60 Hz loop does not touch the DOM for nothing. */
export function setText(el, text) {
  if (el.textContent !== text) el.textContent = text;
}

/** A number with `digits` decimals, or a dash for a missing one. */
export function fmt(x, digits = 2) {
  return Number.isFinite(x) ? x.toFixed(digits) : '–';
}

/** A Unix-milliseconds date as local date and time. */
export function fmtDate(ms) {
  if (!Number.isFinite(ms)) return '–';
  return new Date(ms).toLocaleString(undefined, { dateStyle: 'short', timeStyle: 'medium' });
}

/** A message line that says what went wrong (role=alert so screen readers say it). */
export function errorBox(message) {
  return h('p', { class: 'error', role: 'alert' }, message);
}
