use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::game::{Scenario, builtin};
use crate::train::test_starts;

fn paper(name: &str) -> Game {
    Game::new(Scenario::new(builtin(name).unwrap()).unwrap())
}

#[test]
fn optimal_play_from_the_paper_test_starts_comes_near_5_13() {
    // The paper reports 5.13; DESIGN.md section 3 (an independent re-implementation of the same
    // construction: oval boundary, straight paths, K = 1, recomputed every step) reports about
    // 5.17, and asks for agreement with the paper within 0.1.
    let g = paper("paper-two-guards");
    let o = optimal_episode(&g, &test_starts(g.scenario()), None);
    assert_eq!(o.outcome, Outcome::Captured);
    assert!((o.payoff - 5.13).abs() < 0.1, "optimal payoff {}", o.payoff);
}

#[test]
fn a_second_guard_pushes_the_optimal_capture_farther_out() {
    // With one guard the optimal guard still reaches the territory first (it is 14.3 units from
    // its edge, 14.3 s; the invader 21 units, 16.2 s), so optimal play ends in a capture close to
    // the territory; a second guard intercepts much farther out.
    let one = paper("paper-one-guard");
    let two = paper("paper-two-guards");
    let o1 = optimal_episode(&one, &test_starts(one.scenario()), None);
    let o2 = optimal_episode(&two, &test_starts(two.scenario()), None);
    assert_eq!(o1.outcome, Outcome::Captured);
    assert!(o1.payoff < o2.payoff, "{o1:?} vs {o2:?}");
}

#[test]
fn the_textbook_circles_leave_an_opening() {
    // DESIGN.md section 3: with the bare circles the payoff falls to 1 to 3.5.
    let mut spec = builtin("paper-two-guards").unwrap();
    spec.apollonius.boundary = proto::ApolloniusBoundary::Circle;
    let g = Game::new(Scenario::new(spec).unwrap());
    let o = optimal_episode(&g, &test_starts(g.scenario()), None);
    assert!(o.payoff < 4.0, "{o:?}");
}

#[test]
fn the_optimal_invader_beats_the_straight_line_invader_against_optimal_guards() {
    let g = paper("paper-two-guards");
    let rates = Rates::frozen();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut m = Match::new(
        g.clone(),
        vec![
            Controller::Apollonius,
            Controller::Apollonius,
            Controller::Straight,
        ],
    );
    let straight = m.run(&rates, false, &mut rng, None);
    let optimal = optimal_episode(&g, &test_starts(g.scenario()), None);
    // The simulation is deterministic: the comparison is exact, no tolerance is involved.
    assert!(
        straight.payoff > optimal.payoff,
        "{straight:?} vs {optimal:?}"
    );
}

#[test]
fn a_trajectory_records_every_frame() {
    let g = paper("paper-two-guards");
    let mut t = Trajectory::new(&g);
    let o = optimal_episode(&g, &test_starts(g.scenario()), Some(&mut t));
    assert_eq!(t.frames() as u64, o.steps + 1);
    let (x, y, h, active) = t.at(0, 2);
    assert_eq!((x, y, h, active), (5.0, 25.0, 0.0, true));
    assert!(
        !t.at(t.frames() - 1, 2).3,
        "the captured invader is inactive in the last frame"
    );
}

#[test]
fn a_cancelled_episode_stops_within_the_check_interval() {
    // Everybody nearly still and no capture possible: the episode would run its whole
    // 10^6-step time limit. With the flag set it stops at the first check, before any step.
    let mut s = builtin("paper-two-guards").unwrap();
    s.time_limit = 1e4;
    s.capture_radius = 0.0;
    for p in &mut s.players {
        p.speed = 1e-6;
    }
    let g = Game::new(Scenario::new(s).unwrap());
    let cancel = AtomicBool::new(true);
    let r = optimal_episode_cancellable(&g, &test_starts(g.scenario()), None, &cancel);
    assert_eq!(r, Err(Cancelled));
    // Unset, the same call plays to the end (checked on a short limit to keep the test fast).
    let mut s = g.scenario().spec().clone();
    s.time_limit = 30.0;
    let g = Game::new(Scenario::new(s).unwrap());
    cancel.store(false, Ordering::Relaxed);
    let r = optimal_episode_cancellable(&g, &test_starts(g.scenario()), None, &cancel).unwrap();
    assert_eq!(r.outcome, Outcome::Timeout);
    assert_eq!(r.steps, 3000);
}

