use std::f64::consts::{FRAC_PI_2, PI};

use proto::{ArenaRule, Pose, ScenarioSpec};

use super::*;

fn spec(name: &str) -> ScenarioSpec {
    builtin(name).unwrap()
}

fn game_with(mut spec: ScenarioSpec, starts: &[(f64, f64, f64)]) -> Game {
    for (p, &(x, y, heading)) in spec.players.iter_mut().zip(starts) {
        p.start = Pose { x, y, heading };
    }
    Game::new(Scenario::new(spec).unwrap())
}

/// One guard far away in a corner, one invader; the territory far from both.
fn lone_invader(rule: ArenaRule) -> ScenarioSpec {
    let mut s = spec("paper-one-guard");
    s.arena_rule = rule;
    s.territory.center = [25.0, 25.0];
    s.territory.radius = 1.0;
    s
}

#[test]
fn wrap_angle_maps_to_half_open_interval() {
    for &(a, want) in &[
        (0.0, 0.0),
        (PI, -PI),
        (-PI, -PI),
        (3.0 * PI, -PI),
        (7.0, 7.0 - 2.0 * PI),
    ] {
        assert!((wrap_angle(a) - want).abs() < 1e-12, "{a}");
    }
    for i in -1000..1000 {
        let a = i as f64 * 0.0137;
        let w = wrap_angle(a);
        assert!((-PI..PI).contains(&w));
        assert!(
            ((a - w) / (2.0 * PI)).fract().abs() < 1e-9
                || ((a - w) / (2.0 * PI)).fract().abs() > 1.0 - 1e-9
        );
    }
}

#[test]
fn straight_line_motion_matches_the_closed_form() {
    // U = theta: omega = 0 and the unicycle moves at V along its heading, exactly.
    let heading: f64 = 0.3;
    let mut g = game_with(
        lone_invader(ArenaRule::Stay),
        &[(1.0, 29.0, 0.0), (3.0, 3.0, heading)],
    );
    let v = g.scenario().players()[1].speed;
    for _ in 0..500 {
        g.step(&[0.0, heading]);
    }
    let t = 5.0;
    let p = g.player(1).pos;
    // Each step adds dt*V*cos exactly; 500 additions of O(1e-2) lose at most ~500 ulps of 10.
    assert!((p.x - (3.0 + v * t * heading.cos())).abs() < 1e-12);
    assert!((p.y - (3.0 + v * t * heading.sin())).abs() < 1e-12);
    assert!((g.player(1).heading - heading).abs() < 1e-15);
}

#[test]
fn turning_matches_the_closed_form_to_second_order() {
    // theta' = K (U - theta) with |U - theta| < pi has theta(t) = U + (theta0 - U) e^{-Kt}; the
    // position is the integral of V (cos, sin)(theta(t)), computed here by Simpson's rule with
    // 20000 panels (error ~1e-14). Midpoint RK2 has global error O(dt^2): with dt = 0.01, K = 1
    // and V = 1.3 over 5 s the bound C*dt^2 with C of order K^2 V t = 6.5 gives 6.5e-4; we allow
    // 1e-3 for the position and 1e-4 for the heading (whose constant is K^2/6 * t ~ 1).
    let (theta0, u) = (0.0, 2.5);
    let mut g = game_with(
        lone_invader(ArenaRule::Stay),
        &[(1.0, 29.0, 0.0), (10.0, 10.0, theta0)],
    );
    let v = g.scenario().players()[1].speed;
    for _ in 0..500 {
        g.step(&[0.0, u]);
    }
    let t = 5.0;
    let theta = |s: f64| u + (theta0 - u) * (-s).exp();
    let n = 20_000;
    let h = t / n as f64;
    let (mut ix, mut iy) = (0.0, 0.0);
    for i in 0..=n {
        let w = if i == 0 || i == n {
            1.0
        } else if i % 2 == 1 {
            4.0
        } else {
            2.0
        };
        ix += w * theta(i as f64 * h).cos();
        iy += w * theta(i as f64 * h).sin();
    }
    let (x, y) = (10.0 + v * ix * h / 3.0, 10.0 + v * iy * h / 3.0);
    let p = g.player(1);
    assert!(
        (p.heading - theta(t)).abs() < 1e-4,
        "heading {} vs {}",
        p.heading,
        theta(t)
    );
    assert!(
        (p.pos.x - x).abs() < 1e-3 && (p.pos.y - y).abs() < 1e-3,
        "{:?} vs ({x}, {y})",
        p.pos
    );
}

