//! The Apollonius-circle optimal strategy (section 4), generalised to any number of guards.
//!
//! With lambda = V_G / V_I, a guard captures the invader at a point P when it can get within R_C
//! of P no later than the invader gets there: |GP| - R_C <= lambda |IP|. The boundary
//! |GP| - R_C = lambda |IP| is a Cartesian oval; with R_C = 0 it is the Apollonius circle of
//! eqs. (29)-(30) (the perpendicular bisector when lambda = 1). The invader's dominance region is
//! where no guard captures it. The optimal point is the point of that region closest to the
//! territory, among the points the invader reaches along a straight path that stays in the
//! region (a point behind a guard, reachable only by crossing its capture region, does not count);
//! every player playing optimally heads straight at it, recomputed every step. With two guards
//! against the paper's faster invader it is the paper's point O_6.
//!
//! The straight-path condition makes the reachable set star-shaped around the invader, so it is
//! described by one number per direction u: the distance s_max(u) at which the ray first leaves
//! the dominance region (or the arena). Along one ray the point closest to the territory centre is
//! the clamped projection; the optimal point is the best of these over all directions, found by
//! a scan of the circle of directions refined by golden-section search. [`optimal_point`] scans
//! every direction; the [`Planner`] finds the same point probing only the directions that can win
//! (`warm.rs`), which is what makes a step of optimal play cheap.
//!
//! Pure code: no I/O.

use std::f64::consts::{PI, TAU};

use proto::{ApolloniusBoundary, ArenaSpec, Role};

use crate::game::{Game, Vec2, wrap_angle};

/// Directions scanned before refinement. 2 degrees apart; the refinement brackets one interval
/// either side of the best direction.
const SCAN: usize = 180;
/// Golden-section iterations: the bracket of 4 degrees shrinks to 4 * 0.618^40 degrees ~ 1e-8.
const REFINE: usize = 40;

/// The direction of scan sample `k`, in [-pi, pi).
#[inline]
fn scan_angle(k: usize) -> f64 {
    -PI + TAU * k as f64 / SCAN as f64
}

/// The fixed geometry of a scenario that the optimal point depends on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    pub centre: Vec2,
    pub radius: f64,
    pub capture_radius: f64,
    pub arena: ArenaSpec,
    pub boundary: ApolloniusBoundary,
}

impl Geometry {
    pub fn of(game: &Game) -> Self {
        let s = game.scenario().spec();
        Self {
            centre: Vec2::new(s.territory.center[0], s.territory.center[1]),
            radius: s.territory.radius,
            capture_radius: s.capture_radius,
            arena: s.arena,
            boundary: s.apollonius.boundary,
        }
    }

    fn effective_capture_radius(&self) -> f64 {
        match self.boundary {
            ApolloniusBoundary::Oval => self.capture_radius,
            ApolloniusBoundary::Circle => 0.0,
        }
    }
}

/// A guard as the optimal policy sees it: position and speed ratio lambda = V_G / V_I.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pursuer {
    pub pos: Vec2,
    pub lambda: f64,
}

/// The optimal point for one invader.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Optimum {
    /// Where every player heads.
    pub point: Vec2,
    /// The payoff if play ends there: max(0, |O C_T| - R_T).
    pub payoff: f64,
}

/// One guard's capture condition along rays from the invader, with the terms that do not depend
/// on the ray's direction computed once: the search evaluates ~200 rays per step against the same
/// positions.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Threat {
    /// G - I.
    w: Vec2,
    /// |w|^2 - R^2: not positive when the guard already captures at the invader's position.
    c: f64,
    /// 1 - lambda^2.
    a: f64,
    /// R lambda.
    rl: f64,
}

impl Threat {
    #[inline]
    fn new(i: Vec2, g: &Pursuer, rc: f64) -> Self {
        let w = g.pos - i;
        let l = g.lambda;
        Self {
            w,
            c: w.norm_squared() - rc * rc,
            a: 1.0 - l * l,
            rl: rc * l,
        }
    }

