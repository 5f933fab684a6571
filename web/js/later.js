//! A page's timers: what it asks to run later runs only while the page is shown, and leaving the
//! page clears what is still pending. No DOM here.

export class Timers {
  constructor() {
    this.alive = true;
    this.pending = new Set();
  }

  /** Runs `f` after `ms` milliseconds, unless the page was left by then. */
  later(f, ms) {
    const t = setTimeout(() => {
      this.pending.delete(t);
      if (this.alive) f();
    }, ms);
    this.pending.add(t);
  }

  /** The page is left: nothing pending runs. */
  stop() {
    this.alive = false;
    this.pending.forEach(clearTimeout);
    this.pending.clear();
  }
}
