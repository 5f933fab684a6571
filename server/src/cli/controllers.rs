//! `--invader`, `--guards` and `--player` options: who plays each slot.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use anyhow::{Context, Result, bail};
use proto::{PolicyFile, Role};

use crate::facl::FaclPolicy;
use crate::game::Scenario;

/// A controller named on the command line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ControllerArg {
    /// `apollonius`: the optimal policy.
    Apollonius,
    /// `straight`: the naive baseline.
    Straight,
    /// `facl`: a FACL learner from zeros (only `train`).
    Facl,
    /// `facl:FILE`: the learned policy in FILE (in `train` it goes on learning from there).
    FaclFile(PathBuf),
    /// `frozen:FILE`: the policy in FILE, never learning.
    Frozen(PathBuf),
}

impl FromStr for ControllerArg {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "apollonius" | "optimal" => Ok(Self::Apollonius),
            "straight" => Ok(Self::Straight),
            "facl" => Ok(Self::Facl),
            _ => {
                if let Some(f) = s.strip_prefix("facl:") {
                    Ok(Self::FaclFile(f.into()))
                } else if let Some(f) = s.strip_prefix("frozen:") {
                    Ok(Self::Frozen(f.into()))
                } else {
                    Err(format!(
                        "unknown controller {s:?}: use apollonius, straight, facl, facl:FILE or frozen:FILE"
                    ))
                }
            }
        }
    }
}

/// `SLOT=CONTROLLER`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SlotArg {
    pub slot: usize,
    pub controller: ControllerArg,
}

impl FromStr for SlotArg {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (slot, c) = s
            .split_once('=')
            .ok_or_else(|| format!("expected SLOT=CONTROLLER, got {s:?}"))?;
        let slot = slot
            .trim()
            .parse()
            .map_err(|_| format!("{slot:?} is not a slot number"))?;
        Ok(Self {
            slot,
            controller: c.parse()?,
        })
    }
}

/// The controller of every slot: the `--player` override, else the role's option.
pub fn resolve(
    scenario: &Scenario,
    guards: &ControllerArg,
    invaders: &ControllerArg,
    players: &[SlotArg],
) -> Result<Vec<ControllerArg>> {
    let n = scenario.players().len();
    let mut out: Vec<ControllerArg> = scenario
        .players()
        .iter()
        .map(|p| match p.role {
            Role::Guard => guards.clone(),
            Role::Invader => invaders.clone(),
        })
        .collect();
    for p in players {
        if p.slot >= n {
            bail!("--player {}: the scenario has slots 0 to {}", p.slot, n - 1);
        }
        out[p.slot] = p.controller.clone();
    }
    Ok(out)
}

/// Reads policy files once each and hands out the entry for each slot: the k-th player of a
/// role gets the file's k-th policy of that role (cycling, so one learned guard can play every
/// guard slot).
#[derive(Default)]
pub struct PolicyLoader {
    files: HashMap<PathBuf, PolicyFile>,
}

impl PolicyLoader {
    pub fn policy_for(
        &mut self,
        scenario: &Scenario,
        slot: usize,
        path: &Path,
    ) -> Result<FaclPolicy> {
        if !self.files.contains_key(path) {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading policy file {}", path.display()))?;
            let file: PolicyFile = proto::json::from_json_str(&text)
                .with_context(|| format!("{} is not a policy file", path.display()))?;
            if file.format != proto::policy::POLICY_FORMAT
                || file.version != proto::policy::POLICY_VERSION
            {
                bail!(
                    "{} has format {:?} version {}; this build reads {:?} version {}",
                    path.display(),
                    file.format,
                    file.version,
                    proto::policy::POLICY_FORMAT,
                    proto::policy::POLICY_VERSION
                );
            }
            self.files.insert(path.to_owned(), file);
        }
        let file = &self.files[path];
        let role = scenario.players()[slot].role;
        let entries: Vec<_> = file.players.iter().filter(|p| p.role == role).collect();
        if entries.is_empty() {
            bail!(
                "{} holds no {} policy for slot {slot}",
                path.display(),
                role.as_str()
            );
        }
        let k = scenario.players()[..slot]
            .iter()
            .filter(|p| p.role == role)
            .count();
        FaclPolicy::from_proto(scenario, slot, entries[k % entries.len()]).with_context(|| {
            format!(
                "{} does not fit slot {slot} of {}",
                path.display(),
                scenario.name()
            )
        })
    }
}
