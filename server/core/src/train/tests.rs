use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use proto::Start;

use super::*;
use crate::game::builtin;

fn config(name: &str, trials: usize, epochs: usize, seed: u64) -> TrainConfig {
    let scenario = Scenario::new(builtin(name).unwrap()).unwrap();
    let slots = vec![SlotSetup::Learn { init: None }; scenario.players().len()];
    TrainConfig {
        scenario,
        slots,
        trials,
        epochs,
        seed,
        plan: TrainPlan::default(),
    }
}

fn run_on(threads: usize, cfg: &TrainConfig) -> TrainResult {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| run(cfg, &|_| {}, &AtomicBool::new(false)))
        .unwrap()
}

#[test]
fn same_seed_same_payoffs_and_weights_whatever_the_threads() {
    let cfg = config("paper-two-guards", 4, 15, 42);
    let a = run_on(1, &cfg);
    let b = run_on(2, &cfg);
    let c = run_on(2, &cfg);
    for ((x, y), z) in a.trials.iter().zip(&b.trials).zip(&c.trials) {
        assert_eq!(x.payoffs, y.payoffs);
        assert_eq!(y.payoffs, z.payoffs);
        assert_eq!(x.final_trajectory, y.final_trajectory);
        for ((sx, px), (sy, py)) in x.policies.iter().zip(&y.policies) {
            assert_eq!(sx, sy);
            assert_eq!(px, py, "weights of slot {sx} differ");
        }
    }
    assert_eq!(a.steps(), b.steps());
    // A different seed is a different run.
    let d = run_on(2, &config("paper-two-guards", 4, 15, 43));
    assert_ne!(a.trials[0].payoffs, d.trials[0].payoffs);
}

#[test]
fn trials_draw_from_distinct_streams() {
    use rand::RngExt;
    let mut a = trial_rng(1, 0);
    let mut b = trial_rng(1, 1);
    let xa: Vec<u64> = (0..4).map(|_| a.random()).collect();
    let xb: Vec<u64> = (0..4).map(|_| b.random()).collect();
    assert_ne!(xa, xb);
}

#[test]
fn cancel_stops_between_epochs() {
    let cfg = config("paper-two-guards", 2, 1000, 1);
    let cancel = AtomicBool::new(false);
    let seen = AtomicUsize::new(0);
    let progress = |_: Progress| {
        if seen.fetch_add(1, Ordering::SeqCst) == 5 {
            cancel.store(true, Ordering::SeqCst);
        }
    };
    assert_eq!(run(&cfg, &progress, &cancel).unwrap_err(), Cancelled);
    // Each trial stops at the next epoch boundary: at most one more epoch per trial.
    assert!(seen.load(Ordering::SeqCst) <= 6 + cfg.trials);
}

#[test]
fn a_panicking_trial_stops_the_others_and_the_panic_passes_on() {
    let cfg = config("paper-two-guards", 2, 1000, 1);
    let cancel = AtomicBool::new(false);
    let seen = AtomicUsize::new(0);
    let progress = |p: Progress| {
        seen.fetch_add(1, Ordering::SeqCst);
        if p.trial == 0 && p.epoch == 5 {
            panic!("a bug in trial 0");
        }
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let panic = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        pool.install(|| run(&cfg, &progress, &cancel))
    }))
    .unwrap_err();
    assert_eq!(panic.downcast_ref::<&str>(), Some(&"a bug in trial 0"));
    // Left to itself trial 1 would run all its 1000 epochs (1006 calls in all); it stopped at
    // the epoch after the panic reached `run` (unwinding takes a moment, so not at once).
    let n = seen.load(Ordering::SeqCst);
    assert!(n < 1000, "{n} epochs ran");
}

#[test]
fn progress_reports_every_epoch_of_every_trial() {
    let cfg = config("paper-one-guard", 3, 7, 5);
    let seen = AtomicUsize::new(0);
    let r = run(
        &cfg,
        &|_| {
            seen.fetch_add(1, Ordering::SeqCst);
        },
        &AtomicBool::new(false),
    )
    .unwrap();
    assert_eq!(seen.load(Ordering::SeqCst), 21);
    assert_eq!(r.mean_curve().len(), 7);
    assert!(r.trials.iter().all(|t| t.policies.len() == 2));
}

#[test]
fn fixed_players_do_not_learn() {
    let mut cfg = config("paper-two-guards", 1, 5, 3);
    cfg.slots[0] = SlotSetup::Apollonius;
    cfg.slots[1] = SlotSetup::Straight;
    let r = run_on(1, &cfg);
    let slots: Vec<usize> = r.trials[0].policies.iter().map(|(s, _)| *s).collect();
    assert_eq!(slots, vec![2], "only the learning invader returns a policy");
}

