//! `territory train`: Algorithm 2 with every FACL slot learning at once.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use proto::TrainSummary;

use super::ScenarioArgs;
use super::controllers::{ControllerArg, PolicyLoader, SlotArg, resolve};
use super::output::{write_json, write_trajectory_csv};
use crate::game::Scenario;
use crate::plots::{CurvePlot, TrajectoryPlot, payoff_curve, trajectories};
use crate::train::{Progress, TrainConfig, TrainResult, summarize};

#[derive(Debug, Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Independent learning trials (run in parallel).
    #[arg(long, default_value_t = 10)]
    pub trials: usize,
    /// Epochs per trial: each a training episode and a test episode.
    #[arg(long, default_value_t = 500)]
    pub epochs: usize,
    /// Seed of the run; trial p uses stream p of it.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Controller of every invader: facl (learns), facl:FILE (learns on from FILE),
    /// frozen:FILE, apollonius, straight.
    #[arg(long, visible_alias = "invaders", default_value = "facl")]
    pub invader: ControllerArg,
    /// Controller of every guard, as for --invader.
    #[arg(long, visible_alias = "guard", default_value = "facl")]
    pub guards: ControllerArg,
    /// Controller of one slot, overriding its role's: `--player 1=apollonius`.
    #[arg(long, value_name = "SLOT=CONTROLLER")]
    pub player: Vec<SlotArg>,
    /// Invaders of the training episodes, in turn (epoch e plays the (e mod n)-th; repeat one to
    /// weight it): learner (the invader slots' own controller, which learns only in its turns),
    /// apollonius, straight. Default: the learner every epoch, as in the paper. Test episodes
    /// always play the learner.
    #[arg(long, value_delimiter = ',', value_name = "OPPONENT,...")]
    pub opponents: Vec<proto::Opponent>,
    /// Where training episodes start: regions (the paper's training regions), arena (across
    /// the whole arena, as `eval --starts-from arena`) or widening (a curriculum: epoch e of E
    /// starts each player the share e / (E - 1) of the way from a region start to an arena
    /// start) or mixed (each episode from the regions or the arena, by a fair coin).
    #[arg(long, default_value = "regions", value_parser = training_start)]
    pub train_starts_from: proto::Start,
    /// A teacher in the training episodes: the initial weight (0 to 1) of the Apollonius
    /// heading blended into every learning player's action, decayed linearly to zero over the
    /// run. Default 0: none, as in the paper.
    #[arg(long, default_value_t = 0.0)]
    pub teacher: f64,
    /// Epochs averaged for the final payoff.
    #[arg(long, default_value_t = 100)]
    pub window: usize,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: TrainArgs) -> Result<()> {
    anyhow::ensure!(
        args.trials > 0 && args.epochs > 0,
        "--trials and --epochs must be at least 1"
    );
    anyhow::ensure!(
        (0.0..=1.0).contains(&args.teacher),
        "--teacher must be a weight from 0 to 1, got {}",
        args.teacher
    );
    let scenario = args.scenario.load()?;
    let choice = resolve(&scenario, &args.guards, &args.invader, &args.player)?;
    let slots = PolicyLoader::default().setups(&scenario, &choice, true)?;
    let cfg = TrainConfig {
        scenario: scenario.clone(),
        slots,
        trials: args.trials,
        epochs: args.epochs,
        seed: args.seed,
        plan: proto::TrainPlan {
            opponents: args.opponents.clone(),
            starts_from: args.train_starts_from,
            teacher: args.teacher,
        },
    };
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    std::fs::create_dir_all(args.out.join("policies"))
        .with_context(|| format!("creating {}", args.out.display()))?;

    let bar = ProgressBar::new((args.trials * args.epochs) as u64);
    bar.set_style(ProgressStyle::with_template(
        "{bar:40} {pos}/{len} epochs {elapsed_precise} eta {eta} {msg}",
    )?);
    bar.enable_steady_tick(Duration::from_millis(200));
    let last = Mutex::new(vec![f64::NAN; args.trials]);
    let on_progress = |p: Progress| {
        bar.inc(1);
        let mut last = last.lock().unwrap_or_else(|e| e.into_inner());
        last[p.trial] = p.payoff;
        let seen: Vec<f64> = last.iter().copied().filter(|v| v.is_finite()).collect();
        if !seen.is_empty() {
            bar.set_message(format!(
                "mean test payoff {:.2}",
                seen.iter().sum::<f64>() / seen.len() as f64
            ));
        }
    };
    let start = Instant::now();
    let cancel = AtomicBool::new(false);
    let result = pool.install(|| crate::train::run(&cfg, &on_progress, &cancel))?;
    let wall = start.elapsed().as_secs_f64();
    bar.finish_and_clear();

    let summary = summarize(cfg.facts(), &result, args.window, wall, threads);
    write_outputs(&args, &scenario, &result, &summary)?;
    print_result(&args, &scenario, &summary, wall, threads)
}

