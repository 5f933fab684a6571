//! Who plays each slot, for sessions and jobs alike: one controller per slot (from a request's
//! `slots`, or per role), the policies they name loaded from storage, each converted by the
//! core's one conversion ([`SlotSetup::from_proto`]), which checks it against its slot.

use proto::api::Controller;
use proto::{PlayerPolicy, Role};

use crate::game::Scenario;
use crate::storage::{StorageError, Store};
use crate::train::{SlotMismatch, SlotSetup};

/// Why the controllers of a request do not fit its scenario.
#[derive(Debug, thiserror::Error)]
pub enum SlotsError {
    /// Not one controller per slot.
    #[error("the scenario has {slots} player slots but {given} controllers were given")]
    Count { slots: usize, given: usize },
    /// A human slot where none can play (a training job).
    #[error("slot {0}: a training job has no human players; use apollonius, straight or facl")]
    Human(usize),
    /// A policy id is unknown.
    #[error("slot {slot}: no policy {id}")]
    UnknownPolicy { slot: usize, id: String },
    /// A controller that does not fit its slot (a policy of the other role, another rule base).
    #[error(transparent)]
    Mismatch(#[from] SlotMismatch),
    #[error(transparent)]
    Storage(#[from] StorageError),
}

/// One controller per slot: `slots` when given, else per role (`guards` for every guard,
/// `invader` for every invader), each defaulting to `default`.
pub fn per_slot(
    scenario: &Scenario,
    slots: Option<&[Controller]>,
    guards: Option<&Controller>,
    invader: Option<&Controller>,
    default: impl Fn(Role) -> Controller,
) -> Vec<Controller> {
    match slots {
        Some(s) => s.to_vec(),
        None => scenario
            .players()
            .iter()
            .map(|p| {
                match p.role {
                    Role::Guard => guards,
                    Role::Invader => invader,
                }
                .cloned()
                .unwrap_or_else(|| default(p.role))
            })
            .collect(),
    }
}

/// Checks and converts every slot's controller, reading the policies they name.
pub async fn setups(
    storage: &dyn Store,
    scenario: &Scenario,
    controllers: &[Controller],
    allow_human: bool,
) -> Result<Vec<SlotSetup>, SlotsError> {
    Ok(
        setups_and_levels(storage, scenario, controllers, allow_human)
            .await?
            .into_iter()
            .map(|(s, _)| s)
            .collect(),
    )
}

/// [`setups`], each with the ladder level of the policy it plays (a default guard's), read
/// with it.
pub async fn setups_and_levels(
    storage: &dyn Store,
    scenario: &Scenario,
    controllers: &[Controller],
    allow_human: bool,
) -> Result<Vec<(SlotSetup, Option<String>)>, SlotsError> {
    let n = scenario.players().len();
    if controllers.len() != n {
        return Err(SlotsError::Count {
            slots: n,
            given: controllers.len(),
        });
    }
    let mut out = Vec::with_capacity(n);
    // Each policy read once, however many slots play it: thirteen slots of one 100,000-rule
    // policy are one read and one parse of its 3.6 MB, not thirteen.
    let mut read: std::collections::HashMap<&str, (Option<String>, PlayerPolicy)> =
        Default::default();
    for (slot, c) in controllers.iter().enumerate() {
        if !allow_human && *c == Controller::Human {
            return Err(SlotsError::Human(slot));
        }
        let body = match c.policy() {
            Some(id) => {
                if !read.contains_key(id) {
                    let (info, body) =
                        storage
                            .policy(id)
                            .await?
                            .ok_or_else(|| SlotsError::UnknownPolicy {
                                slot,
                                id: id.to_owned(),
                            })?;
                    read.insert(id, (info.level, body));
                }
                read.get(id)
            }
            None => None,
        };
        let setup = SlotSetup::from_proto(scenario, slot, c, body.map(|(_, b)| b))?;
        out.push((setup, body.and_then(|(level, _)| level.clone())));
    }
    Ok(out)
}