#[test]
fn the_learner_learns_only_in_its_turns() {
    // Against Apollonius every training episode, the learning invader never plays one: it
    // keeps its zero weights, while the guards learn.
    let mut cfg = config("paper-two-guards", 1, 6, 3);
    cfg.plan.opponents = vec![Opponent::Apollonius];
    let r = run_on(1, &cfg);
    let zeros = FaclPolicy::zeros(&cfg.scenario, 2);
    let policy = |slot| {
        &r.trials[0]
            .policies
            .iter()
            .find(|(s, _)| *s == slot)
            .unwrap()
            .1
    };
    assert_eq!(policy(2), &zeros, "the benched invader did not learn");
    assert_ne!(
        policy(0),
        &FaclPolicy::zeros(&cfg.scenario, 0),
        "guard 0 learned"
    );
    // With the learner in every other turn it learns.
    cfg.plan.opponents = vec![Opponent::Learner, Opponent::Straight];
    let r = run_on(1, &cfg);
    assert_ne!(&r.trials[0].policies[2].1, &zeros);
}

#[test]
fn a_plan_is_deterministic_and_differs_from_the_paper() {
    let mut cfg = config("paper-two-guards", 3, 12, 42);
    let paper = run_on(2, &cfg);
    for starts_from in [Start::Arena, Start::Widening, Start::Mixed] {
        cfg.plan = TrainPlan {
            opponents: vec![Opponent::Learner, Opponent::Apollonius, Opponent::Straight],
            starts_from,
            teacher: 0.0,
        };
        let (a, b) = (run_on(1, &cfg), run_on(2, &cfg));
        for (x, y) in a.trials.iter().zip(&b.trials) {
            assert_eq!(x.payoffs, y.payoffs);
            assert_eq!(x.policies, y.policies);
        }
        assert_ne!(a.trials[0].payoffs, paper.trials[0].payoffs);
    }
}

#[test]
fn the_territory_frame_and_the_teacher_are_deterministic_for_a_seed() {
    use proto::{Frame, FrameLengths};
    let base = config("paper-two-guards", 3, 12, 42);
    let paper = run_on(2, &base);
    let settings = [
        (FrameLengths::Raw, false, 0.0),
        (FrameLengths::Scaled, false, 0.0),
        (FrameLengths::Raw, true, 0.0),
        (FrameLengths::Raw, false, 0.5),
    ];
    for (lengths, mates, teacher) in settings {
        let mut cfg = base.clone();
        let mut spec = cfg.scenario.spec().clone();
        spec.facl.frame = Frame::Territory;
        spec.facl.frame_lengths = lengths;
        spec.facl.frame_mates = mates;
        cfg.scenario = Scenario::new(spec).unwrap();
        cfg.plan.teacher = teacher;
        let (a, b) = (run_on(1, &cfg), run_on(2, &cfg));
        for (x, y) in a.trials.iter().zip(&b.trials) {
            assert_eq!(x.payoffs, y.payoffs);
            assert_eq!(x.policies, y.policies);
        }
        assert_ne!(a.trials[0].payoffs, paper.trials[0].payoffs);
        // The policies say how they were trained.
        let (_, p) = &a.trials[0].policies[0];
        let file = p.to_proto(0);
        assert!(file.frame.is_some());
        assert_eq!(file.teacher, (teacher > 0.0).then_some(teacher));
    }
    // The teacher pulls the played heading toward the Apollonius one: a run with it is not the
    // run without it.
    let mut with = base.clone();
    with.plan.teacher = 0.5;
    assert_ne!(run_on(1, &with).trials[0].payoffs, paper.trials[0].payoffs);
}

// Learning tests. Each runs the paper's full 10 x 500 (about 3 s per scenario in release) with
// a fixed seed, so they are deterministic; their bounds come from the spread of the same
// statistic over 12 seeds, measured with `territory train --seed 1..12` and reported in
// docs/reproduction.md.

#[test]
fn with_one_guard_the_invader_learns_to_reach_the_territory() {
    let cfg = config("paper-one-guard", 10, 500, 1);
    let r = run_on(2, &cfg);
    let curve = r.mean_curve();
    let start: f64 = curve[..10].iter().sum::<f64>() / 10.0;
    let (end, _) = r.final_payoff(100);
    // Reaching the territory is a payoff of exactly 0. Over seeds 1 to 12 the invader reaches it
    // in 25% to 70% of the last 100 test epochs (seed 1: 45%); 20% is below all of them.
    let reached = r
        .trials
        .iter()
        .flat_map(|t| &t.payoffs[t.payoffs.len() - 100..])
        .filter(|&&p| p == 0.0)
        .count();
    assert!(
        reached as f64 >= 0.2 * 1000.0,
        "reached in {reached} of 1000 final test epochs"
    );
    // When it is captured it is captured closer: the final mean payoff is 0.07 to 0.51 times the
    // mean of the first ten epochs over the 12 seeds (seed 1: 0.51); 0.75 leaves room above the
    // worst and still fails a learner that does not improve.
    assert!(end < 0.75 * start, "final {end} vs first epochs {start}");
}

