//! `--invader`, `--guards` and `--player` options: who plays each slot.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use anyhow::{Context, Result, bail};
use proto::api::Controller;
use proto::{PlayerPolicy, PolicyFile, Role};

use crate::game::Scenario;
use crate::train::SlotSetup;

/// A controller named on the command line: `proto`'s one vocabulary, in its text forms
/// (`apollonius`, `straight`, `facl`, `facl:FILE`, `frozen:FILE`), a policy named by its file.
pub type ControllerArg = Controller;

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
    /// Each slot's setup, through the core's one conversion, the policy files read here.
    /// `learning` is whether the command trains (a `human` slot never plays here).
    pub fn setups(
        &mut self,
        scenario: &Scenario,
        controllers: &[Controller],
        learning: bool,
    ) -> Result<Vec<SlotSetup>> {
        let mut out = Vec::with_capacity(controllers.len());
        for (slot, c) in controllers.iter().enumerate() {
            match c {
                Controller::Human => bail!("slot {slot}: `human` plays only in a live session"),
                Controller::Facl { policy: None, .. } if !learning => {
                    bail!("slot {slot}: `facl` needs a policy file here: facl:FILE")
                }
                _ => {}
            }
            let body = match c.policy() {
                Some(path) => Some(self.entry_for(scenario, slot, Path::new(path))?.clone()),
                None => None,
            };
            let setup =
                SlotSetup::from_proto(scenario, slot, c, body.as_ref()).with_context(|| {
                    format!(
                        "{} does not fit slot {slot} of {}",
                        c.policy().unwrap_or("the controller"),
                        scenario.name()
                    )
                })?;
            // Nothing learns outside training; a policy plays as it is.
            out.push(match setup {
                SlotSetup::Learn { init: Some(p) } if !learning => SlotSetup::Frozen(p),
                s => s,
            });
        }
        Ok(out)
    }

    fn entry_for(
        &mut self,
        scenario: &Scenario,
        slot: usize,
        path: &Path,
    ) -> Result<&PlayerPolicy> {
        if !self.files.contains_key(path) {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading policy file {}", path.display()))?;
            let file: PolicyFile = proto::json::from_json_str(&text)
                .with_context(|| format!("{} is not a policy file", path.display()))?;
            self.files.insert(path.to_owned(), file);
        }
        crate::facl::entry_for_slot(&self.files[path], scenario, slot)
            .with_context(|| path.display().to_string())
    }
}
