//! `territory guards`: the ladder of default guards shipped in `assets/guards/`. `build` trains
//! it from the recipes compiled into this binary (bit for bit what was shipped, on any number of
//! threads); `check` compares a ladder file with them and recomputes every level's panel.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use indicatif::{ProgressBar, ProgressStyle};
use proto::ladder::{GuardLadder, LADDER_FORMAT, LADDER_VERSION, MadeBy};

use crate::train::ladder::{
    LADDER_SCENARIO, LevelSpec, PANEL_SEED, build_level, ladder_specs, measure, recipe_scenario,
};

/// Where the ladder ships.
pub const SHIPPED_PATH: &str = "assets/guards/paper-two-guards.json";

#[derive(Debug, Subcommand)]
pub enum GuardsCommand {
    /// Train every level of the ladder from its recipe and write the ladder file.
    Build {
        /// The file to write.
        #[arg(long, default_value = SHIPPED_PATH)]
        out: PathBuf,
        /// Only these levels (by name; the file then holds only them).
        #[arg(long, value_delimiter = ',')]
        levels: Vec<String>,
        /// Worker threads (the trials of a level run in parallel); the result is the same.
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Check a ladder file: each level's recipe is this binary's, and its panel, recomputed
    /// from its policies, is the one recorded.
    Check {
        #[arg(default_value = SHIPPED_PATH)]
        file: PathBuf,
    },
    /// Print the recipes of this binary's ladder as JSON.
    Recipes,
}

pub fn run(cmd: GuardsCommand) -> Result<()> {
    match cmd {
        GuardsCommand::Build {
            out,
            levels,
            threads,
        } => build(&out, &levels, threads),
        GuardsCommand::Check { file } => check(&file),
        GuardsCommand::Recipes => {
            let recipes: Vec<_> = ladder_specs()
                .into_iter()
                .map(|s| serde_json::json!({"name": s.name, "title": s.title, "recipe": s.recipe}))
                .collect();
            println!("{}", serde_json::to_string_pretty(&recipes)?);
            Ok(())
        }
    }
}

/// The binary's name and version, as a ladder records it.
pub fn binary() -> String {
    format!("territory {}", env!("CARGO_PKG_VERSION"))
}

fn build(out: &std::path::Path, only: &[String], threads: Option<usize>) -> Result<()> {
    let specs: Vec<LevelSpec> = ladder_specs()
        .into_iter()
        .filter(|s| only.is_empty() || only.iter().any(|n| n == s.name))
        .collect();
    if let Some(unknown) = only.iter().find(|n| !specs.iter().any(|s| s.name == *n)) {
        let names: Vec<&str> = ladder_specs().iter().map(|s| s.name).collect();
        bail!("no level {unknown:?}: the ladder has {}", names.join(", "));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.unwrap_or(0))
        .build()?;
    let mut levels = Vec::new();
    for spec in &specs {
        let r = &spec.recipe;
        let bar = ProgressBar::new((r.trials * r.epochs) as u64);
        bar.set_style(ProgressStyle::with_template(
            "{msg:10} {bar:40} {pos}/{len} epochs {elapsed_precise} eta {eta}",
        )?);
        bar.set_message(spec.name);
        bar.enable_steady_tick(Duration::from_millis(200));
        let start = Instant::now();
        let cancel = AtomicBool::new(false);
        let level = pool.install(|| build_level(spec, &|_| bar.inc(1), &cancel))?;
        bar.finish_and_clear();
        let p = &level.panel;
        eprintln!(
            "{:10} trial {} in {:.0} s: Apollonius {} test, {} regions, {} arena (worst tenth {}); straight {} test, {} regions, {} arena",
            level.name,
            level.trial,
            start.elapsed().as_secs_f64(),
            fig(p.test_vs_optimal),
            fig(p.vs_optimal),
            fig(p.arena_vs_optimal),
            fig(p.arena_worst_tenth_vs_optimal),
            fig(p.test_vs_straight),
            fig(p.vs_straight),
            fig(p.arena_vs_straight),
        );
        levels.push(level);
    }
    let ladder = GuardLadder {
        format: LADDER_FORMAT.into(),
        version: LADDER_VERSION,
        scenario: LADDER_SCENARIO.into(),
        made_by: MadeBy {
            binary: binary(),
            command: "territory guards build".into(),
        },
        levels,
    };
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    // One line: the weights are most of it, and pretty JSON would double its size for no reader.
    let text = serde_json::to_string(&ladder)? + "\n";
    std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))
}

fn fig(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.2}"))
}

fn check(file: &std::path::Path) -> Result<()> {
    let text =
        std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let ladder = crate::jobs::shipped::parse(&text)?;
    let problems = problems(&ladder);
    for p in &problems {
        eprintln!("{}: {p}", file.display());
    }
    if !problems.is_empty() {
        bail!("{} does not match this binary's ladder", file.display());
    }
    println!(
        "{}: {} levels, made by {}: recipes and panels as recorded",
        file.display(),
        ladder.levels.len(),
        ladder.made_by.binary
    );
    Ok(())
}

/// What in `ladder` differs from this binary's: its maker, its levels' names and recipes, and
/// each level's panel recomputed from its policies.
pub fn problems(ladder: &GuardLadder) -> Vec<String> {
    let mut out = Vec::new();
    if ladder.made_by.binary != binary() {
        out.push(format!(
            "made by {}, this is {}",
            ladder.made_by.binary,
            binary()
        ));
    }
    let specs = ladder_specs();
    let names = |it: &mut dyn Iterator<Item = String>| it.collect::<Vec<_>>().join(", ");
    let (have, want) = (
        names(&mut ladder.levels.iter().map(|l| l.name.clone())),
        names(&mut specs.iter().map(|s| s.name.to_owned())),
    );
    if have != want {
        out.push(format!("levels {have}, this binary's are {want}"));
    }
    for level in &ladder.levels {
        let Some(spec) = specs.iter().find(|s| s.name == level.name) else {
            continue;
        };
        if level.recipe != spec.recipe || level.title != spec.title {
            out.push(format!(
                "level {}: another recipe than this binary's",
                level.name
            ));
            continue;
        }
        let recomputed = recipe_scenario(&level.recipe)
            .map_err(|e| e.to_string())
            .and_then(|s| measure(&s, &level.policies, PANEL_SEED).map_err(|e| e.to_string()));
        if recomputed.as_ref() != Ok(&level.panel) {
            out.push(format!(
                "level {}: the panel recomputed is {recomputed:?}, recorded {:?}",
                level.name, level.panel
            ));
        }
    }
    out
}