#[test]
fn heading_error_is_wrapped_so_players_turn_the_short_way() {
    // From heading 0.9*pi to U = -0.9*pi the short way is +0.2*pi (counter-clockwise, through pi).
    let mut g = game_with(
        lone_invader(ArenaRule::Stay),
        &[(1.0, 29.0, 0.0), (10.0, 10.0, 0.9 * PI)],
    );
    g.step(&[0.0, -0.9 * PI]);
    let h = g.player(1).heading;
    assert!(
        !(-0.9 * PI..=0.9 * PI).contains(&h),
        "turned the long way: {h}"
    );
}

#[test]
fn stay_rule_refuses_a_step_out_of_the_arena_but_still_turns() {
    let mut g = game_with(
        lone_invader(ArenaRule::Stay),
        &[(1.0, 29.0, 0.0), (29.995, 10.0, 0.0)],
    );
    g.step(&[0.0, FRAC_PI_2]);
    let p = g.player(1);
    assert_eq!(p.pos, Vec2::new(29.995, 10.0));
    assert!(p.heading > 0.0);
}

#[test]
fn slide_rule_clamps_each_axis() {
    let mut g = game_with(
        lone_invader(ArenaRule::Slide),
        &[(1.0, 29.0, 0.0), (29.995, 10.0, 0.5)],
    );
    g.step(&[0.0, 0.5]);
    let p = g.player(1);
    assert_eq!(p.pos.x, 30.0);
    assert!(p.pos.y > 10.0);
}

#[test]
fn invader_reaching_the_territory_terminates_with_zero_payoff() {
    let s = spec("paper-one-guard");
    // Invader 0.5 units from the territory's edge, heading straight at its centre (22, 8).
    let mut g = game_with(s, &[(1.0, 29.0, 0.0), (22.0, 11.5, -FRAC_PI_2)]);
    let mut r = StepResult::default();
    for _ in 0..100 {
        r = g.step(&[0.0, -FRAC_PI_2]);
        if r.done() {
            break;
        }
    }
    assert!(r.terminated && !r.truncated);
    assert_eq!(g.outcome(), Some(Outcome::Reached));
    assert_eq!(g.payoff(), 0.0);
    // 0.5 units at 1.3 units/s is 0.385 s: the 39th step crosses the edge.
    assert_eq!(g.fate(1), InvaderFate::Reached { step: 39 });
}

#[test]
fn capture_within_the_capture_radius_terminates_with_the_distance_payoff() {
    let s = spec("paper-one-guard");
    // Guard at (10, 20) heading +x, invader at (13, 20) heading straight at it.
    let mut g = game_with(s, &[(10.0, 20.0, 0.0), (13.0, 20.0, PI)]);
    let mut r = StepResult::default();
    for _ in 0..100 {
        r = g.step(&[0.0, PI]);
        if r.done() {
            break;
        }
    }
    assert!(r.terminated);
    assert_eq!(g.outcome(), Some(Outcome::Captured));
    // The gap of 3 closes at 2.3 units/s; it is 2 after 1/2.3 = 0.435 s, at step 44.
    assert!(matches!(
        g.fate(1),
        InvaderFate::Captured { step: 44, by: 0 }
    ));
    let inv = g.player(1).pos;
    let want = ((inv - Vec2::new(22.0, 8.0)).norm() - 3.0).max(0.0);
    assert!((g.payoff() - want).abs() < 1e-12);
}

#[test]
fn time_limit_truncates() {
    let mut s = lone_invader(ArenaRule::Stay);
    s.time_limit = 1.0;
    let mut g = game_with(s, &[(1.0, 1.0, 0.0), (15.0, 5.0, PI)]);
    let mut n = 0;
    loop {
        n += 1;
        let r = g.step(&[PI, PI]);
        if r.done() {
            assert!(r.truncated && !r.terminated);
            break;
        }
    }
    assert_eq!(n, 100);
    assert_eq!(g.outcome(), Some(Outcome::Timeout));
    assert!((g.time() - 1.0).abs() < 1e-12);
}