/// `curve.csv`: per epoch, the mean test payoff, its standard error, the optimal payoff and each
/// trial's payoff.
fn curve_csv(result: &TrainResult) -> String {
    let (mean, stderr) = (result.mean_curve(), result.stderr_curve());
    let mut csv = String::from("epoch,mean_payoff,stderr,optimal_payoff");
    for t in 0..result.trials.len() {
        csv.push_str(&format!(",trial_{t}"));
    }
    csv.push('\n');
    for e in 0..mean.len() {
        csv.push_str(&format!(
            "{},{:.6},{:.6},{:.6}",
            e + 1,
            mean[e],
            stderr[e],
            result.optimal.payoff
        ));
        for t in &result.trials {
            csv.push_str(&format!(",{:.6}", t.payoffs[e]));
        }
        csv.push('\n');
    }
    csv
}

/// Everything a run writes under `--out`: the curve, the summary, the scenario, each trial's
/// policies, the two figures and the final trajectory.
fn write_outputs(
    args: &TrainArgs,
    scenario: &Scenario,
    result: &TrainResult,
    summary: &TrainSummary,
) -> Result<()> {
    let (mean, stderr) = (result.mean_curve(), result.stderr_curve());
    std::fs::write(args.out.join("curve.csv"), curve_csv(result))?;
    write_json(&args.out.join("summary.json"), summary)?;
    write_json(&args.out.join("scenario.json"), scenario.spec())?;
    for t in &result.trials {
        let file = t.policy_file(scenario, args.seed, args.epochs, None);
        write_json(
            &args
                .out
                .join("policies")
                .join(format!("trial-{:02}.json", t.trial)),
            &file,
        )?;
    }
    let title = format!(
        "{}: mean test payoff over {} trials",
        scenario.name(),
        args.trials
    );
    payoff_curve(
        &args.out.join("payoff.png"),
        &CurvePlot {
            title: &title,
            mean: &mean,
            stderr: &stderr,
            optimal: Some(result.optimal.payoff),
        },
    )?;
    let first = &result.trials[0];
    let title = format!(
        "{}: trial 0, final epoch, {} at {:.2} (dashed: optimal)",
        scenario.name(),
        first.outcomes.last().map_or("?", |o| o.as_str()),
        first.payoffs.last().copied().unwrap_or(f64::NAN)
    );
    trajectories(
        &args.out.join("trajectories.png"),
        &TrajectoryPlot {
            title: &title,
            scenario: scenario.spec(),
            trajectory: &first.final_trajectory,
            optimal: Some(&result.optimal_trajectory),
        },
    )?;
    write_trajectory_csv(
        &args.out.join("final-trajectory.csv"),
        scenario,
        &first.final_trajectory,
    )?;

    Ok(())
}

fn print_result(
    args: &TrainArgs,
    scenario: &Scenario,
    summary: &TrainSummary,
    wall: f64,
    threads: usize,
) -> Result<()> {
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!(
            "{}: {} trials x {} epochs in {:.2} s on {} threads ({} steps, {:.2} M steps/s)",
            scenario.name(),
            args.trials,
            args.epochs,
            wall,
            threads,
            summary.total_steps,
            summary.total_steps as f64 / wall / 1e6
        );
        println!(
            "final mean payoff (last {} epochs): {:.3} +- {:.3} (standard error); optimal: {:.3}",
            summary.final_window,
            summary.final_mean_payoff,
            summary.final_stderr,
            summary.optimal_payoff
        );
        println!("wrote {}", args.out.display());
    }
    Ok(())
}

/// `--train-starts-from`: a word of [`proto::Start::TRAINING`].
fn training_start(word: &str) -> Result<proto::Start, String> {
    proto::Start::parse_within(word, "training", proto::Start::TRAINING)
}
