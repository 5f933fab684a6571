//! `territory bench`: game steps per second with every player learning, the wall time of the
//! paper's full reproduction, and how the cost per step grows with the number of players.
//!
//! A game step is one dt of the whole game: every player chooses, moves and (when learning)
//! updates. Steps of training and test episodes both count, as in `summary.json`.

use std::f64::consts::PI;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::Result;
use clap::Args;
use proto::bench::{Figures, Reproduction, Scaling};
use proto::{PlayerSpec, Pose, RegionSpec, Role, ScenarioSpec};

use crate::game::{Scenario, builtin};
use crate::train::{SlotSetup, TrainConfig, run_trial};

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Epochs of the single-core measurement.
    #[arg(long, default_value_t = 300)]
    pub epochs: usize,
    /// Repetitions of the single-core measurement (the median is reported).
    #[arg(long, default_value_t = 5)]
    pub repeat: usize,
    /// Epochs per configuration of the scaling table.
    #[arg(long, default_value_t = 40)]
    pub scaling_epochs: usize,
    /// Skip the full 10 x 500 reproduction.
    #[arg(long)]
    pub quick: bool,
    /// Print the figures as JSON.
    #[arg(long)]
    pub json: bool,
}

fn learning(scenario: &Scenario, trials: usize, epochs: usize, seed: u64) -> TrainConfig {
    let slots = vec![SlotSetup::Learn { init: None }; scenario.players().len()];
    TrainConfig {
        scenario: scenario.clone(),
        slots,
        trials,
        epochs,
        seed,
        plan: Default::default(),
    }
}

/// Steps per second of one trial on the calling thread.
fn one_trial(cfg: &TrainConfig) -> (u64, f64) {
    let cancel = AtomicBool::new(false);
    let start = Instant::now();
    let r = run_trial(cfg, 0, &|_| {}, &cancel).expect("not cancelled");
    (r.steps, start.elapsed().as_secs_f64())
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

/// The paper's arena with `guards` guards on a ring around the territory and `invaders`
/// invaders along the top edge.
fn crowd(guards: usize, invaders: usize) -> Result<Scenario> {
    let mut spec: ScenarioSpec = builtin("paper-two-guards").expect("built in");
    spec.players.clear();
    for k in 0..guards {
        let a = 2.0 * PI * k as f64 / guards as f64;
        let (x, y) = (15.0 + 9.0 * a.cos(), 14.0 + 9.0 * a.sin());
        spec.players.push(player(Role::Guard, 1.0, x, y));
    }
    for k in 0..invaders {
        let x = 3.0 + 24.0 * (k as f64 + 0.5) / invaders as f64;
        spec.players.push(player(Role::Invader, 1.3, x, 28.0));
    }
    Ok(Scenario::new(spec)?)
}

fn player(role: Role, speed: f64, x: f64, y: f64) -> PlayerSpec {
    let r = |v: f64| [(v - 2.5).max(0.0), (v + 2.5).min(30.0)];
    PlayerSpec {
        role,
        speed,
        start: Pose { x, y, heading: 0.0 },
        training_region: RegionSpec {
            x: r(x),
            y: r(y),
            heading: [-PI, PI],
        },
    }
}

pub fn run(args: BenchArgs) -> Result<()> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let paper = Scenario::new(builtin("paper-two-guards").expect("built in"))?;
    let say = |s: String| {
        if !args.json {
            println!("{s}");
        }
    };
    let single = single_core(&args, &paper, &say);
    let reproduction = (!args.quick).then(|| reproduction(&paper, threads, &say));
    let scaling = scaling(&args, &say)?;
    if args.json {
        let f = Figures {
            threads,
            single_core_steps_per_second: single,
            reproduction,
            scaling,
        };
        println!("{}", serde_json::to_string(&f)?);
    }
    Ok(())
}

/// The median of `--repeat` single-thread trials' steps per second, every player learning.
fn single_core(args: &BenchArgs, paper: &Scenario, say: &dyn Fn(String)) -> f64 {
    say(format!(
        "paper-two-guards, all three players learning, {} epochs on one thread:",
        args.epochs
    ));
    let mut rates = Vec::new();
    for k in 0..args.repeat.max(1) {
        let (steps, secs) = one_trial(&learning(paper, 1, args.epochs, 1 + k as u64));
        rates.push(steps as f64 / secs);
        say(format!(
            "  run {}: {steps} steps in {secs:.3} s = {:.2} M steps/s",
            k + 1,
            steps as f64 / secs / 1e6
        ));
    }
    let single = median(rates);
    say(format!(
        "  median: {:.2} M game steps/s per core",
        single / 1e6
    ));
    single
}

/// The paper's full reproduction, 10 trials of 500 epochs on every thread, timed.
fn reproduction(paper: &Scenario, threads: usize, say: &dyn Fn(String)) -> Reproduction {
    let cfg = learning(paper, 10, 500, 1);
    let cancel = AtomicBool::new(false);
    let start = Instant::now();
    let r = crate::train::run(&cfg, &|_| {}, &cancel).expect("not cancelled");
    let wall = start.elapsed().as_secs_f64();
    let steps = r.steps();
    let rep = Reproduction {
        wall_seconds: wall,
        steps,
        steps_per_second: steps as f64 / wall,
        steps_per_second_per_core: steps as f64 / wall / threads as f64,
    };
    say(format!(
        "full reproduction, 10 trials x 500 epochs on {threads} threads: {wall:.2} s, {steps} steps, {:.2} M steps/s ({:.2} M per core)",
        rep.steps_per_second / 1e6,
        rep.steps_per_second_per_core / 1e6
    ));
    rep
}

/// The cost per step from one to eight guards against one invader, then two guards against
/// two to four invaders.
fn scaling(args: &BenchArgs, say: &dyn Fn(String)) -> Result<Vec<Scaling>> {
    say(format!(
        "cost per game step, every player learning, {} epochs on one thread:",
        args.scaling_epochs
    ));
    say("  guards invaders   ns/step   M steps/s".to_owned());
    let mut scaling = Vec::new();
    let configs: Vec<(usize, usize)> = (1..=8)
        .map(|g| (g, 1))
        .chain((2..=4).map(|i| (2, i)))
        .collect();
    for (g, i) in configs {
        let s = crowd(g, i)?;
        let (steps, secs) = one_trial(&learning(&s, 1, args.scaling_epochs, 7));
        let row = Scaling {
            guards: g,
            invaders: i,
            ns_per_step: secs * 1e9 / steps as f64,
            steps_per_second: steps as f64 / secs,
        };
        say(format!(
            "  {g:6} {i:8} {:9.0} {:11.2}",
            row.ns_per_step,
            row.steps_per_second / 1e6
        ));
        scaling.push(row);
    }
    Ok(scaling)
}