    /// The distance along the unit direction `u` to the first point where the guard captures, or
    /// infinity. Solves (1 - l^2) s^2 - 2 (u.w + R l) s + (|w|^2 - R^2) = 0, taking the smallest
    /// non-negative root in the numerically stable form c / (b + sqrt).
    #[inline]
    fn first_capture(&self, u: Vec2) -> f64 {
        if self.c <= 0.0 {
            return 0.0;
        }
        let b = u.dot(&self.w) + self.rl;
        let disc = b * b - self.a * self.c;
        if disc < 0.0 {
            return f64::INFINITY;
        }
        let q = b + disc.sqrt();
        if q <= 0.0 { f64::INFINITY } else { self.c / q }
    }
}

/// The distance along the unit direction `u` from the invader at `i` to the first point where
/// `guard` captures, or infinity (see [`Threat::first_capture`]).
#[cfg(test)]
fn first_capture(i: Vec2, u: Vec2, g: &Pursuer, rc: f64) -> f64 {
    Threat::new(i, g, rc).first_capture(u)
}

/// The distance along `u` from `i` to the arena's edge.
#[inline]
fn arena_exit(i: Vec2, u: Vec2, a: &ArenaSpec) -> f64 {
    let sx = if u.x > 0.0 {
        (a.x_max - i.x) / u.x
    } else if u.x < 0.0 {
        (a.x_min - i.x) / u.x
    } else {
        f64::INFINITY
    };
    let sy = if u.y > 0.0 {
        (a.y_max - i.y) / u.y
    } else if u.y < 0.0 {
        (a.y_min - i.y) / u.y
    } else {
        f64::INFINITY
    };
    sx.min(sy).max(0.0)
}

/// The point of the ray from `i` along the unit direction `u`, cut at `s_max`, that is closest to
/// `centre`, and its distance to `centre`: the clamped projection.
#[inline]
fn point_on_ray(i: Vec2, u: Vec2, s_max: f64, centre: Vec2) -> (Vec2, f64) {
    let s = u.dot(&(centre - i)).clamp(0.0, s_max);
    let p = i + s * u;
    (p, (p - centre).norm())
}

/// The point reached along the unit direction `u` that is closest to the territory centre, and
/// its distance to the centre.
#[inline]
fn best_on_ray(i: Vec2, u: Vec2, guards: &[Pursuer], geo: &Geometry) -> (Vec2, f64) {
    let rc = geo.effective_capture_radius();
    let mut s_max = arena_exit(i, u, &geo.arena);
    for g in guards {
        s_max = s_max.min(Threat::new(i, g, rc).first_capture(u));
    }
    point_on_ray(i, u, s_max, geo.centre)
}

/// The unit direction of angle `phi`.
#[inline]
fn unit(phi: f64) -> Vec2 {
    let (sn, cs) = phi.sin_cos();
    Vec2::new(cs, sn)
}

/// `u` turned by the small angle `x` (at most one scan interval, 2 degrees). The Taylor series
/// stop at x^9 / 9! and x^8 / 8!: the first omitted terms are below 1e-20 for |x| <= 0.035.
///
/// Both searches refine with directions turned from the bracket's centre this way (rather than
/// by `sin_cos` of each probe's angle, which costs several times more), so that the warm search
/// probes exactly the vectors the full scan probes.
#[inline]
fn rotate(u: Vec2, x: f64) -> Vec2 {
    let x2 = x * x;
    let sn = x * (1.0 - x2 / 6.0 * (1.0 - x2 / 20.0 * (1.0 - x2 / 42.0 * (1.0 - x2 / 72.0))));
    let cs = 1.0 - x2 / 2.0 * (1.0 - x2 / 12.0 * (1.0 - x2 / 30.0 * (1.0 - x2 / 56.0)));
    Vec2::new(u.x * cs - u.y * sn, u.y * cs + u.x * sn)
}

