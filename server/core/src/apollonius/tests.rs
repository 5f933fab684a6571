use super::*;

fn geo(c: (f64, f64), rt: f64, rc: f64, boundary: ApolloniusBoundary) -> Geometry {
    Geometry {
        centre: Vec2::new(c.0, c.1),
        radius: rt,
        capture_radius: rc,
        arena: ArenaSpec::default(),
        boundary,
    }
}

fn pursuer(x: f64, y: f64, lambda: f64) -> Pursuer {
    Pursuer {
        pos: Vec2::new(x, y),
        lambda,
    }
}

/// The optimum is found by a scan refined to ~1e-8 rad; at distances of ~10 units that places
/// the point within ~1e-6 of the true one. 1e-5 leaves a margin for the kink at intersections.
const TOL: f64 = 1e-5;

#[test]
fn circle_centre_and_radius_follow_eqs_29_30() {
    let (g, i) = (Vec2::new(5.0, 5.0), Vec2::new(5.0, 25.0));
    let lambda = 1.0 / 1.3;
    let Boundary::Circle { centre, radius } = apollonius_circle(g, i, lambda) else {
        panic!("expected a circle");
    };
    let d = 1.0 - lambda * lambda;
    assert!((centre.x - (5.0 - lambda * lambda * 5.0) / d).abs() < 1e-12);
    assert!((centre.y - (5.0 - lambda * lambda * 25.0) / d).abs() < 1e-12);
    assert!((radius - lambda * 20.0 / d).abs() < 1e-12);
    // Every point of the circle is reached by both at the same time: |GP| = lambda |IP|.
    for k in 0..36 {
        let a = k as f64 * 10f64.to_radians();
        let p = centre + radius * Vec2::new(a.cos(), a.sin());
        assert!(((p - g).norm() - lambda * (p - i).norm()).abs() < 1e-9);
    }
    assert!(matches!(
        apollonius_circle(g, i, 1.0),
        Boundary::Line { .. }
    ));
}

#[test]
fn a_free_path_into_the_territory_is_taken() {
    let g = geo((22.0, 8.0), 3.0, 2.0, ApolloniusBoundary::Oval);
    let o = optimal_point(Vec2::new(15.0, 8.0), &[pursuer(2.0, 28.0, 0.77)], &g);
    assert_eq!(o.point, Vec2::new(22.0, 8.0));
    assert_eq!(o.payoff, 0.0);
}

#[test]
fn equal_speeds_stop_at_the_perpendicular_bisector() {
    // Invader (10, 10), guard (20, 10): the invader's region is x < 15, a half-plane; the point of
    // it closest to C = (25, 14) is (15, 14).
    let g = geo((25.0, 14.0), 1.0, 0.0, ApolloniusBoundary::Circle);
    let o = optimal_point(Vec2::new(10.0, 10.0), &[pursuer(20.0, 10.0, 1.0)], &g);
    assert!(
        (o.point - Vec2::new(15.0, 14.0)).norm() < TOL,
        "{:?}",
        o.point
    );
    assert!((o.payoff - 9.0).abs() < TOL);
}

#[test]
fn a_faster_guard_confines_the_invader_to_its_circle() {
    // lambda = 1.5, guard (5, 15), invader (10, 15): the invader's region is the disc of centre
    // (14, 15) and radius 6 (eqs. 29-30); its point closest to C = (14, 26) is (14, 21).
    let g = geo((14.0, 26.0), 1.0, 0.0, ApolloniusBoundary::Circle);
    let o = optimal_point(Vec2::new(10.0, 15.0), &[pursuer(5.0, 15.0, 1.5)], &g);
    assert!(
        (o.point - Vec2::new(14.0, 21.0)).norm() < TOL,
        "{:?}",
        o.point
    );
    assert!((o.payoff - 4.0).abs() < TOL);
}

