//! `territory eval`: one test episode from the test starts, or (`--starts N`) N seeded starts
//! each beside optimal play, as aggregates.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::ScenarioArgs;
use super::controllers::{ControllerArg, PolicyLoader, SlotArg, resolve};
use super::output::{final_players, write_trajectory_csv};
use crate::facl::Rates;
use crate::game::Game;
use crate::game::Scenario;
use crate::plots::{TrajectoryPlot, trajectories};
use crate::policies::{Controller, Match, Trajectory, optimal_episode};
use crate::train::eval::{draw_starts, evaluate, optimal_results, report};
use crate::train::test_starts;
use proto::Start;

#[derive(Debug, Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Controller of every invader: apollonius, straight, facl:FILE.
    #[arg(long, visible_alias = "invaders", default_value = "apollonius")]
    pub invader: ControllerArg,
    /// Controller of every guard: apollonius, straight, facl:FILE.
    #[arg(long, visible_alias = "guard", default_value = "apollonius")]
    pub guards: ControllerArg,
    /// Controller of one slot, overriding its role's: `--player 1=straight`.
    #[arg(long, value_name = "SLOT=CONTROLLER")]
    pub player: Vec<SlotArg>,
    /// Write the trajectory as CSV (step, t, slot, role, x, y, heading, active).
    #[arg(long, value_name = "FILE.csv")]
    pub trajectory: Option<PathBuf>,
    /// Draw the trajectory (with optimal play dashed) to a PNG or SVG file.
    #[arg(long, value_name = "FILE.png|svg")]
    pub plot: Option<PathBuf>,
    #[command(flatten)]
    pub starts: StartsArgs,
}

/// `--starts N --seed S --starts-from regions|arena`, shared by `eval` and `panel`.
#[derive(Debug, Clone, Args)]
pub struct StartsArgs {
    /// Play N seeded starts (each beside optimal play from the same start) instead of the one
    /// test start, and print their aggregates.
    #[arg(long, value_name = "N")]
    pub starts: Option<usize>,
    /// Seed of the starts: one ChaCha8 stream, start after start.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Where the starts are drawn: regions (each player in its training region) or arena
    /// (invaders far out, guards between the territory and them).
    #[arg(long, default_value = "regions", value_parser = evaluation_start)]
    pub starts_from: Start,
}

/// `--starts-from`: a word of [`Start::EVALUATION`].
fn evaluation_start(word: &str) -> Result<Start, String> {
    Start::parse_within(word, "an evaluation", Start::EVALUATION)
}

/// The controller of every slot, from the role options and `--player`, policies read.
pub fn controllers(
    scenario: &Scenario,
    guards: &ControllerArg,
    invader: &ControllerArg,
    players: &[SlotArg],
) -> Result<Vec<Controller>> {
    let choice = resolve(scenario, guards, invader, players)?;
    Ok(PolicyLoader::default()
        .setups(scenario, &choice, false)?
        .iter()
        .enumerate()
        .map(|(slot, s)| s.controller(scenario, slot))
        .collect())
}

pub fn run(args: EvalArgs) -> Result<()> {
    let scenario = args.scenario.load()?;
    let controllers = controllers(&scenario, &args.guards, &args.invader, &args.player)?;
    if let Some(n) = args.starts.starts {
        anyhow::ensure!(
            args.trajectory.is_none() && args.plot.is_none(),
            "--trajectory and --plot record the one test episode; not with --starts"
        );
        let (from, seed) = (args.starts.starts_from, args.starts.seed);
        let starts = draw_starts(&scenario, from, n, seed);
        let optimal = optimal_results(&scenario, &starts);
        let results = evaluate(&scenario, &controllers, &starts, &optimal);
        let report = report(&scenario, from, seed, &results);
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    let labels: Vec<_> = controllers.iter().map(|c| c.label()).collect();
    let game = Game::new(scenario.clone());
    let mut m = Match::new(game.clone(), controllers);
    let mut trace = Trajectory::new(m.game());
    let rates = Rates::for_epoch(&scenario, 0);
    // Test episodes do not explore, so the generator is never drawn from.
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let summary = m.run(&rates, false, &mut rng, Some(&mut trace));
    let mut optimal_trace = Trajectory::new(&game);
    let optimal = optimal_episode(&game, &test_starts(&scenario), Some(&mut optimal_trace));
    if let Some(path) = &args.trajectory {
        write_trajectory_csv(path, &scenario, &trace)?;
    }
    if let Some(path) = &args.plot {
        let title = format!(
            "{}: {} at payoff {:.2} (optimal {:.2})",
            scenario.name(),
            summary.outcome.as_str(),
            summary.payoff,
            optimal.payoff
        );
        trajectories(
            path,
            &TrajectoryPlot {
                title: &title,
                scenario: scenario.spec(),
                trajectory: &trace,
                optimal: Some(&optimal_trace),
            },
        )?;
    }
    let result = proto::EpisodeResult {
        scenario: scenario.name().to_owned(),
        outcome: summary.outcome,
        payoff: summary.payoff,
        time: summary.time,
        steps: summary.steps,
        optimal_payoff: optimal.payoff,
        gap_to_optimal: summary.payoff - optimal.payoff,
        players: final_players(m.game(), &labels),
    };
    println!("{}", serde_json::to_string(&result)?);
    Ok(())
}
