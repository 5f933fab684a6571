//! The default guards' ladder: a few guard pairs of one scenario from easy to the strongest,
//! each trained by its recipe (a training run, then the trial whose pair holds best on a
//! choosing panel) and measured on the panel a person reads (Apollonius and straight invaders,
//! from the test start, the training regions and across the arena). Same recipe, same pair, bit
//! for bit: training draws from seeded ChaCha8 whatever the thread count, and the panels are
//! seeded too. Pure: the shell writes the file (`territory guards build`) and ships it.

use std::sync::atomic::AtomicBool;

use proto::api::{Controller as ProtoController, GuardsPanel, ScenarioRef};
use proto::ladder::{LadderLevel, LevelRecipe};
use proto::{Opponent, PanelReport, PolicyFile, Role, Start, TrainPlan};

use super::eval::{PanelInvader, PanelStarts, panel};
use super::{Cancelled, Progress, SlotMismatch, SlotSetup, TrainConfig};
use crate::game::{ResolveError, Scenario};
use crate::policies::Controller;

/// The scenario the shipped ladder plays.
pub const LADDER_SCENARIO: &str = "paper-two-guards";

/// The starts of the panel a level is recorded with, and their seed.
pub const PANEL_STARTS: usize = 100;
pub const PANEL_SEED: u64 = 1;

/// The slow decay of the learning rates (four times slower than the paper's): the setting of
/// every learned level but the paper's.
const SLOW: [&str; 3] = [
    "facl.alpha_decay=0.99975",
    "facl.beta_decay=0.9985",
    "facl.sigma_decay=0.9985",
];

/// One level's name, its few words and its recipe.
#[derive(Debug, Clone, PartialEq)]
pub struct LevelSpec {
    pub name: &'static str,
    pub title: &'static str,
    pub recipe: LevelRecipe,
}

fn recipe(
    overrides: &[&str],
    trials: usize,
    epochs: usize,
    seed: u64,
    plan: TrainPlan,
) -> LevelRecipe {
    LevelRecipe {
        overrides: overrides.iter().map(|&s| s.to_owned()).collect(),
        trials,
        epochs,
        seed,
        plan,
        choose_seed: 2,
    }
}

/// The ladder's levels, the strongest first (the order `GET /api/policies/default` and the
/// lobby show them in).
pub fn ladder_specs() -> Vec<LevelSpec> {
    let slow_frame: Vec<&str> = SLOW
        .iter()
        .copied()
        .chain(["facl.frame=territory"])
        .collect();
    let teacher = |starts_from| TrainPlan {
        opponents: vec![],
        starts_from,
        teacher: 0.5,
    };
    vec![
        LevelSpec {
            name: "strongest",
            title: "territory frame with the fellow guard, Apollonius teacher, region and arena starts mixed, 4 x 8000 epochs",
            recipe: recipe(
                &[
                    "facl.alpha_decay=0.9999375",
                    "facl.beta_decay=0.999625",
                    "facl.sigma_decay=0.999625",
                    "facl.frame=territory",
                    "facl.frame_mates=true",
                ],
                4,
                8000,
                1,
                teacher(Start::Mixed),
            ),
        },
        LevelSpec {
            name: "hard",
            title: "territory frame, Apollonius teacher, arena starts, 4 x 2000 epochs",
            recipe: recipe(&slow_frame, 4, 2000, 2017, teacher(Start::Arena)),
        },
        LevelSpec {
            name: "medium",
            title: "territory frame, Apollonius teacher, region starts, 4 x 2000 epochs",
            recipe: recipe(&slow_frame, 4, 2000, 1, teacher(Start::Regions)),
        },
        LevelSpec {
            name: "easy",
            title: "the paper's setting: world frame, region starts, 4 x 400 epochs",
            recipe: recipe(&[], 4, 400, 1, TrainPlan::default()),
        },
    ]
}

