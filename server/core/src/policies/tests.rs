use rand::SeedableRng;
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
