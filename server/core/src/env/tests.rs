use proto::Start;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::game::builtin;
use crate::policies::{Trajectory, optimal_episode};
use crate::train::test_starts;

fn scenario(name: &str) -> Scenario {
    Scenario::new(builtin(name).unwrap()).unwrap()
}

/// A wire word of one of the scenario's enums.
fn word<T: serde::de::DeserializeOwned>(w: &str) -> T {
    serde_json::from_value(serde_json::Value::from(w)).unwrap()
}

fn everyone_learns(s: &Scenario, observation: Observation, start: Start) -> Env {
    let n = s.players().len();
    let config = EnvConfig {
        learners: (0..n).collect(),
        observation,
        rewards: Rewards::Paper,
        start,
        ends: EpisodeEnd::Game,
        decisions: Decisions::default(),
    };
    Env::new(s.clone(), vec![Controller::Straight; n], config, 1).unwrap()
}

#[test]
fn every_learner_taking_the_optimal_actions_is_optimal_play_step_for_step() {
    for frame in ["world", "territory"] {
        let mut spec = builtin("paper-two-guards").unwrap();
        spec.facl.frame = word(frame);
        let s = Scenario::new(spec).unwrap();
        let mut env = everyone_learns(&s, Observation::Inputs, Start::Scenario);
        let mut trace = Trajectory::new(env.game());
        let mut a = vec![0.0; 3];
        while env.ending().is_none() {
            env.optimal_actions(&mut a);
            env.step(&a).unwrap();
            trace.push(env.game());
        }
        let game = Game::new(s.clone());
        let mut optimal = Trajectory::new(&game);
        let o = optimal_episode(&game, &test_starts(&s), Some(&mut optimal));
        let end = env.ending().unwrap();
        assert_eq!((end.outcome, end.steps), (o.outcome, o.steps), "{frame}");
        // The world frame hands the planner's headings through untouched; the territory frame
        // turns them there and back, one rounding each way.
        let tol = if frame == "world" { 0.0 } else { 1e-9 };
        assert!(
            (end.payoff - o.payoff).abs() <= tol,
            "{frame}: {end:?} vs {o:?}"
        );
        assert_eq!(trace.data.len(), optimal.data.len());
        for (x, y) in trace.data.iter().zip(&optimal.data) {
            assert!((x - y).abs() <= tol, "{frame}: {x} vs {y}");
        }
    }
}

#[test]
fn opponents_play_in_rust_as_they_would_in_a_match() {
    // The invader learns and takes the straight line's heading; the guards are Apollonius: the
    // same game as a match of Apollonius guards against the straight invader.
    let s = scenario("paper-two-guards");
    let config = EnvConfig {
        learners: vec![2],
        observation: Observation::State,
        rewards: Rewards::Paper,
        start: Start::Scenario,
        ends: EpisodeEnd::Game,
        decisions: Decisions::default(),
    };
    let mut env = Env::new(s.clone(), vec![Controller::Apollonius; 3], config, 0).unwrap();
    while env.ending().is_none() {
        let h = crate::apollonius::straight_heading(env.game(), 2);
        env.step(&[h]).unwrap();
    }
    let mut m = Match::new(
        Game::new(s.clone()),
        vec![
            Controller::Apollonius,
            Controller::Apollonius,
            Controller::Straight,
        ],
    );
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let want = m.run(&Rates::frozen(), false, &mut rng, None);
    assert_eq!(env.ending().unwrap().payoff, want.payoff);
    assert_eq!(env.ending().unwrap().steps, want.steps);
}