#[test]
fn observations_follow_eqs_4_to_6() {
    let g = Game::new(Scenario::new(spec("paper-two-guards")).unwrap());
    // Guard 1 at (5, 5), invader at (5, 25), territory centre (22, 8).
    let o = g.observation(0);
    assert_eq!(o.len(), 3);
    assert!((o[0] - (3.0f64).atan2(17.0)).abs() < 1e-12);
    assert_eq!((o[1], o[2]), (0.0, 20.0));
    // The invader sees both guards, guard 1 first.
    let o = g.observation(2);
    assert_eq!(o.len(), 5);
    assert!((o[0] - (-17.0f64).atan2(17.0)).abs() < 1e-12);
    assert_eq!(&o[1..], &[0.0, -20.0, 20.0, 0.0]);
}

/// With `guard_inputs = distance` a guard also observes its distance to the territory centre,
/// second; its policy's layout says so, and the invader's inputs are the paper's.
#[test]
fn a_guard_with_the_distance_input_observes_it_second() {
    let mut s = spec("paper-two-guards");
    s.facl.guard_inputs = proto::GuardInputs::Distance;
    let scenario = Scenario::new(s).unwrap();
    let g = Game::new(scenario.clone());
    // Guard 1 at (5, 5), invader at (5, 25), territory centre (22, 8).
    let o = g.observation(0);
    assert_eq!(o.len(), 4);
    assert!((o[0] - (3.0f64).atan2(17.0)).abs() < 1e-12);
    assert!((o[1] - (17.0f64 * 17.0 + 3.0 * 3.0).sqrt()).abs() < 1e-12);
    assert_eq!((o[2], o[3]), (0.0, 20.0));
    assert_eq!(g.observation(2).len(), 5);
    let layout = crate::facl::input_layout(&scenario, 0);
    assert!(matches!(
        layout[1],
        proto::InputPartition::Distance { sets: 7, range } if range == 30.0
    ));
    assert_eq!(
        crate::facl::FaclPolicy::zeros(&scenario, 0)
            .rule_base()
            .rules(),
        10 * 7 * 7 * 7
    );
}

/// A guard's policy plays in any scenario with its players, with or without the distance input:
/// the game observes for each guard what its policy takes, whatever the scenario gives new
/// learners.
#[test]
fn a_guard_policy_brings_its_own_inputs() {
    use crate::facl::{FaclAgent, FaclPolicy};
    use crate::policies::{Controller, Match};
    let paper = Scenario::new(spec("paper-two-guards")).unwrap();
    let mut s = spec("paper-two-guards");
    s.facl.guard_inputs = proto::GuardInputs::Distance;
    let distance = Scenario::new(s).unwrap();
    for (trained, played, len) in [(&distance, &paper, 4), (&paper, &distance, 3)] {
        let file = FaclPolicy::zeros(trained, 0).to_proto(0);
        let policy = FaclPolicy::from_proto(played, 0, &file).unwrap();
        assert_eq!(
            policy.sight() == crate::game::observe::Sight::World { distance: true },
            len == 4
        );
        let controllers = vec![
            Controller::facl(FaclAgent::new(policy), false),
            Controller::Apollonius,
            Controller::Straight,
        ];
        let m = Match::new(Game::new(played.clone()), controllers);
        assert_eq!(m.game().observation(0).len(), len, "the policy's inputs");
        assert_eq!(m.game().observation(1).len(), 7 - len, "the scenario's");
    }
    // An invader's policy does not fit a guard's slot, whatever its inputs.
    let invader = FaclPolicy::zeros(&paper, 2).to_proto(2);
    assert!(FaclPolicy::from_proto(&distance, 0, &invader).is_err());
}