#[test]
fn with_two_guards_the_learned_payoff_ends_near_the_optimal_payoff() {
    let cfg = config("paper-two-guards", 10, 500, 1);
    let r = run_on(2, &cfg);
    let (end, se) = r.final_payoff(100);
    let optimal = r.optimal.payoff;
    // Over seeds 1 to 12 the 10-trial final mean lies 0.14 to 1.15 from the optimal payoff 5.17
    // (mean 4.57, standard deviation 0.43 across seeds; docs/reproduction.md); a learner that
    // does not learn stays near the untrained 12 to 15.
    assert!(
        (end - optimal).abs() < 1.5,
        "final {end} +- {se}, optimal {optimal}"
    );
    // The standard error over the 10 trials was 0.43 to 1.0 over the 12 seeds.
    assert!(se < 1.5, "standard error {se}");
}

#[test]
fn cancel_stops_inside_an_epoch() {
    // One epoch of this run is two episodes of 10^6 steps (nobody can catch anybody): minutes of
    // work. A flag set while the first training episode runs stops it at the next check, so
    // no epoch ever completes.
    let mut cfg = config("paper-two-guards", 1, 3, 1);
    let mut s = cfg.scenario.spec().clone();
    s.time_limit = 1e4;
    s.capture_radius = 0.0;
    for p in &mut s.players {
        p.speed = 1e-6;
    }
    cfg.scenario = Scenario::new(s).unwrap();
    let cancel = AtomicBool::new(false);
    let seen = AtomicUsize::new(0);
    let progress = |_: Progress| {
        seen.fetch_add(1, Ordering::SeqCst);
    };
    let r = std::thread::scope(|scope| {
        scope.spawn(|| {
            std::thread::sleep(std::time::Duration::from_millis(50));
            cancel.store(true, Ordering::SeqCst);
        });
        run(&cfg, &progress, &cancel)
    });
    assert_eq!(r.unwrap_err(), Cancelled);
    assert_eq!(seen.load(Ordering::SeqCst), 0, "no epoch finished");
}

/// Each trial's guard pair of `r` against the Apollonius and the straight invader, from 100
/// region starts (seed 1): the two ratios to optimal, as `territory panel --starts 100 --seed 1`.
fn panel_ratios(cfg: &TrainConfig, r: &TrainResult) -> Vec<(f64, f64)> {
    panel_ratios_from(cfg, r, Start::Regions)
}

/// As [`panel_ratios`], from 100 starts drawn from `from`.
fn panel_ratios_from(cfg: &TrainConfig, r: &TrainResult, from: Start) -> Vec<(f64, f64)> {
    use crate::facl::FaclAgent;
    use eval::{PanelInvader, PanelStarts};
    let s = &cfg.scenario;
    let n = s.players().len();
    let invaders = ["apollonius", "straight"].map(|name| PanelInvader {
        name: name.into(),
        controllers: vec![
            if name == "straight" {
                Controller::Straight
            } else {
                Controller::Apollonius
            };
            n
        ],
    });
    let starts = PanelStarts {
        from,
        n: 100,
        seed: 1,
    };
    r.trials
        .iter()
        .map(|t| {
            let mut guards = vec![Controller::Apollonius; n];
            for (slot, p) in &t.policies {
                guards[*slot] = Controller::facl(FaclAgent::new(p.clone()), false);
            }
            let p = eval::panel(s, &guards, &invaders, starts);
            let ratio = |k: usize| p.rows[k].starts.as_ref().and_then(|x| x.ratio).unwrap();
            (ratio(0), ratio(1))
        })
        .collect()
}

/// The chosen setting of docs/reproduction.md ("Guards that hold"), the first-start
/// bootstrap's: guards that observe their distance to the territory too
/// (`facl.guard_inputs = distance`), 2000 epochs with the rates decayed four times more slowly,
/// so that the last epoch's rates are the paper's at its 500th.
fn chosen_config(seed: u64) -> TrainConfig {
    let mut cfg = config("paper-two-guards", 10, 2000, seed);
    let mut spec = cfg.scenario.spec().clone();
    spec.facl.alpha_decay = 0.99975;
    spec.facl.beta_decay = 0.9985;
    spec.facl.sigma_decay = 0.9985;
    spec.facl.guard_inputs = proto::GuardInputs::Distance;
    cfg.scenario = Scenario::new(spec).unwrap();
    cfg
}

