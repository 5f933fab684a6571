//! `territory eval`: one test episode from the test starts.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::ScenarioArgs;
use super::controllers::{ControllerArg, PolicyLoader, SlotArg, resolve};
use super::output::{FinalPlayer, final_players, write_trajectory_csv};
use crate::facl::Rates;
use crate::game::Game;
use crate::plots::{TrajectoryPlot, trajectories};
use crate::policies::{Controller, Match, Trajectory, optimal_episode};
use crate::train::test_starts;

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
}

#[derive(Debug, Serialize)]
struct EvalResult {
    scenario: String,
    outcome: &'static str,
    payoff: f64,
    time: f64,
    steps: u64,
    /// The payoff when every slot plays optimally from the same starts.
    optimal_payoff: f64,
    /// payoff - optimal_payoff: positive is good for the guards.
    gap_to_optimal: f64,
    players: Vec<FinalPlayer>,
}

pub fn run(args: EvalArgs) -> Result<()> {
    let scenario = args.scenario.load()?;
    let choice = resolve(&scenario, &args.guards, &args.invader, &args.player)?;
    let controllers: Vec<Controller> = PolicyLoader::default()
        .setups(&scenario, &choice, false)?
        .iter()
        .enumerate()
        .map(|(slot, s)| s.controller(&scenario, slot))
        .collect();
    let labels: Vec<String> = controllers.iter().map(|c| c.label().to_owned()).collect();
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
    let result = EvalResult {
        scenario: scenario.name().to_owned(),
        outcome: summary.outcome.as_str(),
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