/// In the territory frame a guard observes its distance to the centre, its unsigned angle
/// from the invader's bearing and the invader's distance; an invader its distance and each
/// guard's distance and angle (the first unsigned); the action is turned back.
#[test]
fn the_territory_frame_observes_distances_and_angles_from_the_invader_s_bearing() {
    let mut s = spec("paper-two-guards");
    s.facl.frame = proto::Frame::Territory;
    s.facl.frame_mates = true;
    let scenario = Scenario::new(s).unwrap();
    let g = Game::new(scenario.clone());
    // Territory centre C (22, 8); guard 1 at (5, 5), guard 2 at (25, 25), invader at (5, 25).
    let c = Vec2::new(22.0, 8.0);
    let (g1, g2, i) = (
        Vec2::new(5.0, 5.0),
        Vec2::new(25.0, 25.0),
        Vec2::new(5.0, 25.0),
    );
    let psi = (i - c).y.atan2((i - c).x);
    let angle = |p: Vec2| wrap_angle((p - c).y.atan2((p - c).x) - psi);
    // Guard 1 lies counter-clockwise of the invader's bearing, guard 2 clockwise.
    assert!(angle(g1) > 0.0 && angle(g2) < 0.0);
    let want = [
        (g1 - c).norm(),
        angle(g1),
        (i - c).norm(),
        (g2 - c).norm(),
        angle(g2),
    ];
    let o = g.observation(0);
    assert_eq!(o.len(), 5);
    for (a, b) in o.iter().zip(want) {
        assert!((a - b).abs() < 1e-12, "{o:?} against {want:?}");
    }
    // Guard 2's frame is reflected: its mate, guard 1, is on its negative side.
    let o = g.observation(1);
    let want = [
        (g2 - c).norm(),
        -angle(g2),
        (i - c).norm(),
        (g1 - c).norm(),
        -angle(g1),
    ];
    for (a, b) in o.iter().zip(want) {
        assert!((a - b).abs() < 1e-12, "{o:?} against {want:?}");
    }
    // A frame heading 0 is the invader's bearing; in guard 2's reflected frame +0.5 turns
    // clockwise.
    assert!((g.to_world(0, 0.5) - (psi + 0.5)).abs() < 1e-12);
    assert!((g.to_world(1, 0.5) - (psi - 0.5)).abs() < 1e-12);
    assert!((g.to_frame(1, g.to_world(1, 0.5)) - 0.5).abs() < 1e-12);
    // The invader: guard 1, the first it observes, is on the positive side.
    let o = g.observation(2);
    let want = [
        (i - c).norm(),
        (g1 - c).norm(),
        angle(g1),
        (g2 - c).norm(),
        angle(g2),
    ];
    for (a, b) in o.iter().zip(want) {
        assert!((a - b).abs() < 1e-12, "{o:?} against {want:?}");
    }
    // Distances cover the arena: up to its farthest corner from C, (0, 30).
    let layout = crate::facl::input_layout(&scenario, 0);
    assert!(matches!(
        layout[0],
        proto::InputPartition::Distance { sets: 7, range } if (range - 968f64.sqrt()).abs() < 1e-12
    ));
    assert_eq!(layout[1], proto::InputPartition::Bearing { sets: 6 });
    // 7 x 6 x 7, times 7 x 10 for the mate; the invader 7 x (7 x 6) x (7 x 10).
    let rules = |slot| {
        crate::facl::FaclPolicy::zeros(&scenario, slot)
            .rule_base()
            .rules()
    };
    assert_eq!(rules(0), 7 * 6 * 7 * 7 * 10);
    assert_eq!(rules(2), 7 * 7 * 6 * 7 * 10);
    assert_eq!(scenario.max_rule_base(), 7 * 6 * 7 * 7 * 10);
}

/// A territory-frame guard policy plays in every built-in scenario, with its own partitions,
/// and its file says its frame; an invader's needs as many observed guards.
#[test]
fn a_territory_frame_policy_plays_in_every_built_in_scenario() {
    use crate::facl::{FaclAgent, FaclPolicy};
    use crate::policies::{Controller, Match};
    let mut s = spec("paper-two-guards");
    s.facl.frame = proto::Frame::Territory;
    s.facl.frame_lengths = proto::FrameLengths::Scaled;
    let trained = Scenario::new(s).unwrap();
    let file = FaclPolicy::zeros(&trained, 0).to_proto(0);
    assert_eq!(
        file.frame,
        Some(proto::TerritoryFrame {
            lengths: proto::FrameLengths::Scaled,
            mates: false
        })
    );
    let text = serde_json::to_string(&file).unwrap();
    assert_eq!(
        serde_json::from_str::<proto::PlayerPolicy>(&text).unwrap(),
        file
    );
    for (name, _) in crate::game::BUILTIN {
        let played = Scenario::new(spec(name)).unwrap();
        let slot = played.guards()[0];
        let policy = FaclPolicy::from_proto(&played, slot, &file).unwrap();
        let mut controllers: Vec<Controller> = vec![Controller::Apollonius; played.players().len()];
        controllers[slot] = Controller::facl(FaclAgent::new(policy), false);
        let mut m = Match::new(Game::new(played), controllers);
        assert_eq!(m.game().observation(slot).len(), 3, "{name}");
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
        let r = m.run(&crate::facl::Rates::frozen(), false, &mut rng, None);
        assert!(r.payoff.is_finite(), "{name}");
    }
    let invader = FaclPolicy::zeros(&trained, 2).to_proto(2);
    let one = Scenario::new(spec("paper-one-guard")).unwrap();
    assert!(matches!(
        FaclPolicy::from_proto(&one, 1, &invader),
        Err(crate::facl::PolicyMismatch::Inputs { .. })
    ));
    // A partition that cannot be is refused, not played.
    let mut bad = file.clone();
    bad.inputs[1] = proto::InputPartition::Bearing { sets: 1 };
    assert!(FaclPolicy::from_proto(&trained, 0, &bad).is_err());
    // guard_inputs is the world frame's setting.
    let mut s = spec("paper-two-guards");
    s.facl.frame = proto::Frame::Territory;
    s.facl.guard_inputs = proto::GuardInputs::Distance;
    let e = Scenario::new(s).unwrap_err();
    assert!(e.to_string().contains("facl.guard_inputs"), "{e}");
}