#[test]
fn a_faster_guard_with_capture_radius_on_the_axis() {
    // Guard, invader and territory on one line: the capture boundary crosses the axis where
    // 5 + s - R_C = lambda s, s = (5 - 1) / 0.5 = 8, so O = (18, 15) and the payoff 25 - 18 - 1.
    // The region is convex and symmetric about the axis, so the closest point is on it.
    let g = geo((25.0, 15.0), 1.0, 1.0, ApolloniusBoundary::Oval);
    let o = optimal_point(Vec2::new(10.0, 15.0), &[pursuer(5.0, 15.0, 1.5)], &g);
    assert!(
        (o.point - Vec2::new(18.0, 15.0)).norm() < TOL,
        "{:?}",
        o.point
    );
    assert!((o.payoff - 6.0).abs() < TOL);
}

/// The x where sqrt((15 - x)^2 + 16) - rc = lambda (x - 5), by bisection (the left side falls and
/// the right rises on [5, 15]).
fn axis_crossing(rc: f64, lambda: f64) -> f64 {
    let f = |x: f64| ((15.0 - x).powi(2) + 16.0).sqrt() - rc - lambda * (x - 5.0);
    let (mut lo, mut hi) = (5.0, 15.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if f(mid) > 0.0 { lo = mid } else { hi = mid }
    }
    0.5 * (lo + hi)
}

#[test]
fn two_symmetric_guards_meet_the_invader_on_the_axis() {
    // Invader (5, 15), guards (15, 11) and (15, 19), territory (28, 15): the two boundaries cross
    // on the axis y = 15, and that crossing is the paper's O_6 for this symmetric geometry.
    let lambda = 1.0 / 1.3;
    let guards = [pursuer(15.0, 11.0, lambda), pursuer(15.0, 19.0, lambda)];
    for (boundary, rc) in [
        (ApolloniusBoundary::Oval, 2.0),
        (ApolloniusBoundary::Circle, 0.0),
    ] {
        let g = geo((28.0, 15.0), 1.0, 2.0, boundary);
        let x = axis_crossing(rc, lambda);
        let o = optimal_point(Vec2::new(5.0, 15.0), &guards, &g);
        assert!(
            (o.point - Vec2::new(x, 15.0)).norm() < TOL,
            "{boundary:?}: {:?} vs {x}",
            o.point
        );
        assert!((o.payoff - (28.0 - x - 1.0)).abs() < TOL);
    }
}

#[test]
fn first_capture_solves_the_oval_equation() {
    let i = Vec2::new(3.0, 4.0);
    for (gx, gy, lambda) in [
        (10.0, 9.0, 0.77),
        (10.0, 9.0, 1.0),
        (10.0, 9.0, 1.4),
        (1.0, 20.0, 0.5),
    ] {
        let g = pursuer(gx, gy, lambda);
        for k in 0..72 {
            let a = k as f64 * 5f64.to_radians();
            let u = Vec2::new(a.cos(), a.sin());
            let s = first_capture(i, u, &g, 2.0);
            if s.is_finite() {
                let p = i + s * u;
                assert!(((p - g.pos).norm() - 2.0 - lambda * s).abs() < 1e-9);
                // Just before s the guard does not capture yet.
                let q = i + (s * 0.999) * u;
                assert!((q - g.pos).norm() - 2.0 > lambda * s * 0.999);
            } else {
                // The whole ray stays in the invader's region.
                for t in [1.0, 10.0, 100.0] {
                    let q = i + t * u;
                    assert!((q - g.pos).norm() - 2.0 > lambda * t);
                }
            }
        }
    }
}

/// Random games for the comparisons below: 1 to 3 guards of speed 1 and an invader 1.1 to 1.6
/// times faster, anywhere in the paper's arena, with the paper's territory and capture radius,
/// and either boundary.
mod random {
    use proptest::prelude::*;

    use super::*;
    use crate::facl::Rates;
    use crate::game::{Scenario, builtin};
    use crate::policies::{Controller, EpisodeSummary, Match};
    use proto::{PlayerSpec, Pose, RegionSpec, Role};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn spot() -> impl Strategy<Value = (f64, f64)> {
        (1.0..29.0, 1.0..29.0)
    }

    fn player(role: Role, speed: f64, (x, y): (f64, f64)) -> PlayerSpec {
        PlayerSpec {
            role,
            speed,
            start: Pose { x, y, heading: 0.0 },
            training_region: RegionSpec {
                x: [x, x],
                y: [y, y],
                heading: [0.0, 0.0],
            },
        }
    }