/// Golden-section search for the minimum of `f` (a point and its distance) on `[lo, hi]`: the
/// last two directions probed, with their values. Shared by the full scan and the warm start, so
/// that both refine by the same sequence of brackets.
fn golden(
    mut lo: f64,
    mut hi: f64,
    mut f: impl FnMut(f64) -> (Vec2, f64),
) -> [(f64, Vec2, f64); 2] {
    let r = 0.5 * (5f64.sqrt() - 1.0);
    let mut x1 = hi - r * (hi - lo);
    let mut x2 = lo + r * (hi - lo);
    let mut f1 = f(x1);
    let mut f2 = f(x2);
    for _ in 0..REFINE {
        if f1.1 < f2.1 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - r * (hi - lo);
            f1 = f(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + r * (hi - lo);
            f2 = f(x2);
        }
    }
    [(x1, f1.0, f1.1), (x2, f2.0, f2.1)]
}

/// The optimal point of the invader at `i` against `guards`.
pub fn optimal_point(i: Vec2, guards: &[Pursuer], geo: &Geometry) -> Optimum {
    let to_c = geo.centre - i;
    let phi_c = to_c.y.atan2(to_c.x);
    let u_c = unit(phi_c);
    let (p, d) = best_on_ray(i, u_c, guards, geo);
    if d <= geo.radius {
        // The straight path into the territory is free: head for its centre.
        return Optimum {
            point: geo.centre,
            payoff: 0.0,
        };
    }
    let mut best = (phi_c, u_c, p, d);
    for k in 0..SCAN {
        let phi = scan_angle(k);
        let u = unit(phi);
        let (p, d) = best_on_ray(i, u, guards, geo);
        if d < best.3 {
            best = (phi, u, p, d);
        }
    }
    // Refine on the bracket of one scan interval either side of the best direction.
    let h = TAU / SCAN as f64;
    let (phi0, u0) = (best.0, best.1);
    let probes = golden(phi0 - h, phi0 + h, |phi| {
        best_on_ray(i, rotate(u0, phi - phi0), guards, geo)
    });
    let (mut point, mut dist) = (best.2, best.3);
    for (_, p, d) in probes {
        if d < dist {
            (point, dist) = (p, d);
        }
    }
    Optimum {
        point,
        payoff: (dist - geo.radius).max(0.0),
    }
}

/// A guard's Apollonius boundary for drawing: a circle, or the perpendicular bisector when the
/// speeds are equal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Boundary {
    /// Centre and radius of eqs. (29)-(30).
    Circle { centre: Vec2, radius: f64 },
    /// The bisector through `point` with normal `normal` (pointing from the invader to the guard).
    Line { point: Vec2, normal: Vec2 },
}

/// The Apollonius circle of a guard at `g` and an invader at `i` with lambda = V_G / V_I
/// (eqs. 29-30).
pub fn apollonius_circle(g: Vec2, i: Vec2, lambda: f64) -> Boundary {
    let denom = 1.0 - lambda * lambda;
    if denom.abs() < 1e-12 {
        return Boundary::Line {
            point: 0.5 * (g + i),
            normal: g - i,
        };
    }
    Boundary::Circle {
        centre: (g - lambda * lambda * i) / denom,
        radius: lambda * (g - i).norm() / denom.abs(),
    }
}

/// The optimal policy for every slot of a game, with buffers reused across steps.
///
/// By default the planner runs the warm search (see `warm.rs`), which finds the full scan's
/// optimal point probing a few dozen directions instead of 220; [`Planner::full_scan`] runs
/// [`optimal_point`] itself, the reference the warm search is tested against.
#[derive(Debug, Clone, Default)]
pub struct Planner {
    guards: Vec<Pursuer>,
    /// The guards' direction-free terms for the invader being planned.
    threats: Vec<Threat>,
    /// Per slot: the optimal point of an invader, or of a guard's nearest active invader.
    targets: Vec<Option<Optimum>>,
    /// Per slot: the direction of the invader's optimal point when it was last planned, where the
    /// warm search starts. Only a hint: a stale one (after a reset, say) costs time, not accuracy.
    hints: Vec<Option<Vec2>>,
    full_scan: bool,
}

impl Planner {
    /// A planner running the warm search.
    pub fn new() -> Self {
        Self::default()
    }

    /// A planner running the full scan of [`optimal_point`] every step: slower, for comparison.
    pub fn full_scan() -> Self {
        Self {
            full_scan: true,
            ..Self::default()
        }
    }

