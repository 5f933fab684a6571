//! The shipped ladder of default guards (`assets/guards/paper-two-guards.json`, made by
//! `territory guards build`): compiled into the binary, so that a fresh server serves learned
//! guards at once. Installing it stores each level's policies under ids derived from their
//! content (every node of a cluster writes the same rows, and a second install changes
//! nothing) and makes the ladder `GET /api/policies/default`.

use std::sync::OnceLock;

use anyhow::Context;
use proto::api::{DefaultGuards, GuardLevel, PolicyInfo, PolicySource};
use proto::ladder::{GuardLadder, LADDER_FORMAT, LADDER_VERSION};
use proto::{PlayerPolicy, PolicyFile};
use sha2::{Digest, Sha256};

use crate::ids::now_ms;
use crate::storage::Store;

/// The ladder as shipped, JSON.
pub const SHIPPED_JSON: &str = include_str!("../../../assets/guards/paper-two-guards.json");

/// A ladder and the default guards it makes (their ids worked out once).
#[derive(Debug)]
pub struct Shipped {
    pub ladder: GuardLadder,
    pub defaults: DefaultGuards,
}

/// The shipped ladder, parsed and checked once.
pub fn shipped() -> anyhow::Result<&'static Shipped> {
    static LADDER: OnceLock<Result<Shipped, String>> = OnceLock::new();
    LADDER
        .get_or_init(|| {
            let ladder = parse(SHIPPED_JSON).map_err(|e| format!("{e:#}"))?;
            let defaults = defaults(&ladder);
            Ok(Shipped { ladder, defaults })
        })
        .as_ref()
        .map_err(|e| anyhow::anyhow!("the shipped guard ladder: {e}"))
}

/// A ladder file, checked: its format and version, and each level's policies against the
/// scenario its recipe trains in.
pub fn parse(text: &str) -> anyhow::Result<GuardLadder> {
    let ladder: GuardLadder = serde_json::from_str(text).context("not a guard ladder")?;
    anyhow::ensure!(
        ladder.format == LADDER_FORMAT && ladder.version == LADDER_VERSION,
        "format {} version {}, not {LADDER_FORMAT} version {LADDER_VERSION}",
        ladder.format,
        ladder.version
    );
    anyhow::ensure!(!ladder.levels.is_empty(), "no level");
    for level in &ladder.levels {
        let scenario = crate::train::ladder::recipe_scenario(&level.recipe)?;
        for p in &level.policies.players {
            crate::facl::FaclPolicy::from_proto(&scenario, p.slot, p)
                .map_err(|e| anyhow::anyhow!("level {}: {e}", level.name))?;
        }
    }
    Ok(ladder)
}

/// The id a shipped policy is stored under: its level, its slot and the start of the hash of
/// its file (another ladder, other ids).
fn policy_id(level: &str, file: &PolicyFile, p: &PlayerPolicy) -> String {
    let text = serde_json::to_string(file).expect("a policy file serializes");
    let hash = Sha256::digest(text.as_bytes());
    let hex: String = hash[..6].iter().map(|b| format!("{b:02x}")).collect();
    format!("p-{level}-{}-{hex}", p.slot)
}

/// The default guards the ladder makes: its levels, the strongest first and its pair as the
/// older clients' `policies` and `panel`.
pub fn defaults(ladder: &GuardLadder) -> DefaultGuards {
    let levels: Vec<GuardLevel> = ladder
        .levels
        .iter()
        .enumerate()
        .map(|(k, level)| GuardLevel {
            name: level.name.clone(),
            title: level.title.clone(),
            strongest: k == 0,
            policies: (level.policies.players.iter())
                .map(|p| policy_id(&level.name, &level.policies, p))
                .collect(),
            source: PolicySource::Shipped,
            panel: Some(level.panel.clone()),
        })
        .collect();
    let first = &levels[0];
    DefaultGuards {
        scenario: ladder.scenario.clone(),
        policies: first.policies.clone(),
        job: None,
        panel: first.panel.clone(),
        levels,
    }
}

/// The policy rows of the ladder's levels, as the store keeps them.
fn rows(ladder: &GuardLadder) -> Vec<(PolicyInfo, PlayerPolicy)> {
    let now = now_ms();
    let mut rows = Vec::new();
    for level in &ladder.levels {
        let file = &level.policies;
        for p in &file.players {
            let info = PolicyInfo {
                id: policy_id(&level.name, file, p),
                role: p.role,
                slot: p.slot,
                scenario: file.scenario.clone(),
                job: None,
                trial: Some(level.trial),
                payoff: file.origin.as_ref().map(|o| o.final_payoff),
                source: PolicySource::Shipped,
                parent: None,
                claimed: false,
                rules: p.actor.len(),
                created_ms: now,
                level: Some(level.name.clone()),
            };
            rows.push((info, p.clone()));
        }
    }
    rows
}

/// Whether the store's default guards are (what is left of) this ladder: then an operator's
/// deletions stand.
fn installed(current: &DefaultGuards, shipped: &DefaultGuards) -> bool {
    current.levels.iter().any(|l| {
        l.source == PolicySource::Shipped && shipped.levels.iter().any(|s| s.policies == l.policies)
    })
}

/// Makes the shipped ladder the default guards, unless they are already: stores the policies
/// the store lacks (a node that loses the race to another finds them there) and the ladder.
/// True when it changed something.
pub async fn install(store: &dyn Store, shipped: &Shipped) -> anyhow::Result<bool> {
    let d = &shipped.defaults;
    if let Some(current) = store.default_guards().await?
        && installed(&current, d)
        && !current.policies.is_empty()
    {
        return Ok(false);
    }
    let mut missing = Vec::new();
    for (info, body) in rows(&shipped.ladder) {
        if store.policy(&info.id).await?.is_none() {
            missing.push((info, body));
        }
    }
    if !missing.is_empty()
        && let Err(e) = store.put_policies(&missing).await
    {
        // Another node stored them meanwhile: fine, if they are all there now.
        for (info, _) in &missing {
            if store.policy(&info.id).await?.is_none() {
                return Err(e.into());
            }
        }
    }
    store.set_default_guards(d).await?;
    tracing::info!(levels = d.levels.len(), policies = ?d.policies, "default guards: the shipped ladder");
    Ok(true)
}