    /// A game ready to play, or `None` when the invader starts inside the territory or captured.
    pub(super) fn game(
        guards: &[(f64, f64)],
        invader: (f64, f64),
        ratio: f64,
        circle: bool,
    ) -> Option<Game> {
        let mut spec = builtin("paper-two-guards").unwrap();
        spec.players = guards
            .iter()
            .map(|&g| player(Role::Guard, 1.0, g))
            .collect();
        spec.players.push(player(Role::Invader, ratio, invader));
        if circle {
            spec.apollonius.boundary = ApolloniusBoundary::Circle;
        }
        let g = Game::new(Scenario::new(spec).unwrap());
        (!g.is_over()).then_some(g)
    }

    pub(super) fn play(game: &Game, planner: Planner) -> EpisodeSummary {
        let n = game.players().len();
        let mut m = Match::new(game.clone(), vec![Controller::Apollonius; n]).with_planner(planner);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        m.run(&Rates::frozen(), false, &mut rng, None)
    }

    /// Guard starts, invader start, the invader's speed over the guards', and whether the
    /// boundary is the bare circle.
    pub(super) type Config = (Vec<(f64, f64)>, (f64, f64), f64, bool);

    pub(super) fn games() -> impl Strategy<Value = Config> {
        (
            prop::collection::vec(spot(), 1..=3),
            spot(),
            1.1..1.6,
            any::<bool>(),
        )
    }
}

#[test]
fn the_builtin_scenarios_play_the_same_with_the_warm_search() {
    for (name, _) in crate::game::BUILTIN {
        for circle in [false, true] {
            let mut spec = crate::game::builtin(name).unwrap();
            if circle {
                spec.apollonius.boundary = ApolloniusBoundary::Circle;
            }
            let g = Game::new(crate::game::Scenario::new(spec).unwrap());
            let full = random::play(&g, Planner::full_scan());
            let warm = random::play(&g, Planner::new());
            assert_eq!(full, warm, "{name} circle={circle}");
        }
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(300))]

    /// A whole episode of optimal play, every player Apollonius: the warm search's payoff, outcome
    /// and length are the full scan's, to the bit (it probes the same directions, so it finds the
    /// same optimum at every step; an earlier version turned probes differently and drifted by
    /// 1.1e-6 of the payoff over 1802 steps on the regression case kept in
    /// `proptest-regressions/apollonius/tests.txt`).
    #[test]
    fn warm_search_episodes_match_the_full_scan(
        (guards, invader, ratio, circle) in random::games()
    ) {
        let Some(g) = random::game(&guards, invader, ratio, circle) else {
            return Ok(());
        };
        let full = random::play(&g, Planner::full_scan());
        let warm = random::play(&g, Planner::new());
        proptest::prop_assert_eq!(full, warm);
    }

    /// The hint only narrows the scan: with no hint, the right one or an arbitrary one, the warm
    /// search returns the full scan's optimum, to the bit.
    #[test]
    fn the_hint_changes_the_cost_not_the_answer(
        (guards, invader, ratio, circle) in random::games(),
        wrong in -PI..PI,
    ) {
        let Some(g) = random::game(&guards, invader, ratio, circle) else {
            return Ok(());
        };
        let geo = Geometry::of(&g);
        let lambda = 1.0 / ratio;
        let pursuers: Vec<Pursuer> = guards
            .iter()
            .map(|&(x, y)| pursuer(x, y, lambda))
            .collect();
        let i = Vec2::new(invader.0, invader.1);
        let mut scratch = Vec::new();
        let (cold, right) = warm::optimal_point(i, &pursuers, &geo, None, &mut scratch);
        let wrong = Some(Vec2::new(wrong.cos(), wrong.sin()));
        for hint in [right, wrong] {
            let (o, _) = warm::optimal_point(i, &pursuers, &geo, hint, &mut scratch);
            proptest::prop_assert_eq!(o, cold);
        }
        proptest::prop_assert_eq!(optimal_point(i, &pursuers, &geo), cold);
    }
}
