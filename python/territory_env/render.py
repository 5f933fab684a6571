"""Frames of a game as RGB arrays, drawn with numpy alone: the arena, the territory, each
player (guards blue with their capture radius, invaders red, grey once they stopped) and the
trails of the game so far. What every environment's `render()` answers under
`render_mode="rgb_array"`.

Drawing is what this module does; what it draws comes from the core (`state()`: `x, y,
heading, active` a slot).
"""

from __future__ import annotations

import numpy as np

BACKGROUND = (245, 245, 240)
TERRITORY = (120, 190, 120)
GUARD = (40, 90, 200)
INVADER = (210, 50, 40)
STOPPED = (150, 150, 150)
CAPTURE = (170, 190, 230)
#: A player's disc, in game units (the scenarios' arenas are some 30 units a side).
PLAYER_RADIUS = 0.5


class Canvas:
    """Frames of one scenario's games, `size` pixels along the arena's longer side."""

    def __init__(self, scenario: dict, size: int = 300):
        a = scenario["arena"]
        self.x0, self.y1 = a["x_min"], a["y_max"]
        self.scale = size / max(a["x_max"] - a["x_min"], a["y_max"] - a["y_min"])
        self.shape = (
            max(1, round((a["y_max"] - a["y_min"]) * self.scale)),
            max(1, round((a["x_max"] - a["x_min"]) * self.scale)),
        )
        self.guards = np.array([p["role"] == "guard" for p in scenario["players"]])
        self.capture = scenario["capture_radius"]
        self.base = np.empty(self.shape + (3,), dtype=np.uint8)
        self.base[:] = BACKGROUND
        t = scenario["territory"]
        self._disc(self.base, t["center"][0], t["center"][1], t["radius"], TERRITORY)

    def pixel(self, x: float, y: float) -> tuple[int, int]:
        """The (row, column) of the point (x, y) of the arena, y upwards."""
        return int((self.y1 - y) * self.scale), int((x - self.x0) * self.scale)

    def _disc(self, img, x, y, r, colour, ring=False):
        """Fills the disc (or, with `ring`, draws the circle) of radius r about (x, y)."""
        h, w = self.shape
        r_px = max(r * self.scale, 1.0)
        cy, cx = (self.y1 - y) * self.scale, (x - self.x0) * self.scale
        top, bottom = max(0, int(cy - r_px - 1)), min(h, int(cy + r_px + 2))
        left, right = max(0, int(cx - r_px - 1)), min(w, int(cx + r_px + 2))
        if top >= bottom or left >= right:
            return
        rows = np.arange(top, bottom)[:, None] + 0.5 - cy
        cols = np.arange(left, right)[None, :] + 0.5 - cx
        d = np.sqrt(rows**2 + cols**2)
        mask = np.abs(d - r_px) <= 0.7 if ring else d <= r_px
        img[top:bottom, left:right][mask] = colour

    def frame(self, state: np.ndarray, trail: list[np.ndarray] | None = None) -> np.ndarray:
        """The frame of a game at `state` (`x, y, heading, active` a slot) after the states of
        `trail` (each the same), as an array `(height, width, 3)` of uint8."""
        img = self.base.copy()
        s = np.asarray(state, dtype=np.float64).reshape(-1, 4)
        h, w = self.shape
        if trail:
            t = np.asarray(trail, dtype=np.float64).reshape(len(trail), -1, 4)
            rows = np.clip(((self.y1 - t[:, :, 1]) * self.scale).astype(int), 0, h - 1)
            cols = np.clip(((t[:, :, 0] - self.x0) * self.scale).astype(int), 0, w - 1)
            for k, guard in enumerate(self.guards):
                colour = np.array(GUARD if guard else INVADER, dtype=np.float64)
                img[rows[:, k], cols[:, k]] = (0.45 * colour + 0.55 * np.array(BACKGROUND)).astype(np.uint8)
        for k, guard in enumerate(self.guards):
            x, y, _, active = s[k]
            if guard:
                self._disc(img, x, y, self.capture, CAPTURE, ring=True)
            colour = (GUARD if guard else INVADER) if active else STOPPED
            self._disc(img, x, y, PLAYER_RADIUS, colour)
        return img


class Frames:
    """`render_mode="rgb_array"` for an environment with a `state()` of one game: `render()`
    answers the frame of the game now with its trail since the reset (None without a render
    mode, as Gymnasium's environments do)."""

    render_mode: str | None
    metadata: dict

    def _init_render(self, render_mode: str | None, scenario: dict) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: None or 'rgb_array'")
        self.render_mode = render_mode
        self._canvas = Canvas(scenario) if render_mode else None
        self._trail: list[np.ndarray] = []

    def _noted(self, restart: bool = False) -> None:
        """Notes the state after a reset (`restart`) or a step, for the trails."""
        if self._canvas is None:
            return
        if restart:
            self._trail.clear()
        self._trail.append(self.state().copy())

    def state(self) -> np.ndarray:  # pragma: no cover - every environment has its own
        raise NotImplementedError

    def render(self):
        """The frame of the game now, `(height, width, 3)` uint8, or None without a render mode."""
        if self._canvas is None:
            return None
        return self._canvas.frame(self.state(), self._trail)


class GameTrails:
    """`render_mode="rgb_array"` for n games (`VecEnv`): each game's states since its reset,
    and `render()`'s frames, one a game (Gymnasium's vector convention: a tuple)."""

    def __init__(self, scenario: dict, n: int):
        self.canvas = Canvas(scenario)
        self.trails: list[list[np.ndarray]] = [[] for _ in range(n)]

    def note(self, states: np.ndarray, restarted: np.ndarray | None = None) -> None:
        """Notes every game's state (`(n, 4 slots)`); the games of `restarted` (all when None)
        begin their trails again."""
        for i, trail in enumerate(self.trails):
            if restarted is None or restarted[i]:
                trail.clear()
            trail.append(states[i].copy())

    def frames(self, states: np.ndarray) -> tuple[np.ndarray, ...]:
        return tuple(self.canvas.frame(s, t) for s, t in zip(states, self.trails))