#[test]
fn a_heading_that_is_not_a_number_is_refused_and_nothing_moves() {
    let s = scenario("paper-two-guards");
    let mut env = everyone_learns(&s, Observation::Inputs, Start::Scenario);
    let before = env.game().players().to_vec();
    let err = env.step(&[0.0, f64::NAN, 0.0]).unwrap_err();
    assert!(
        matches!(
            err,
            EnvError::NonFinite {
                learner: 1,
                slot: 1,
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(env.game().players(), &before[..]);
    assert_eq!(env.game().steps(), 0);
    assert!(matches!(
        env.step(&[0.0]),
        Err(EnvError::Actions {
            given: 1,
            learners: 3
        })
    ));
}

#[test]
fn a_game_that_is_over_neither_moves_nor_rewards() {
    let s = scenario("paper-two-guards");
    let mut env = everyone_learns(&s, Observation::Inputs, Start::Scenario);
    let mut a = vec![0.0; 3];
    let mut last = StepResult::default();
    while env.ending().is_none() {
        env.optimal_actions(&mut a);
        last = env.step(&a).unwrap();
    }
    assert!(last.terminated && (0..3).any(|k| env.reward(k) != 0.0));
    let (players, steps) = (env.game().players().to_vec(), env.game().steps());
    let again = env.step(&a).unwrap();
    assert_eq!(again, last);
    assert_eq!(
        (env.game().players(), env.game().steps()),
        (&players[..], steps)
    );
    assert!((0..3).all(|k| env.reward(k) == 0.0));
}

#[test]
fn bad_learners_are_named() {
    let s = scenario("paper-two-guards");
    let config = |learners| EnvConfig {
        learners,
        observation: Observation::Inputs,
        rewards: Rewards::Paper,
        start: Start::Scenario,
        ends: EpisodeEnd::Game,
        decisions: Decisions::default(),
    };
    let c = vec![Controller::Apollonius; 3];
    let e = Env::new(s.clone(), c.clone(), config(vec![3]), 0).unwrap_err();
    assert_eq!(
        e.to_string(),
        "learner slot 3: the scenario has slots 0 to 2"
    );
    let e = Env::new(s.clone(), c.clone(), config(vec![2, 2]), 0).unwrap_err();
    assert_eq!(e.to_string(), "learner slot 2: named twice");
    let e = Env::new(s, c[..2].to_vec(), config(vec![2]), 0).unwrap_err();
    assert!(matches!(e, EnvError::Controllers { given: 2, slots: 3 }));
}

#[test]
fn observations_stay_inside_their_declared_bounds_whatever_is_played() {
    // Random headings from starts across the arena, in every sight, until every game has ended
    // many times: each observation is inside the bounds an observation space declares (what
    // Gymnasium's and PettingZoo's checkers assert).
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for name in ["paper-two-guards", "four-guards-two-invaders"] {
        for (frame, lengths, mates, distance) in [
            ("world", "raw", false, false),
            ("world", "raw", false, true),
            ("territory", "raw", false, false),
            ("territory", "scaled", false, false),
            ("territory", "raw", true, false),
        ] {
            let mut spec = builtin(name).unwrap();
            spec.facl.frame = word(frame);
            spec.facl.frame_lengths = word(lengths);
            spec.facl.frame_mates = mates;
            if distance {
                spec.facl.guard_inputs = proto::GuardInputs::Distance;
            }
            let s = Scenario::new(spec).unwrap();
            for observation in [Observation::Inputs, Observation::State] {
                let mut env = everyone_learns(&s, observation, Start::Arena);
                let l = env.learners().len();
                let bounds: Vec<_> = (0..l).map(|k| env.observation_bounds(k)).collect();
                let mut obs = vec![0.0; 64];
                for _ in 0..20 {
                    env.reset(None);
                    while env.ending().is_none() {
                        for (k, (lo, hi)) in bounds.iter().enumerate() {
                            let len = env.observation_len(k);
                            assert_eq!((lo.len(), hi.len()), (len, len));
                            env.observe(k, &mut obs);
                            for (i, x) in obs[..len].iter().enumerate() {
                                assert!(
                                    lo[i] <= *x && *x <= hi[i],
                                    "{name} {frame} {lengths} mates={mates}: learner {k} input {i} = {x} outside [{}, {}]",
                                    lo[i],
                                    hi[i]
                                );
                            }
                        }
                        let a: Vec<f64> = (0..l).map(|_| rng.random_range(-4.0..4.0)).collect();
                        env.step(&a).unwrap();
                    }
                }
            }
        }
    }
}

#[test]
fn the_payoff_rewards_sum_to_each_side_s_payoff() {
    let s = scenario("four-guards-two-invaders");
    let n = s.players().len();
    let config = EnvConfig {
        learners: (0..n).collect(),
        observation: Observation::Inputs,
        rewards: Rewards::Payoff,
        start: Start::Regions,
        ends: EpisodeEnd::Game,
        decisions: Decisions::default(),
    };
    let mut env = Env::new(s.clone(), vec![Controller::Straight; n], config, 3).unwrap();
    let mut sums = vec![0.0; n];
    let mut a = vec![0.0; n];
    while env.ending().is_none() {
        env.optimal_actions(&mut a);
        env.step(&a).unwrap();
        for (k, sum) in sums.iter_mut().enumerate() {
            *sum += env.reward(k);
        }
    }
    let payoff = env.ending().unwrap().payoff;
    let g = env.game();
    for (slot, sum) in sums.iter().enumerate() {
        match g.role(slot) {
            proto::Role::Guard => assert_eq!(*sum, payoff),
            proto::Role::Invader => assert_eq!(*sum, -g.invader_payoff(slot)),
        }
    }
    let team: f64 = s.invaders().iter().map(|&i| -sums[i]).sum::<f64>() / 2.0;
    assert!((team - payoff).abs() < 1e-12);
}

/// Steps a batch of `n` games with seeded random actions for `steps` steps; returns everything
/// it wrote.
fn run_batch(n: usize, steps: usize, threads: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let s = scenario("paper-two-guards");
    let config = EnvConfig {
        learners: vec![2],
        observation: Observation::Inputs,
        rewards: Rewards::Paper,
        start: Start::Regions,
        ends: EpisodeEnd::Game,
        decisions: Decisions::default(),
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let seeds: Vec<u64> = (11..11 + n as u64).collect();
    let mut b = Batch::new(s, vec![Controller::Apollonius; 3], config, &seeds)
        .unwrap()
        .with_autoreset(Autoreset::SameStep);
    let w = b.width();
    let mut obs = vec![0.0; n * w];
    b.reset(Some(&seeds), &mut obs);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (mut all_obs, mut all_rew, mut all_pay) = (obs.clone(), Vec::new(), Vec::new());
    for _ in 0..steps {
        let a: Vec<f64> = (0..n).map(|_| rng.random_range(-3.0..3.0)).collect();
        let (mut rew, mut term, mut trunc) = (vec![0.0; n], vec![false; n], vec![false; n]);
        let (mut fin, mut pay, mut out) = (vec![0.0; n * w], vec![0.0; n], vec![None; n]);
        pool.install(|| {
            b.step(
                &a,
                BatchOut {
                    observations: &mut obs,
                    rewards: &mut rew,
                    terminated: &mut term,
                    truncated: &mut trunc,
                    final_observations: &mut fin,
                    payoffs: &mut pay,
                    outcomes: &mut out,
                    steps: &mut vec![0; n],
                },
            )
            .unwrap()
        });
        for i in 0..n {
            assert_eq!(term[i] || trunc[i], out[i].is_some());
            assert_eq!(out[i].is_some(), !pay[i].is_nan());
        }
        all_obs.extend_from_slice(&obs);
        all_rew.extend_from_slice(&rew);
        all_pay.extend(pay.iter().filter(|p| !p.is_nan()));
    }
    (all_obs, all_rew, all_pay)
}

#[test]
fn a_batch_gives_the_same_numbers_on_one_thread_and_on_two() {
    let one = run_batch(130, 900, 1);
    let two = run_batch(130, 900, 2);
    assert!(!one.2.is_empty(), "some games ended and were reset");
    assert_eq!(one, two);
}

#[test]
fn a_batch_game_is_the_lone_game_of_its_seed_and_resets_itself() {
    // Game i of a batch seeded s plays as an Env seeded s + i: the same starts, and after an
    // end, the same next start.
    let s = scenario("paper-two-guards");
    let config = EnvConfig {
        learners: vec![2],
        observation: Observation::Inputs,
        rewards: Rewards::Paper,
        start: Start::Arena,
        ends: EpisodeEnd::Game,
        decisions: Decisions::default(),
    };
    let c = vec![Controller::Apollonius; 3];
    let mut b = Batch::new(s.clone(), c.clone(), config.clone(), &[40, 41, 42])
        .unwrap()
        .with_autoreset(Autoreset::SameStep);
    let mut lone = Env::new(s, c, config, 42).unwrap();
    assert_eq!(b.env(2).start(), lone.start());
    let w = b.width();
    let (mut obs, mut rew, mut term, mut trunc) = (
        vec![0.0; 3 * w],
        vec![0.0; 3],
        vec![false; 3],
        vec![false; 3],
    );
    let (mut fin, mut pay, mut out) = (vec![0.0; 3 * w], vec![0.0; 3], vec![None; 3]);
    let mut ended = 0;
    let mut mine = vec![0.0; w];
    for _ in 0..6000 {
        b.step(
            &[0.5, 0.5, 0.5],
            BatchOut {
                observations: &mut obs,
                rewards: &mut rew,
                terminated: &mut term,
                truncated: &mut trunc,
                final_observations: &mut fin,
                payoffs: &mut pay,
                outcomes: &mut out,
                steps: &mut [0; 3],
            },
        )
        .unwrap();
        lone.step(&[0.5]).unwrap();
        assert_eq!(rew[2], lone.reward(0));
        if let Some(end) = lone.ending() {
            assert_eq!(pay[2], end.payoff);
            lone.observe(0, &mut mine);
            assert_eq!(&fin[2 * w..], &mine[..]);
            lone.reset(None);
            ended += 1;
        }
        lone.observe(0, &mut mine);
        assert_eq!(&obs[2 * w..], &mine[..]);
        assert_eq!(b.env(2).start(), lone.start());
    }
    assert!(ended >= 2, "{ended} games ended");
}

/// One step of a batch with `actions`: each game's outcome if its episode ended at this step.
fn step_batch(b: &mut Batch, actions: &[f64]) -> Vec<Option<Outcome>> {
    let (n, w) = (b.len(), b.width() * b.learners());
    let (mut obs, mut rew, mut term, mut trunc) = (
        vec![0.0; n * w],
        vec![0.0; n * b.learners()],
        vec![false; n],
        vec![false; n],
    );
    let (mut fin, mut pay, mut out) = (vec![0.0; n * w], vec![0.0; n], vec![None; n]);
    b.step(
        actions,
        BatchOut {
            observations: &mut obs,
            rewards: &mut rew,
            terminated: &mut term,
            truncated: &mut trunc,
            final_observations: &mut fin,
            payoffs: &mut pay,
            outcomes: &mut out,
            steps: &mut vec![0; n],
        },
    )
    .unwrap();
    out
}

#[test]
fn a_learners_episode_ends_when_its_invader_stops_while_another_plays() {
    // Four guards, two invaders: the learner (slot 4, moved to 2.8 m from the guard at (15, 15))
    // heads for that guard and is caught within a second, while the other invader (from
    // (28, 28), caught after some two seconds) plays on.
    let mut spec = builtin("four-guards-two-invaders").unwrap();
    spec.players[4].start = Pose {
        x: 13.0,
        y: 17.0,
        heading: -std::f64::consts::FRAC_PI_4,
    };
    let s = Scenario::new(spec).unwrap();
    let config = |ends| EnvConfig {
        learners: vec![4],
        observation: Observation::State,
        rewards: Rewards::Payoff,
        start: Start::Scenario,
        ends,
        decisions: Decisions::default(),
    };
    let c = vec![Controller::Apollonius; 6];
    let mut mine = Env::new(s.clone(), c.clone(), config(EpisodeEnd::Learners), 0).unwrap();
    let mut whole = Env::new(s.clone(), c.clone(), config(EpisodeEnd::Game), 0).unwrap();
    let mut batches = [EpisodeEnd::Learners, EpisodeEnd::Game].map(|ends| {
        Batch::new(s.clone(), c.clone(), config(ends), &[0])
            .unwrap()
            .with_autoreset(Autoreset::SameStep)
    });
    let a = [-std::f64::consts::FRAC_PI_4];
    loop {
        let r = mine.step(&a).unwrap();
        assert!(!whole.step(&a).unwrap().done(), "the game goes on");
        assert_eq!(mine.game().players(), whole.game().players());
        let [of_mine, of_whole] = batches.each_mut().map(|b| step_batch(b, &a)[0]);
        assert_eq!(of_whole, None);
        if r.done() {
            assert!(r.terminated);
            assert_eq!(of_mine, Some(Outcome::Captured), "the batch ends it too");
            break;
        }
        assert_eq!(of_mine, None);
    }
    let end = mine.ending().unwrap();
    assert_eq!(end.outcome, Outcome::Captured);
    assert_eq!(end.steps, mine.game().steps());
    assert!(mine.game().player(5).active && !mine.game().is_over());
    assert!(mine.is_over() && !mine.is_live(0));
    assert_eq!(mine.reward(0), -mine.game().invader_payoff(4));
    assert_eq!(whole.ending(), None);
    assert_eq!(batches[0].env(0).game().steps(), 0, "reset at once");
    assert!(batches[1].env(0).game().steps() > 0);
    // The ended episode stands still and rewards nothing; the whole game plays on.
    let steps = mine.game().steps();
    assert!(mine.step(&a).unwrap().terminated);
    assert_eq!((mine.game().steps(), mine.reward(0)), (steps, 0.0));
    whole.step(&a).unwrap();
    assert_eq!(whole.game().steps(), steps + 1);
}

#[test]
fn a_restored_environment_plays_on_as_the_original() {
    // Apollonius guards against the learner invader from arena starts, in games of at most
    // 10 s (1,000 steps): the restored copy was made with another seed and start, so only its
    // state can make it play the same, through several resets.
    let mut spec = builtin("four-guards-two-invaders").unwrap();
    spec.time_limit = 10.0;
    let s = Scenario::new(spec).unwrap();
    let n = s.players().len();
    let config = |start| EnvConfig {
        learners: vec![4],
        observation: Observation::Inputs,
        rewards: Rewards::Paper,
        start,
        ends: EpisodeEnd::Learners,
        decisions: Decisions::default(),
    };
    let c = vec![Controller::Apollonius; n];
    let mut a = Env::new(s.clone(), c.clone(), config(Start::Arena), 5).unwrap();
    for t in 0..150 {
        a.step(&[0.01 * t as f64]).unwrap();
    }
    let mut b = Env::new(s.clone(), c.clone(), config(Start::Regions), 6).unwrap();
    b.restore(&a.state()).unwrap();
    assert_eq!(b.state(), a.state());
    let (mut oa, mut ob) = (vec![0.0; 5], vec![0.0; 5]);
    let mut resets = 0;
    for t in 0..4000 {
        let h = [(t % 70) as f64 * 0.1];
        assert_eq!(a.step(&h).unwrap(), b.step(&h).unwrap());
        assert_eq!(a.reward(0), b.reward(0));
        a.observe(0, &mut oa);
        b.observe(0, &mut ob);
        assert_eq!(oa, ob);
        assert_eq!(a.ending(), b.ending());
        if a.ending().is_some() {
            a.reset(None);
            b.reset(None);
            assert_eq!(a.start(), b.start(), "the draws go on alike");
            resets += 1;
        }
    }
    assert!(resets >= 2, "{resets} resets");
    let mut bad = a.state();
    bad.fates[4] = InvaderFate::Reached { step: 3 };
    let before = b.state();
    assert!(matches!(b.restore(&bad), Err(EnvError::State(_))));
    bad.players.pop();
    assert!(matches!(b.restore(&bad), Err(EnvError::State(_))));
    assert_eq!(b.state(), before, "a refused state changes nothing");
}

#[test]
fn next_step_autoreset_answers_the_last_observation_then_resets_at_the_next_step() {
    let s = scenario("paper-two-guards");
    let config = EnvConfig {
        learners: vec![2],
        observation: Observation::Inputs,
        rewards: Rewards::Paper,
        start: Start::Arena,
        ends: EpisodeEnd::Learners,
        decisions: Decisions::default(),
    };
    let c = vec![Controller::Apollonius; 3];
    let mut b = Batch::new(s.clone(), c.clone(), config.clone(), &[7]).unwrap();
    assert_eq!(b.autoreset(), Autoreset::NextStep, "Gymnasium's default");
    let mut lone = Env::new(s, c, config, 7).unwrap();
    let w = b.width();
    let (mut obs, mut fin, mut mine) = (vec![0.0; w], vec![0.0; w], vec![0.0; w]);
    let (mut rew, mut pay, mut steps) = ([0.0], [0.0], [0]);
    let (mut term, mut trunc, mut outc) = ([false], [false], [None]);
    let (mut pending, mut ends) = (false, 0);
    for t in 0..8000 {
        let a = [0.3 + 0.01 * (t % 50) as f64];
        let out = BatchOut {
            observations: &mut obs,
            rewards: &mut rew,
            terminated: &mut term,
            truncated: &mut trunc,
            final_observations: &mut fin,
            payoffs: &mut pay,
            outcomes: &mut outc,
            steps: &mut steps,
        };
        b.step(&a, out).unwrap();
        if pending {
            lone.reset(None);
            assert_eq!(
                (rew[0], term[0], trunc[0], outc[0]),
                (0.0, false, false, None)
            );
            pending = false;
        } else {
            let r = lone.step(&a).unwrap();
            assert_eq!((term[0], trunc[0]), (r.terminated, r.truncated));
            assert_eq!(rew[0], lone.reward(0));
            if let Some(end) = lone.ending() {
                assert_eq!(
                    (pay[0], outc[0], steps[0]),
                    (end.payoff, Some(end.outcome), end.steps)
                );
                assert_eq!(fin, obs, "the last observation, answered as it is");
                (pending, ends) = (true, ends + 1);
            }
        }
        lone.observe(0, &mut mine);
        assert_eq!(obs, mine, "step {t}");
    }
    assert!(ends >= 2, "{ends} episodes ended");
}

fn invader_env(decisions: Decisions, seed: u64) -> Env {
    let config = EnvConfig {
        learners: vec![2],
        observation: Observation::Inputs,
        rewards: Rewards::Paper,
        start: Start::Arena,
        ends: EpisodeEnd::Learners,
        decisions,
    };
    let s = scenario("paper-two-guards");
    Env::new(s, vec![Controller::Apollonius; 3], config, seed).unwrap()
}

#[test]
fn a_decision_of_k_steps_is_k_steps_of_the_physics_with_their_rewards_summed() {
    let k = 7;
    let mut held = invader_env(
        Decisions {
            steps: k,
            action: Action::Heading,
        },
        4,
    );
    let mut each = invader_env(Decisions::default(), 4);
    let mut t = 0;
    while held.ending().is_none() {
        let a = [0.2 * (t % 31) as f64];
        let r = held.step(&a).unwrap();
        let mut sum = 0.0;
        for _ in 0..k {
            if each.ending().is_some() {
                break;
            }
            each.step(&a).unwrap();
            sum += each.reward(0);
        }
        assert_eq!(held.state(), each.state(), "decision {t}");
        assert!((held.reward(0) - sum).abs() <= 1e-12);
        assert_eq!(r.done(), each.ending().is_some());
        t += 1;
    }
    assert_eq!(held.ending(), each.ending());
    assert!(held.ending().unwrap().steps > 10 * u64::from(k));
    let zero = Decisions {
        steps: 0,
        action: Action::Heading,
    };
    let s = scenario("paper-two-guards");
    let mut config = held.config().clone();
    config.decisions = zero;
    let e = Env::new(s, vec![Controller::Apollonius; 3], config, 0);
    assert!(matches!(e, Err(EnvError::Decisions)));
}

#[test]
fn turns_of_the_optimal_actions_are_optimal_play() {
    let turn = Decisions {
        steps: 1,
        action: Action::Turn,
    };
    let (mut a, mut b) = (invader_env(turn, 9), invader_env(Decisions::default(), 9));
    let (mut ta, mut tb) = ([0.0], [0.0]);
    while a.ending().is_none() {
        a.optimal_actions(&mut ta);
        b.optimal_actions(&mut tb);
        assert!((-1.0..=1.0).contains(&ta[0]));
        a.step(&ta).unwrap();
        b.step(&tb).unwrap();
        for (x, y) in a.state().players.iter().zip(&b.state().players) {
            assert!((x.pos - y.pos).norm() < 1e-9 && (x.heading - y.heading).abs() < 1e-9);
        }
    }
    let (ea, eb) = (a.ending().unwrap(), b.ending().unwrap());
    assert_eq!((ea.outcome, ea.steps), (eb.outcome, eb.steps));
    // A turn past a half is clamped: the heading asked for is at most a half turn away.
    let mut c = invader_env(turn, 9);
    let mut d = invader_env(turn, 9);
    c.step(&[5.0]).unwrap();
    d.step(&[1.0]).unwrap();
    assert_eq!(c.state(), d.state());
}
