//! `territory panel`: a guard set against a panel of invaders (Apollonius, straight, the learned
//! invaders of a training run), from the test starts and from N seeded starts.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use proto::{PanelReport, PanelRow};

use super::ScenarioArgs;
use super::controllers::{ControllerArg, SlotArg};
use super::eval::{StartsArgs, controllers};
use crate::game::Scenario;
use crate::policies::Controller;
use crate::train::eval::{PanelInvader, PanelStarts, panel};

#[derive(Debug, Args)]
pub struct PanelArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Controller of every guard: apollonius, straight, frozen:FILE.
    #[arg(long, visible_alias = "guard", default_value = "apollonius")]
    pub guards: ControllerArg,
    /// Controller of one guard slot, overriding --guards: `--player 0=frozen:a.json`.
    #[arg(long, value_name = "SLOT=CONTROLLER")]
    pub player: Vec<SlotArg>,
    /// Add the learned invaders of a `territory train` output directory (its
    /// `policies/trial-*.json`) to the panel.
    #[arg(long, value_name = "RUN_DIR")]
    pub invaders_from: Option<PathBuf>,
    /// Add an invader to the panel (every invader slot): frozen:FILE, straight, ...
    #[arg(long, value_name = "CONTROLLER")]
    pub invader: Vec<ControllerArg>,
    #[command(flatten)]
    pub starts: StartsArgs,
    /// Print the report as one JSON line instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Starts played by default besides the test start.
const DEFAULT_STARTS: usize = 100;

pub fn run(args: PanelArgs) -> Result<()> {
    let scenario = args.scenario.load()?;
    for p in &args.player {
        let role = scenario.players().get(p.slot).map(|s| s.role);
        anyhow::ensure!(
            role != Some(proto::Role::Invader),
            "--player {}: slot {} is an invader's; the panel supplies the invaders",
            p.slot,
            p.slot
        );
    }
    let guards = controllers(
        &scenario,
        &args.guards,
        &"apollonius".parse().expect("a controller"),
        &args.player,
    )?;
    let mut invaders = vec![
        invader(&scenario, "apollonius", &ControllerArg::Apollonius)?,
        invader(&scenario, "straight", &ControllerArg::Straight)?,
    ];
    for c in &args.invader {
        invaders.push(invader(&scenario, &text(c), c)?);
    }
    if let Some(dir) = &args.invaders_from {
        for file in trial_files(dir)? {
            let name = file
                .file_stem()
                .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
            let c: ControllerArg = format!("frozen:{}", file.display())
                .parse()
                .map_err(anyhow::Error::msg)?;
            invaders.push(invader(&scenario, &name, &c)?);
        }
    }
    let starts = PanelStarts {
        from: args.starts.starts_from,
        n: args.starts.starts.unwrap_or(DEFAULT_STARTS),
        seed: args.starts.seed,
    };
    let mut report = panel(&scenario, &guards, &invaders, starts);
    report.guards = guard_names(&scenario, &args);
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", table(&report, starts));
    }
    Ok(())
}

/// One panel entry: `c` in every invader slot.
fn invader(scenario: &Scenario, name: &str, c: &ControllerArg) -> Result<PanelInvader> {
    let controllers: Vec<Controller> = controllers(scenario, &ControllerArg::Apollonius, c, &[])
        .with_context(|| format!("invader {name}"))?;
    Ok(PanelInvader {
        name: name.to_owned(),
        controllers,
    })
}

/// The policy files of a training run, in trial order.
fn trial_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let policies = dir.join("policies");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&policies)
        .with_context(|| {
            format!(
                "reading {} (a `territory train --out` directory?)",
                policies.display()
            )
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("trial-") && n.ends_with(".json"))
        })
        .collect();
    files.sort();
    anyhow::ensure!(
        !files.is_empty(),
        "{} holds no trial-*.json",
        policies.display()
    );
    Ok(files)
}

/// A controller in its command-line text form.
fn text(c: &ControllerArg) -> String {
    match (c, c.policy()) {
        (ControllerArg::Facl { .. }, Some(p)) if c.learns() => format!("facl:{p}"),
        (ControllerArg::Facl { .. }, Some(p)) => format!("frozen:{p}"),
        _ => c.label().as_str().to_owned(),
    }
}

/// Who plays each guard slot, as given on the command line.
fn guard_names(scenario: &Scenario, args: &PanelArgs) -> Vec<String> {
    scenario
        .guards()
        .iter()
        .map(|&slot| {
            let c = args
                .player
                .iter()
                .rev()
                .find(|p| p.slot == slot)
                .map_or(&args.guards, |p| &p.controller);
            format!("{slot}={}", text(c))
        })
        .collect()
}

fn fmt(x: Option<f64>) -> String {
    x.map_or_else(|| "-".to_owned(), |v| format!("{v:.3}"))
}

/// The panel as a table: one row per invader, the robustness last.
fn table(r: &PanelReport, starts: PanelStarts) -> String {
    let width = r
        .rows
        .iter()
        .map(|row| row.invader.len())
        .max()
        .unwrap_or(7)
        .max(7);
    let mut out = format!(
        "{}: guards {}; {} starts from {} (seed {})\n",
        r.scenario,
        r.guards.join(" "),
        starts.n,
        starts.from.as_str(),
        starts.seed
    );
    out.push_str(&format!(
        "{:width$}  {:>8} {:>8} {:>7} {:>9}  |  {:>8} {:>8} {:>7} {:>11}  {:>13}  {:>11}\n",
        "invader",
        "test",
        "optimal",
        "ratio",
        "outcome",
        "mean",
        "optimal",
        "ratio",
        "worst tenth",
        "capt/reach/to",
        "unstoppable"
    ));
    for row in &r.rows {
        out.push_str(&row_line(row, width));
    }
    out.push_str(&format!(
        "robustness (smallest ratio): {}\n",
        fmt(r.robustness)
    ));
    out
}

fn row_line(row: &PanelRow, width: usize) -> String {
    let t = &row.test;
    let mut line = format!(
        "{:width$}  {:>8.3} {:>8.3} {:>7} {:>9}  |",
        row.invader,
        t.payoff,
        t.optimal_payoff,
        fmt(row.test_ratio),
        t.outcome.as_str()
    );
    if let Some(s) = &row.starts {
        let o = s.outcomes;
        let counts = format!("{}/{}/{}", o.captured, o.reached, o.timeout + o.mixed);
        line.push_str(&format!(
            "  {:>8} {:>8} {:>7} {:>11}  {:>13}  {:>11}",
            fmt(s.mean_payoff),
            fmt(s.mean_optimal_payoff),
            fmt(s.ratio),
            fmt(s.worst_tenth),
            counts,
            s.unstoppable.n
        ));
    }
    line.push('\n');
    line
}