#[test]
fn rewards_follow_eqs_23_and_26() {
    let mut g = Game::new(Scenario::new(spec("paper-two-guards")).unwrap());
    let before: Vec<Vec2> = g.players().iter().map(|p| p.pos).collect();
    g.step(&[0.0, -FRAC_PI_2, 0.0]);
    let after: Vec<Vec2> = g.players().iter().map(|p| p.pos).collect();
    let c = Vec2::new(22.0, 8.0);
    let d = |a: Vec2, b: Vec2| (a - b).norm();
    let g1 = 1.1 * (d(before[0], before[2]) - d(after[0], after[2]))
        + 1.0 * (d(before[0], c) - d(after[0], c));
    assert!((g.reward(0) - g1).abs() < 1e-12);
    let inv = 3.0 * (d(before[2], c) - d(after[2], c))
        + (d(after[2], after[0]) - d(before[2], before[0]))
        + (d(after[2], after[1]) - d(before[2], before[1]));
    assert!((g.reward(2) - inv).abs() < 1e-12);
}

#[test]
fn an_invader_observes_its_nearest_guards_in_slot_order() {
    let mut s = spec("four-guards-two-invaders");
    s.players.truncate(5);
    // Guards at (5,5), (25,25), (25,5), (15,15); invader at (21, 20): the nearest two are slot 1
    // (squared distance 41) and slot 3 (61); slot 2 (241) and slot 0 (481) are left out.
    s.players[4].start = Pose {
        x: 21.0,
        y: 20.0,
        heading: 0.0,
    };
    let g = Game::new(Scenario::new(s).unwrap());
    let o = g.observation(4);
    assert_eq!(o.len(), 5);
    // Slot 1 first, then slot 3.
    assert_eq!(&o[1..], &[4.0, 5.0, -6.0, -5.0]);
}

#[test]
fn scenario_validation_names_the_field() {
    let mut s = spec("paper-two-guards");
    s.players[1].speed = -1.0;
    assert_eq!(Scenario::new(s).unwrap_err().field, "players[1].speed");
    let mut s = spec("paper-two-guards");
    s.players.retain(|p| p.role == Role::Guard);
    assert_eq!(Scenario::new(s).unwrap_err().field, "players");
    let mut s = spec("paper-two-guards");
    s.players[2].start.x = 31.0;
    assert_eq!(Scenario::new(s).unwrap_err().field, "players[2].start");
    let mut s = spec("paper-two-guards");
    s.players[0].start.heading = f64::NAN;
    assert_eq!(
        Scenario::new(s).unwrap_err().field,
        "players[0].start.heading"
    );
    let mut s = spec("paper-two-guards");
    s.dt = 0.0;
    assert_eq!(Scenario::new(s).unwrap_err().field, "dt");
    let mut s = spec("paper-two-guards");
    s.facl.gamma = 1.5;
    assert_eq!(Scenario::new(s).unwrap_err().field, "facl.gamma");
}