    /// Where each slot's warm search starts next (a snapshot of the planner: with them a
    /// restored game plans the same points, bit for bit).
    pub fn hints(&self) -> &[Option<Vec2>] {
        &self.hints
    }

    pub fn set_hints(&mut self, hints: Vec<Option<Vec2>>) {
        self.hints = hints;
    }

    /// The optimal point of the invader in `slot` in the game's current state.
    pub fn invader_optimum(&mut self, game: &Game, slot: usize) -> Optimum {
        let geo = Geometry::of(game);
        self.optimum(game, slot, &geo)
    }

    fn optimum(&mut self, game: &Game, slot: usize, geo: &Geometry) -> Optimum {
        self.fill_guards(game, slot);
        let i = game.player(slot).pos;
        if self.full_scan {
            return optimal_point(i, &self.guards, geo);
        }
        if self.hints.len() <= slot {
            self.hints.resize(slot + 1, None);
        }
        let hint = self.hints[slot];
        let (o, next) = warm::optimal_point(i, &self.guards, geo, hint, &mut self.threats);
        self.hints[slot] = next;
        o
    }

    fn fill_guards(&mut self, game: &Game, invader: usize) {
        let spec = game.scenario().spec();
        let vi = spec.players[invader].speed;
        self.guards.clear();
        self.guards
            .extend(game.scenario().guards().iter().map(|&g| Pursuer {
                pos: game.player(g).pos,
                lambda: spec.players[g].speed / vi,
            }));
    }

    /// Computes the optimal point of every active invader, and assigns each guard its nearest
    /// active invader's point. Call once per step, then read [`Planner::heading`].
    pub fn plan(&mut self, game: &Game) {
        let n = game.players().len();
        self.targets.clear();
        self.targets.resize(n, None);
        let geo = Geometry::of(game);
        for &i in game.scenario().invaders() {
            if game.player(i).active {
                self.targets[i] = Some(self.optimum(game, i, &geo));
            }
        }
        for &g in game.scenario().guards() {
            let me = game.player(g).pos;
            let nearest = game
                .scenario()
                .invaders()
                .iter()
                .filter(|&&i| game.player(i).active)
                .min_by(|&&a, &&b| {
                    let da = (game.player(a).pos - me).norm_squared();
                    let db = (game.player(b).pos - me).norm_squared();
                    da.total_cmp(&db)
                });
            self.targets[g] = nearest.and_then(|&i| self.targets[i]);
        }
    }

    /// The optimal point assigned to `slot` by the last [`Planner::plan`].
    pub fn target(&self, slot: usize) -> Option<Optimum> {
        self.targets.get(slot).copied().flatten()
    }

    /// The heading toward the slot's optimal point (the current heading when it has none or is
    /// already there).
    pub fn heading(&self, game: &Game, slot: usize) -> f64 {
        let p = game.player(slot);
        match self.target(slot) {
            Some(o) => {
                let d = o.point - p.pos;
                if d.norm_squared() < 1e-18 {
                    p.heading
                } else {
                    d.y.atan2(d.x)
                }
            }
            None => p.heading,
        }
    }
}

/// The naive baseline: an invader heads straight for the territory centre, a guard straight for
/// its nearest active invader.
pub fn straight_heading(game: &Game, slot: usize) -> f64 {
    let spec = game.scenario().spec();
    let me = game.player(slot).pos;
    let target = match spec.players[slot].role {
        Role::Invader => Some(Vec2::new(
            spec.territory.center[0],
            spec.territory.center[1],
        )),
        Role::Guard => game
            .scenario()
            .invaders()
            .iter()
            .filter(|&&i| game.player(i).active)
            .map(|&i| game.player(i).pos)
            .min_by(|a, b| (a - me).norm_squared().total_cmp(&(b - me).norm_squared())),
    };
    match target {
        Some(t) if (t - me).norm_squared() > 1e-18 => {
            let d = t - me;
            d.y.atan2(d.x)
        }
        _ => wrap_angle(game.player(slot).heading),
    }
}

#[cfg(test)]
mod tests;
mod warm;
