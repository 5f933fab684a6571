//! The `territory` command line: scenarios, evaluation, training, benchmarks (and, with the
//! server, `serve`). Shell code: it reads files, prints, and measures wall time.

mod bench;
mod controllers;
mod eval;
pub mod guards;
mod output;
mod panel;
pub mod serve;
mod train;

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use proto::ScenarioSpec;

use crate::game::{BUILTIN, Scenario, builtin};

pub use controllers::ControllerArg;

/// Guarding a territory: simulate, train FACL players, compare with the optimal policy.
#[derive(Debug, Parser)]
#[command(name = "territory", version, about, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
}

impl Cli {
    /// `serve`'s arguments as if given with no flags (environment variables still apply).
    pub fn serve_defaults() -> serve::ServeArgs {
        #[derive(Parser)]
        struct Only {
            #[command(flatten)]
            serve: serve::ServeArgs,
        }
        Only::parse_from(["territory"]).serve
    }
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the game server and the browser client (the default).
    Serve(Box<serve::ServeArgs>),
    /// Run training trials from the store shared with the nodes (serves /health and /metrics
    /// only).
    Worker(serve::WorkerArgs),
    /// Exit 0 if a running server answers its health endpoint (for Docker's HEALTHCHECK).
    Healthcheck(serve::HealthcheckArgs),
    /// List or print the built-in scenarios.
    #[command(subcommand)]
    Scenario(ScenarioCommand),
    /// Play one test episode from the test starts (or N seeded starts) and print JSON.
    Eval(eval::EvalArgs),
    /// A guard set against a panel of invaders (Apollonius, straight, a run's learned ones),
    /// from the test starts and N seeded starts; the smallest ratio to optimal is printed last.
    Panel(panel::PanelArgs),
    /// Run the Train-Test algorithm (Algorithm 2) and write curves, policies and plots.
    Train(train::TrainArgs),
    /// Measure simulation and learning speed.
    Bench(bench::BenchArgs),
    /// The ladder of default guards the server ships: build it from its recipes, check a file.
    #[command(subcommand)]
    Guards(guards::GuardsCommand),
    /// Print the OpenAPI document the server serves at /api/openapi.json.
    Openapi,
}

#[derive(Debug, Subcommand)]
pub enum ScenarioCommand {
    /// The built-in scenarios, one per line (name and description).
    List {
        /// Print a JSON array instead.
        #[arg(long)]
        json: bool,
    },
    /// Print a scenario as JSON, in the format `--scenario FILE.json` accepts.
    Show {
        /// A built-in name or a JSON file.
        scenario: String,
    },
}

/// Where a scenario comes from, shared by every command that plays one.
#[derive(Debug, Clone, Args)]
pub struct ScenarioArgs {
    /// A built-in scenario name (see `territory scenario list`) or a scenario JSON file.
    #[arg(long, short = 's', default_value = "paper-two-guards")]
    pub scenario: String,
    /// Override a scenario field, e.g. `--set facl.beta0=0.1 --set arena_rule=slide`.
    #[arg(long = "set", value_name = "PATH=VALUE")]
    pub overrides: Vec<String>,
}

impl ScenarioArgs {
    pub fn load(&self) -> Result<Scenario> {
        let spec = load_spec(&self.scenario)?;
        Scenario::resolve(
            &proto::api::ScenarioRef::Spec(Box::new(spec)),
            &self.overrides,
        )
        .with_context(|| format!("scenario {}", self.scenario))
    }
}

/// A built-in scenario by name, or a scenario file.
pub fn load_spec(name_or_path: &str) -> Result<ScenarioSpec> {
    if let Some(spec) = builtin(name_or_path) {
        return Ok(spec);
    }
    let path = PathBuf::from(name_or_path);
    if !path.exists() {
        let names: Vec<&str> = BUILTIN.iter().map(|(n, _)| *n).collect();
        bail!(
            "no built-in scenario or file called {name_or_path:?}; built-in: {}",
            names.join(", ")
        );
    }
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    proto::json::from_json_str(&text)
        .with_context(|| format!("{} is not a scenario", path.display()))
}

/// Runs a parsed command line.
pub fn run(command: Command) -> Result<()> {
    match command {
        Command::Scenario(ScenarioCommand::List { json }) => {
            if json {
                let list: Vec<_> = BUILTIN
                    .iter()
                    .map(|(n, d)| serde_json::json!({ "name": n, "description": d }))
                    .collect();
                println!("{}", serde_json::to_string_pretty(&list)?);
            } else {
                let width = BUILTIN.iter().map(|(n, _)| n.len()).max().unwrap_or(0);
                for (n, d) in BUILTIN {
                    println!("{n:width$}  {d}");
                }
            }
            Ok(())
        }
        Command::Scenario(ScenarioCommand::Show { scenario }) => {
            let spec = load_spec(&scenario)?;
            Scenario::new(spec.clone())
                .with_context(|| format!("scenario {scenario} is not valid"))?;
            println!("{}", serde_json::to_string_pretty(&spec)?);
            Ok(())
        }
        Command::Eval(args) => eval::run(args),
        Command::Panel(args) => panel::run(args),
        Command::Train(args) => train::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Guards(cmd) => guards::run(cmd),
        Command::Openapi => {
            println!("{}", crate::http::openapi().to_pretty_json()?);
            Ok(())
        }
        Command::Serve(args) => serve::serve(*args),
        Command::Worker(args) => serve::worker(args),
        Command::Healthcheck(args) => serve::healthcheck(args),
    }
}