#[test]
fn several_invaders_end_one_by_one() {
    let s = spec("four-guards-two-invaders");
    let mut g = game_with(
        s,
        &[
            (1.0, 1.0, 0.0),
            (29.0, 1.0, 0.0),
            (1.0, 29.0, 0.0),
            (10.0, 20.0, 0.0),
            (22.0, 11.5, -FRAC_PI_2),
            (13.0, 20.0, PI),
        ],
    );
    let mut r = StepResult::default();
    for _ in 0..200 {
        r = g.step(&[0.0, 0.0, 0.0, 0.0, -FRAC_PI_2, PI]);
        if r.done() {
            break;
        }
    }
    assert!(r.terminated);
    assert_eq!(g.outcome(), Some(Outcome::Mixed));
    assert!(matches!(g.fate(4), InvaderFate::Reached { .. }));
    assert!(matches!(g.fate(5), InvaderFate::Captured { by: 3, .. }));
    assert!((g.payoff() - 0.5 * g.invader_payoff(5)).abs() < 1e-12);
}

#[test]
fn physical_ranges_are_bounded_and_named() {
    // Extreme but finite numbers used to pass and decide nothing: a capture radius that spans
    // the arena ends every game at step 0, a speed of 1e308 is refused at every step by the arena
    // rule and sits still. Each bound names its field.
    let refused = |edit: &dyn Fn(&mut proto::ScenarioSpec), field: &str| {
        let mut s = spec("paper-two-guards");
        edit(&mut s);
        let e = Scenario::new(s).unwrap_err();
        assert_eq!(e.field, field, "{e}");
    };
    refused(&|s| s.capture_radius = 1e300, "capture_radius");
    refused(&|s| s.capture_radius = 15.5, "capture_radius");
    refused(&|s| s.territory.radius = 16.0, "territory.radius");
    refused(&|s| s.arena.x_max = 1e308, "arena.x_max");
    refused(&|s| s.arena.y_min = -2e6, "arena.y_min");
    refused(&|s| s.players[0].speed = 1e308, "players[0].speed");
    refused(&|s| s.players[2].speed = 1001.0, "players[2].speed");
    // 301 units/s moves 3.01 per 10 ms step: over a tenth of the 30-unit arena.
    refused(&|s| s.players[1].speed = 301.0, "players[1].speed");
    refused(&|s| s.facl.offset_range = 1e300, "facl.offset_range");
    // The edges of each range are accepted.
    let mut s = spec("paper-two-guards");
    s.capture_radius = 15.0;
    s.territory.radius = 3.0;
    s.players[1].speed = 300.0;
    assert!(Scenario::new(s).is_ok());
}

#[test]
fn a_server_bounds_the_steps_of_an_episode_and_the_players_naming_the_field() {
    let mut s = spec("paper-two-guards");
    s.time_limit = 1e4;
    let sc = Scenario::new(s).unwrap();
    assert_eq!(sc.max_steps(), 1_000_000);
    let e = sc.check_episode_steps(100_000).unwrap_err();
    assert_eq!(e.field, "time_limit");
    assert!(e.reason.contains("100000"), "{e}");
    assert!(sc.check_episode_steps(1_000_000).is_ok());
    let sc = Scenario::new(spec("paper-two-guards")).unwrap();
    assert!(sc.check_players(3).is_ok());
    assert_eq!(sc.check_players(2).unwrap_err().field, "players");
}

#[test]
fn the_rule_base_a_scenario_asks_for_is_counted_and_bounded() {
    // The paper's: 10 angle sets and 7 offset sets; its invader 10 x 7^4, a guard 10 x 7^2.
    let paper = Scenario::new(spec("paper-two-guards")).unwrap();
    assert_eq!(paper.max_rule_base(), 24_010);
    assert!(paper.check_rules(24_010).is_ok());
    let e = paper.check_rules(24_009).unwrap_err();
    assert_eq!(e.field, "facl.offset_sets");
    assert!(e.reason.contains("24010"), "{e}");
    // One guard: the invader observes one guard, 10 x 7^2.
    assert_eq!(
        Scenario::new(spec("paper-one-guard"))
            .unwrap()
            .max_rule_base(),
        490
    );
    // The probe's 35 offset sets: 10 x 35^4 = 15,006,250 rules, under the core's ceiling but far
    // over a server's 100,000.
    let mut s = spec("paper-two-guards");
    s.facl.offset_sets = 35;
    let big = Scenario::new(s).unwrap();
    assert_eq!(big.max_rule_base(), 15_006_250);
    assert!(big.check_rules(100_000).is_err());
}