#[test]
fn guards_that_see_their_distance_to_the_territory_hold_better_than_the_paper_s() {
    let paper_cfg = config("paper-two-guards", 10, 500, 1);
    let chosen_cfg = chosen_config(1);
    let mean = |xs: &[(f64, f64)], f: fn(&(f64, f64)) -> f64| {
        xs.iter().map(f).sum::<f64>() / xs.len() as f64
    };
    let paper = panel_ratios(&paper_cfg, &run_on(2, &paper_cfg));
    let chosen = panel_ratios(&chosen_cfg, &run_on(2, &chosen_cfg));
    let (paper_a, paper_s) = (mean(&paper, |r| r.0), mean(&paper, |r| r.1));
    let (chosen_a, chosen_s) = (mean(&chosen, |r| r.0), mean(&chosen, |r| r.1));
    let gain = (chosen_a + chosen_s) - (paper_a + paper_s);
    let figures =
        format!("apollonius {chosen_a:.3} vs {paper_a:.3}, straight {chosen_s:.3} vs {paper_s:.3}");
    // Means over the ten pairs of `territory panel --starts 100 --seed 1` from the region
    // starts, the chosen setting against the paper's, for training seeds 1 to 4
    // (docs/reproduction.md, "Guards that hold"): Apollonius 0.55/0.32, 0.54/0.32, 0.48/0.27,
    // 0.54/0.25; straight 0.81/0.62, 0.82/0.69, 0.77/0.59, 0.80/0.57. The gain in the sum of
    // the two is 0.43, 0.35, 0.38 and 0.52 (seed 1: 0.43); 0.15 is below all of them by more
    // than twice the spread of the seeds' gains around their mean, and a setting no better
    // than the paper's (the same runs on both sides) has a gain of exactly 0 and fails.
    assert!(gain > 0.15, "gain {gain:.3}: {figures}");
    // It gained against each invader at every seed (by 0.21 to 0.29 and 0.13 to 0.23).
    assert!(chosen_a > paper_a && chosen_s > paper_s, "{figures}");
}

/// The first-start bootstrap's setting (docs/reproduction.md, "Guards that hold from any
/// start"): every player in the territory's frame, training from arena starts with the
/// Apollonius heading as a teacher (0.5, decayed to zero over the run), the slow decay.
fn anywhere_config(trials: usize, seed: u64) -> TrainConfig {
    let mut cfg = chosen_config(seed);
    cfg.trials = trials;
    let mut spec = cfg.scenario.spec().clone();
    spec.facl.guard_inputs = proto::GuardInputs::Paper;
    spec.facl.frame = proto::Frame::Territory;
    cfg.scenario = Scenario::new(spec).unwrap();
    cfg.plan = TrainPlan {
        opponents: vec![],
        starts_from: Start::Arena,
        teacher: 0.5,
    };
    cfg
}

#[test]
fn guards_in_the_territory_s_frame_taught_from_anywhere_hold_across_the_arena() {
    let mut distance_cfg = chosen_config(1);
    distance_cfg.trials = 4;
    let anywhere_cfg = anywhere_config(4, 1);
    let mean = |xs: &[(f64, f64)], f: fn(&(f64, f64)) -> f64| {
        xs.iter().map(f).sum::<f64>() / xs.len() as f64
    };
    let distance = panel_ratios_from(&distance_cfg, &run_on(2, &distance_cfg), Start::Arena);
    let anywhere = panel_ratios_from(&anywhere_cfg, &run_on(2, &anywhere_cfg), Start::Arena);
    let (d_a, d_s) = (mean(&distance, |r| r.0), mean(&distance, |r| r.1));
    let (w_a, w_s) = (mean(&anywhere, |r| r.0), mean(&anywhere, |r| r.1));
    let figures = format!("apollonius {w_a:.3} vs {d_a:.3}, straight {w_s:.3} vs {d_s:.3}");
    // Means over four pairs of `territory panel --starts 100 --seed 1 --starts-from arena`, for
    // training seeds 1 to 4 (docs/reproduction.md): against the Apollonius invader this setting
    // 0.70, 0.73, 0.69, 0.70 (each a mean of four pairs with a standard error of 0.01 to 0.02),
    // distance with slow decay 0.10, 0.08, 0.10, 0.09; against the straight one 1.13, 1.14,
    // 1.13, 1.13 and 0.24, 0.24, 0.24, 0.23. The gains (0.59 to 0.65 and 0.89 to 0.90) are
    // thirty standard errors of a seed's mean; half of them still separates the two by fifteen,
    // and a setting no better than the other (the same runs on both sides) gains exactly 0.
    assert!(w_a - d_a > 0.3, "{figures}");
    assert!(w_s - d_s > 0.45, "{figures}");
}
