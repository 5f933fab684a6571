//! The warm search: the same optimal point as [`optimal_point`](super::optimal_point)'s full scan,
//! probing only the scan directions that can win.
//!
//! The full scan takes the best of 180 sampled directions (and the direction of the territory
//! centre), then refines by golden section on the two scan intervals around it. The choice of the
//! sample decides which local minimum the invader heads for, so the warm search makes that choice
//! exactly as the full scan does, by branch and bound rather than by tracking the previous
//! minimum: every point of the ray from I along u lies at least |IC| sin(theta) from C, theta the
//! angle between u and IC (at least |IC| past a quarter turn). A sample whose bound exceeds a
//! distance already reached along some ray cannot be the best, so only a window of samples around
//! the direction of C needs evaluating. The warm start is the ray along the previous step's
//! optimal direction: evaluated at the current positions it gives a distance a little above
//! the current optimum, hence a narrow window. It only narrows the window; a stale or wrong one
//! costs time, never the answer.
//!
//! Each evaluated sample is the very number the full scan computes (same direction vector, same
//! guard terms), so the chosen sample is the same; and the refinement follows the same brackets
//! with the same probe directions (both turn the bracket's centre, see `rotate`). The optimum is
//! therefore the full scan's to the last bit, and so is every trajectory of optimal play.
//!
//! Pure code: no I/O.

use std::f64::consts::{PI, TAU};
use std::sync::OnceLock;

use super::{
    Geometry, Optimum, Pursuer, SCAN, Threat, arena_exit, golden, point_on_ray, rotate, scan_angle,
    unit,
};
use crate::game::Vec2;

/// The scan's unit directions, computed once, exactly as the full scan computes them.
fn directions() -> &'static [Vec2; SCAN] {
    static DIRECTIONS: OnceLock<[Vec2; SCAN]> = OnceLock::new();
    DIRECTIONS.get_or_init(|| std::array::from_fn(|k| unit(scan_angle(k))))
}

/// The point reached along the unit direction `u` that is closest to the territory centre, and
/// its distance to the centre.
#[inline]
fn ray(i: Vec2, u: Vec2, threats: &[Threat], geo: &Geometry) -> (Vec2, f64) {
    let mut s_max = arena_exit(i, u, &geo.arena);
    for t in threats {
        s_max = s_max.min(t.first_capture(u));
    }
    point_on_ray(i, u, s_max, geo.centre)
}

/// The best direction found so far: its angle, unit vector, point and distance, and its scan
/// index (`None` for the direction of the centre).
#[derive(Debug, Clone, Copy)]
struct Candidate {
    phi: f64,
    u: Vec2,
    p: Vec2,
    d: f64,
    k: Option<usize>,
}

/// The optimal point of the invader at `i` against `guards`, as [`super::optimal_point`] finds
/// it, and the direction to it (for the next step's `hint`; `None` when the path to the centre is
/// free). `threats` is scratch space.
pub(super) fn optimal_point(
    i: Vec2,
    guards: &[Pursuer],
    geo: &Geometry,
    hint: Option<Vec2>,
    threats: &mut Vec<Threat>,
) -> (Optimum, Option<Vec2>) {
    let rc = geo.effective_capture_radius();
    threats.clear();
    threats.extend(guards.iter().map(|g| Threat::new(i, g, rc)));
    let to_c = geo.centre - i;
    let phi_c = to_c.y.atan2(to_c.x);
    let u_c = unit(phi_c);
    let (p, d) = ray(i, u_c, threats, geo);
    if d <= geo.radius {
        let free = Optimum {
            point: geo.centre,
            payoff: 0.0,
        };
        return (free, None);
    }
    let mut best = Candidate {
        phi: phi_c,
        u: u_c,
        p,
        d,
        k: None,
    };
    let bound = hint.map_or(d, |u| ray(i, u, threats, geo).1.min(d));
    scan(i, to_c.norm(), bound, threats, geo, &mut best);
    let best = refine(i, best, threats, geo);
    let optimum = Optimum {
        point: best.p,
        payoff: (best.d - geo.radius).max(0.0),
    };
    (optimum, Some(best.u))
}

/// The scan indices, first to last (wrapping around), of the samples within angle `theta` plus one
/// sample of the direction `phi_c`; all of them when that covers the circle.
fn window(phi_c: f64, theta: f64) -> (isize, isize) {
    let h = TAU / SCAN as f64;
    let kc = (phi_c + PI) / h;
    let lo = (kc - theta / h).floor() as isize - 1;
    let hi = (kc + theta / h).ceil() as isize + 1;
    if hi - lo + 1 >= SCAN as isize {
        (0, SCAN as isize - 1)
    } else {
        (lo, hi)
    }
}

/// Updates `best` with the scan samples that can be closer to the centre than `bound`, a distance
/// reached along some ray, keeping the full scan's order of preference: strictly closer wins, the
/// direction of the centre beats a sample at the same distance, a lower index a higher one.
fn scan(
    i: Vec2,
    dist_c: f64,
    bound: f64,
    threats: &[Threat],
    geo: &Geometry,
    best: &mut Candidate,
) {
    // Past a quarter turn from C the bound is |IC| itself, which `bound` (a distance reached along
    // a ray, so at most |IC|) may equal: then every sample must be looked at. The margin keeps the
    // skipped samples' bound clear of rounding in the distances compared.
    let (lo, hi) = if bound >= dist_c * (1.0 - 1e-9) {
        (0, SCAN as isize - 1)
    } else {
        window(best.phi, (bound / dist_c).asin())
    };
    let dirs = directions();
    for m in lo..=hi {
        let k = m.rem_euclid(SCAN as isize) as usize;
        let (p, d) = ray(i, dirs[k], threats, geo);
        if d < best.d || (d == best.d && best.k.is_some_and(|b| k < b)) {
            *best = Candidate {
                phi: scan_angle(k),
                u: dirs[k],
                p,
                d,
                k: Some(k),
            };
        }
    }
}

/// Golden-section refinement on the scan intervals either side of `best`, as the full scan does.
fn refine(i: Vec2, best: Candidate, threats: &[Threat], geo: &Geometry) -> Candidate {
    let h = TAU / SCAN as f64;
    let (phi0, u0) = (best.phi, best.u);
    let probes = golden(phi0 - h, phi0 + h, |phi| {
        ray(i, rotate(u0, phi - phi0), threats, geo)
    });
    let mut out = best;
    for (phi, p, d) in probes {
        if d < out.d {
            out = Candidate {
                phi,
                u: rotate(u0, phi - phi0),
                p,
                d,
                k: None,
            };
        }
    }
    out
}