/// Why a level could not be made.
#[derive(Debug, thiserror::Error)]
pub enum LadderError {
    #[error(transparent)]
    Scenario(#[from] ResolveError),
    #[error(transparent)]
    Cancelled(#[from] Cancelled),
    #[error("no trial of level {0} learned a guard pair")]
    NoPair(String),
    #[error(transparent)]
    Mismatch(#[from] SlotMismatch),
}

/// The scenario a recipe trains in (the ladder's, with its edits).
pub fn recipe_scenario(recipe: &LevelRecipe) -> Result<Scenario, ResolveError> {
    Scenario::resolve(
        &ScenarioRef::Name(LADDER_SCENARIO.into()),
        &recipe.overrides,
    )
}

/// Trains `spec` (its trials in parallel on the current rayon pool), chooses the trial whose
/// pair holds best on the choosing panel (the smallest of its seeded ratios, largest; ties: the
/// lower trial) and records that pair with the panel of [`PANEL_SEED`].
pub fn build_level(
    spec: &LevelSpec,
    progress: &(dyn Fn(Progress) + Sync),
    cancel: &AtomicBool,
) -> Result<LadderLevel, LadderError> {
    let r = &spec.recipe;
    let scenario = recipe_scenario(r)?;
    let learner = ProtoController::Facl {
        policy: None,
        learn: None,
    };
    let slots = (0..scenario.players().len())
        .map(|slot| SlotSetup::from_proto(&scenario, slot, &learner, None))
        .collect::<Result<Vec<_>, _>>()
        .expect("a learner fits every slot");
    let cfg = TrainConfig {
        scenario: scenario.clone(),
        slots,
        trials: r.trials,
        epochs: r.epochs,
        seed: r.seed,
        plan: r.plan.clone(),
    };
    let result = super::run(&cfg, progress, cancel)?;
    let mut best: Option<(f64, usize, PolicyFile)> = None;
    for t in &result.trials {
        let file = t.policy_file(&scenario, r.seed, r.epochs, Some(Role::Guard));
        let chosen_by = starts_robustness(&measure(&scenario, &file, r.choose_seed)?);
        if best.as_ref().is_none_or(|(b, _, _)| chosen_by > *b) {
            best = Some((chosen_by, t.trial, file));
        }
    }
    let (_, trial, policies) = best.ok_or_else(|| LadderError::NoPair(spec.name.into()))?;
    Ok(LadderLevel {
        name: spec.name.into(),
        title: spec.title.into(),
        recipe: r.clone(),
        trial,
        panel: measure(&scenario, &policies, PANEL_SEED)?,
        policies,
    })
}

/// The guards of `file`, frozen, in their slots (Apollonius in a slot it has no policy for),
/// against the panel of [`PANEL_STARTS`] starts of `seed`; an error when a policy does not fit
/// its slot.
pub fn measure(
    scenario: &Scenario,
    file: &PolicyFile,
    seed: u64,
) -> Result<GuardsPanel, SlotMismatch> {
    let frozen = ProtoController::Facl {
        policy: Some("ladder".into()),
        learn: Some(false),
    };
    let guards = (0..scenario.players().len())
        .map(|slot| match file.players.iter().find(|p| p.slot == slot) {
            Some(p) => SlotSetup::from_proto(scenario, slot, &frozen, Some(p))
                .map(|s| s.into_controller(scenario, slot)),
            None => Ok(Controller::Apollonius),
        })
        .collect::<Result<Vec<Controller>, _>>()?;
    Ok(pair_panel(scenario, &guards, PANEL_STARTS, seed))
}

/// `guards` (one controller per slot; the invaders' ignored) against the Apollonius and the
/// straight invader, over `n` starts of `seed` from the training regions and across the arena.
pub fn pair_panel(scenario: &Scenario, guards: &[Controller], n: usize, seed: u64) -> GuardsPanel {
    let players = scenario.players().len();
    let invaders = [
        PanelInvader {
            name: Opponent::Apollonius.as_str().into(),
            controllers: vec![Controller::Apollonius; players],
        },
        PanelInvader {
            name: Opponent::Straight.as_str().into(),
            controllers: vec![Controller::Straight; players],
        },
    ];
    let from = |from| PanelStarts { from, n, seed };
    let regions = panel(scenario, guards, &invaders, from(Start::Regions));
    let arena = panel(scenario, guards, &invaders, from(Start::Arena));
    guards_panel(&regions, &arena, n, seed)
}

/// The figures a pair is recorded with, from its panels over the regions' starts and the
/// arena's.
pub fn guards_panel(
    regions: &PanelReport,
    arena: &PanelReport,
    n: usize,
    seed: u64,
) -> GuardsPanel {
    let row = |r: &PanelReport, invader: Opponent| {
        r.rows
            .iter()
            .find(|row| row.invader == invader.as_str())
            .and_then(|row| row.starts.clone())
    };
    let ratio = |r: &PanelReport, invader| row(r, invader).and_then(|s| s.ratio);
    let test = |invader: Opponent| {
        regions
            .rows
            .iter()
            .find(|r| r.invader == invader.as_str())
            .and_then(|r| r.test_ratio)
    };
    GuardsPanel {
        starts: n,
        seed,
        test_vs_optimal: test(Opponent::Apollonius),
        vs_optimal: ratio(regions, Opponent::Apollonius),
        test_vs_straight: test(Opponent::Straight),
        vs_straight: ratio(regions, Opponent::Straight),
        robustness: regions.robustness,
        arena_vs_optimal: ratio(arena, Opponent::Apollonius),
        arena_vs_straight: ratio(arena, Opponent::Straight),
        worst_tenth_vs_optimal: row(regions, Opponent::Apollonius).and_then(|s| s.worst_tenth),
        arena_worst_tenth_vs_optimal: row(arena, Opponent::Apollonius).and_then(|s| s.worst_tenth),
    }
}

/// The smallest of a pair's ratios to optimal over the seeded starts, from the training
/// regions and across the arena, against either invader (the test start left out): what a
/// pair is chosen by, since a person may start anywhere.
pub fn starts_robustness(p: &GuardsPanel) -> f64 {
    [
        p.vs_optimal,
        p.vs_straight,
        p.arena_vs_optimal,
        p.arena_vs_straight,
    ]
    .into_iter()
    .flatten()
    .reduce(f64::min)
    .unwrap_or(f64::MIN)
}
