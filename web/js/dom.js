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

/** A definition list of facts (`dl.facts`): one `[term, dd]` pair a fact, the `dd` made by the page. */
export function facts(...pairs) {
  return h('dl', { class: 'facts' }, pairs.map(([term, dd]) => [h('dt', {}, term), dd]));
}

/** A table that may scroll sideways (`div.table-wrap`): its id, its column headings and its body. */
export function table(id, headings, tbody) {
  return h('div', { class: 'table-wrap' }, h('table', { id }, h('thead', {}, h('tr', {}, headings.map((t) => h('th', { scope: 'col' }, t)))), tbody));
}

/** A page's links to elsewhere (`p.links`): one `[href, text]` pair a link, with dots between. */
export function links(...pairs) {
  return h(
    'p',
    { class: 'links' },
    pairs.map(([href, text], k) => [k ? ' · ' : null, h('a', { href }, text)]),
  );
}

/**
 * What a button that starts something does: it is disabled and `errorEl` emptied while `action`
 * runs; when `action` fails, `errorEl` says `${failure}: ${message}` and the button comes back.
 * On success it stays disabled, since the page moves on.
 */
export async function attempt(button, errorEl, failure, action) {
  button.disabled = true;
  replace(errorEl);
  try {
    await action();
  } catch (e) {
    replace(errorEl, errorBox(`${failure}: ${e.message}`));
    button.disabled = false;
  }
}

/**
 * A table body whose rows are kept by id across refreshes, so a row (and what has the focus in
 * it) stays while its cells change. `make(id)` gives `{tr, cells}`; `update(row, item)` fills it.
 */
export class KeptRows {
  constructor(tbody, make, update) {
    this.tbody = tbody;
    this.make = make;
    this.update = update;
    this.rows = new Map();
  }

  /** Shows `items` (each with an `id`) in their order; with `prune`, the rows of ids not among them go. */
  show(items, { prune = false } = {}) {
    for (const item of items) {
      let row = this.rows.get(item.id);
      if (!row) {
        row = this.make(item.id);
        this.rows.set(item.id, row);
      }
      this.update(row, item);
      this.tbody.append(row.tr);
    }
    if (!prune) return;
    const seen = new Set(items.map((item) => item.id));
    for (const [id, row] of this.rows) {
      if (!seen.has(id)) {
        row.tr.remove();
        this.rows.delete(id);
      }
    }
  }
}
