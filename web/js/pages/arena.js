//! The game layout the live game and the replay share: the arena's canvas on a stage beside a
//! panel, the canvas sized to fit the stage and the window, and one picture of the arena drawn at
//! the screen's pixel ratio. What a page shows in its panel, and what it draws, is the page's.

import { h, replace } from '../dom.js';
import { drawGame, sizeCanvas } from '../render.js';
import { fitAspect } from '../state.js';

// A tiny window still shows an arena this big (CSS pixels), and the stage keeps a margin below.
const MIN_WIDTH = 200;
const MIN_HEIGHT = 220;
const BOTTOM_MARGIN = 12;

/**
 * The box the arena must fit in, in CSS pixels: the stage's width, and the window's height below
 * the stage's top (a stage scrolled above the window counts from the window's top).
 */
export function arenaBox(stageWidth, windowHeight, stageTop) {
  return [Math.max(MIN_WIDTH, stageWidth), Math.max(MIN_HEIGHT, windowHeight - Math.max(0, stageTop) - BOTTOM_MARGIN)];
}

/**
 * Fills `root` with the game layout: a stage with the arena's canvas (`canvas#arena`, with
 * `canvasAttrs`) and `over` (what floats on it), beside `aside.panel` holding `panel`. Returns
 * the canvas and an `ArenaCanvas` that draws on it.
 */
export function mountGameLayout(root, { canvasAttrs, over = [], panel }) {
  const canvas = h('canvas', { id: 'arena', ...canvasAttrs });
  const stage = h('div', { class: 'stage' }, canvas, over);
  replace(root, h('div', { class: 'game-layout' }, stage, h('aside', { class: 'panel' }, panel)));
  return { canvas, arena: new ArenaCanvas(canvas, stage) };
}

/**
 * The arena's canvas: sized when first drawn and again after the window is resized (or
 * `resize()` is called), so a frame costs no layout. `stop()` when the page goes.
 */
export class ArenaCanvas {
  constructor(canvas, stage) {
    this.canvas = canvas;
    this.stage = stage;
    this.size = null;
    this.onResize = () => this.resize();
    window.addEventListener('resize', this.onResize);
  }

  /** The size is measured again at the next picture. */
  resize() {
    this.size = null;
  }

  /** Draws `scene` (drawGame's, without its size) and returns the view used. */
  draw(scene) {
    if (!this.size) {
      const rect = this.stage.getBoundingClientRect();
      const [w, hgt] = arenaBox(this.stage.clientWidth, window.innerHeight, rect.top);
      this.size = fitAspect(scene.scenario.arena, w, hgt);
      sizeCanvas(this.canvas, this.size[0], this.size[1]);
    }
    const ctx = this.canvas.getContext('2d');
    const ratio = window.devicePixelRatio || 1;
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    return drawGame(ctx, { ...scene, cssW: this.size[0], cssH: this.size[1] });
  }

  stop() {
    window.removeEventListener('resize', this.onResize);
  }
}