/// The paper's two-guard game in an arena so large that no wall is reached, every FACL slot in
/// the given frame with seeded random weights (headings anywhere on the circle).
fn open_field(frame: proto::Frame, lengths: proto::FrameLengths, mates: bool) -> Match {
    let mut spec = builtin("paper-two-guards").unwrap();
    spec.arena = proto::ArenaSpec {
        x_min: -400.0,
        x_max: 400.0,
        y_min: -400.0,
        y_max: 400.0,
    };
    spec.facl.frame = frame;
    spec.facl.frame_lengths = lengths;
    spec.facl.frame_mates = mates;
    let scenario = Scenario::new(spec).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let controllers = (0..scenario.players().len())
        .map(|slot| {
            let mut p = crate::facl::FaclPolicy::zeros(&scenario, slot).to_proto(slot);
            for w in &mut p.actor {
                *w = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            }
            let policy = crate::facl::FaclPolicy::from_proto(&scenario, slot, &p).unwrap();
            Controller::facl(crate::facl::FaclAgent::new(policy), false)
        })
        .collect();
    Match::new(Game::new(scenario), controllers)
}

/// The starts turned by `angle` about the territory's centre, first reflected across the
/// horizontal line through it when `mirror`.
fn turned(starts: &[Pose], c: [f64; 2], angle: f64, mirror: bool) -> Vec<Pose> {
    let (s, co) = angle.sin_cos();
    starts
        .iter()
        .map(|p| {
            let (mut x, mut y, mut h) = (p.x - c[0], p.y - c[1], p.heading);
            if mirror {
                y = -y;
                h = -h;
            }
            Pose {
                x: c[0] + co * x - s * y,
                y: c[1] + s * x + co * y,
                heading: {
                    x = h + angle;
                    x
                },
            }
        })
        .collect()
}

/// Plays the match from `starts`: the first step's headings and the payoff.
fn play_from(m: &mut Match, starts: &[Pose]) -> (Vec<f64>, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    m.reset(starts);
    m.step(&Rates::frozen(), false, &mut rng);
    let first = m.last_headings().to_vec();
    let s = m.run(&Rates::frozen(), false, &mut rng, None);
    (first, s.payoff)
}

#[test]
fn in_the_territory_frame_a_turned_or_mirrored_game_plays_the_same() {
    use proto::{Frame, FrameLengths};
    let settings = [
        (FrameLengths::Raw, false),
        (FrameLengths::Scaled, false),
        (FrameLengths::Raw, true),
    ];
    for (lengths, mates) in settings {
        let mut m = open_field(Frame::Territory, lengths, mates);
        let c = m.game().scenario().spec().territory.center;
        let start = test_starts(m.game().scenario());
        let (h0, payoff) = play_from(&mut m, &start);
        for k in 0..8 {
            for mirror in [false, true] {
                let angle = k as f64 * std::f64::consts::FRAC_PI_4 + 0.3;
                let (h, p) = play_from(&mut m, &turned(&start, c, angle, mirror));
                for (a, b) in h0.iter().zip(&h) {
                    // The turned (mirrored) game's first action is the turned (mirrored) one.
                    let want = if mirror { angle - a } else { angle + a };
                    assert!(
                        crate::game::wrap_angle(b - want).abs() < 1e-9,
                        "{lengths:?} mates {mates}: turned by {angle}, mirror {mirror}: {b} != {want}"
                    );
                }
                // Rounding differs between the turned games; over a whole game it stays far
                // below 1e-9 (the controllers are piecewise smooth in the positions).
                assert!(
                    (p - payoff).abs() < 1e-9,
                    "{lengths:?} mates {mates}: turned by {angle}, mirror {mirror}: {p} != {payoff}"
                );
            }
        }
    }
    // The paper's world frame is not so: the same game turned a quarter plays otherwise.
    let mut m = open_field(Frame::World, FrameLengths::Raw, false);
    let c = m.game().scenario().spec().territory.center;
    let start = test_starts(m.game().scenario());
    let (_, payoff) = play_from(&mut m, &start);
    let (_, p) = play_from(
        &mut m,
        &turned(&start, c, std::f64::consts::FRAC_PI_2, false),
    );
    assert!((p - payoff).abs() > 1e-3, "{p} == {payoff}");
}
