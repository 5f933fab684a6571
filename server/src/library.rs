//! The policy library: what may enter the policy store and what may leave it. An uploaded file,
//! a session slot's saved policy and what a job will learn each count against the address's
//! hourly quota; an upload is checked against its scenario; a delete needs its owner's token (or
//! the operator's), and deleting a default guard clears the default pair and wakes the keeper.
//! The HTTP handlers parse, call one function here, and answer; `jobs/` is the same for jobs.
//!
//! (`crate::policies` is the core's: the controllers that play. This is the store's side.)

use std::net::IpAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use proto::api::{DefaultGuards, PoliciesCreated, PolicyInfo, PolicySource};
use proto::{PlayerPolicy, PolicyFile};

use crate::budget::{PolicyQuota, QuotaOver, policy_bytes};
use crate::facl::FaclPolicy;
use crate::game::{Scenario, builtin};
use crate::ids::{new_id, now_ms};
use crate::owner::{Refused, Who};
use crate::sessions::{SessionError, SessionHandle};
use crate::storage::{Owned, StorageError, Store};

/// What the library admits: an upload's size, and each address's hourly quota.
#[derive(Debug, Clone, Copy)]
pub struct LibraryLimits {
    /// Player policies in one uploaded file, at most.
    pub max_players: usize,
    /// Rules of one uploaded player policy, at most.
    pub max_rules: usize,
    /// Policies one address may store an hour (uploads, saved slots, what its jobs learn).
    pub per_hour: u32,
    /// Bytes of policies, as [`policy_bytes`] bounds each, one address may store an hour.
    pub bytes_per_hour: u64,
}

/// Why the library refused.
#[derive(Debug, thiserror::Error)]
pub enum LibraryError {
    /// The file is not one this server takes (its size, format or name): 400.
    #[error("{0}")]
    BadFile(String),
    /// A player policy over the server's rule budget: 400 `too_many_rules`.
    #[error(
        "players[{index}].actor: {rules} rules; this server takes policies of at most {max} rules"
    )]
    TooManyRules {
        index: usize,
        rules: usize,
        max: usize,
    },
    /// A player policy that does not fit its scenario: 422 `policy_mismatch`.
    #[error("{0}")]
    Mismatch(String),
    /// Over the address's hourly quota: 429 `policy_quota`, with how long to wait.
    #[error("{message}")]
    Quota { message: String, retry: Duration },
    #[error("no policy {0}")]
    NotFound(String),
    #[error(transparent)]
    Refused(#[from] Refused),
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error(transparent)]
    Storage(#[from] StorageError),
}

/// The policy store's door.
pub struct Library {
    store: Arc<dyn Store>,
    limits: LibraryLimits,
    quota: Mutex<PolicyQuota>,
    /// The SHA-256 of the operator's token, when one is configured.
    operator: Option<String>,
    /// Wakes the default guards' keeper.
    bootstrap: Arc<tokio::sync::Notify>,
}

impl Library {
    pub fn new(
        store: Arc<dyn Store>,
        limits: LibraryLimits,
        operator: Option<String>,
        bootstrap: Arc<tokio::sync::Notify>,
    ) -> Self {
        Self {
            store,
            quota: Mutex::new(PolicyQuota::new(limits.per_hour, limits.bytes_per_hour)),
            limits,
            operator,
            bootstrap,
        }
    }

    /// Takes `n` policies of at most `bytes` from `ip`'s hourly quota, all or none.
    pub fn take_quota(&self, ip: IpAddr, n: usize, bytes: u64) -> Result<(), LibraryError> {
        let mut q = self.quota.lock().unwrap_or_else(|e| e.into_inner());
        let Err(over) = q.take(&ip, n, bytes, Instant::now()) else {
            return Ok(());
        };
        Err(quota_refusal(over, n, bytes, self.limits))
    }

    /// Stores each player of an uploaded file as a policy owned by a new token (answered once),
    /// after checking the file and, when it names a built-in scenario, each player against it.
    pub async fn upload(
        &self,
        ip: IpAddr,
        file: &PolicyFile,
    ) -> Result<PoliciesCreated, LibraryError> {
        check_file(file, self.limits)?;
        let scenario = builtin(&file.scenario).and_then(|s| Scenario::new(s).ok());
        for (k, p) in file.players.iter().enumerate() {
            check_player(scenario.as_ref(), k, p)?;
        }
        // What the file says of where it came from is its claim: a job id is kept only when
        // that job exists here, and the policy is marked `claimed`.
        let claimed_job = match file.origin.as_ref().and_then(|o| o.job.as_deref()) {
            Some(j) if self.store.job(j).await?.is_some() => Some(j.to_owned()),
            _ => None,
        };
        let items = uploaded(file, claimed_job);
        let bytes = items.iter().map(|(_, p)| policy_bytes(p.actor.len())).sum();
        self.take_quota(ip, items.len(), bytes)?;
        self.store.check_space()?;
        self.store.put_policies(&items).await?;
        let (owner_token, owner) = crate::owner::new_token();
        let ids: Vec<String> = items.iter().map(|(i, _)| i.id.clone()).collect();
        self.store.set_owner(Owned::Policy, &ids, &owner).await?;
        Ok(PoliciesCreated {
            policies: items.into_iter().map(|(i, _)| i).collect(),
            owner_token,
        })
    }

    /// Stores the current policy of a session's FACL slot, owned by the session's owner (the
    /// same token deletes it), counted at the slot's rule base (or the largest one allowed).
    pub async fn save_slot(
        &self,
        ip: IpAddr,
        session: &SessionHandle,
        slot: usize,
        bearer: Option<&str>,
    ) -> Result<PolicyInfo, LibraryError> {
        let what = format!("session {}", session.id);
        self.authorize(&what, Some(&session.owner), bearer)?;
        let rules = session
            .slots
            .get(slot)
            .and_then(|m| m.rules)
            .unwrap_or(self.limits.max_rules);
        self.take_quota(ip, 1, policy_bytes(rules))?;
        let policy = session.save_policy(slot).await?;
        self.store
            .set_owner(
                Owned::Policy,
                std::slice::from_ref(&policy.id),
                &session.owner,
            )
            .await?;
        Ok(policy)
    }

    /// Deletes a policy: its owner (the upload's, the session's that saved it, the job's that
    /// learned it) or the operator may. A default guard belongs to the server: only the
    /// operator may delete it, and the default pair goes with it, so that no session is made
    /// from a guard that is gone; the keeper picks another pair of the same job or trains one.
    pub async fn delete(&self, id: &str, bearer: Option<&str>) -> Result<(), LibraryError> {
        let (info, _) = self
            .store
            .policy(id)
            .await?
            .ok_or_else(|| LibraryError::NotFound(id.to_owned()))?;
        let defaults = self.store.default_guards().await?;
        let is_default = defaults.as_ref().is_some_and(|d| is_default_guard(d, id));
        if is_default {
            let what = format!("policy {id} (one of the default guards)");
            self.authorize(&what, None, bearer)?;
        } else {
            let owner = self.owner_of(&info).await?;
            self.authorize(&format!("policy {id}"), owner.as_deref(), bearer)?;
        }
        if let Some(d) = defaults.filter(|_| is_default) {
            let d = without_guard(d, id);
            self.store.set_default_guards(&d).await?;
            if d.policies.is_empty() {
                self.bootstrap.notify_one();
            }
        }
        if self.store.delete_policy(id).await? {
            Ok(())
        } else {
            Err(LibraryError::NotFound(id.to_owned()))
        }
    }

    /// The owner of a stored policy: its own (an upload, a saved slot), else its job's.
    async fn owner_of(&self, info: &PolicyInfo) -> Result<Option<String>, LibraryError> {
        if let Some(o) = self.store.owner(Owned::Policy, &info.id).await? {
            return Ok(Some(o));
        }
        match (&info.source, &info.job) {
            (PolicySource::Job, Some(job)) => Ok(self.store.owner(Owned::Job, job).await?),
            _ => Ok(None),
        }
    }

    fn authorize(
        &self,
        what: &str,
        owner: Option<&str>,
        bearer: Option<&str>,
    ) -> Result<Who, LibraryError> {
        Ok(crate::owner::authorize(
            what,
            owner,
            bearer,
            self.operator.as_deref(),
        )?)
    }
}

/// The refusal of a quota, naming the budget it is over.
fn quota_refusal(over: QuotaOver, n: usize, bytes: u64, limits: LibraryLimits) -> LibraryError {
    let mib = crate::sessions::memory::mib;
    let (message, retry) = match over {
        QuotaOver::Count(wait) => (
            format!(
                "this would store {n} policies; one address may store at most {} policies an hour (uploads, saved session slots and what its jobs learn)",
                limits.per_hour
            ),
            wait,
        ),
        QuotaOver::Bytes(wait) => (
            format!(
                "this would store {n} policies of up to {}; one address may store at most {} of policies an hour (uploads, saved session slots and what its jobs learn; each counted at 50 bytes a rule and 1 KiB)",
                mib(bytes),
                mib(limits.bytes_per_hour)
            ),
            wait,
        ),
    };
    LibraryError::Quota { message, retry }
}

/// An upload's size, format, name and rule bases, before anything is read or stored.
fn check_file(file: &PolicyFile, limits: LibraryLimits) -> Result<(), LibraryError> {
    if file.players.len() > limits.max_players {
        return Err(LibraryError::BadFile(format!(
            "players: the file holds {} player policies; this server takes at most {} per file",
            file.players.len(),
            limits.max_players
        )));
    }
    if file.format != proto::policy::POLICY_FORMAT || file.version != proto::policy::POLICY_VERSION
    {
        return Err(LibraryError::BadFile(format!(
            "format {:?} version {} is not {:?} version {}",
            file.format,
            file.version,
            proto::policy::POLICY_FORMAT,
            proto::policy::POLICY_VERSION
        )));
    }
    if file.players.is_empty() {
        return Err(LibraryError::BadFile(
            "the file holds no player policy".into(),
        ));
    }
    crate::budget::check_name(&file.scenario)
        .map_err(|e| LibraryError::BadFile(format!("scenario: {e}")))?;
    for (index, p) in file.players.iter().enumerate() {
        if p.actor.len() > limits.max_rules || p.critic.len() > limits.max_rules {
            return Err(LibraryError::TooManyRules {
                index,
                rules: p.actor.len().max(p.critic.len()),
                max: limits.max_rules,
            });
        }
    }
    Ok(())
}

/// One player of an upload against its scenario (a built-in the file names), or on its own.
fn check_player(
    scenario: Option<&Scenario>,
    k: usize,
    p: &PlayerPolicy,
) -> Result<(), LibraryError> {
    let mismatch = |e: String| LibraryError::Mismatch(format!("players[{k}]: {e}"));
    let Some(sc) = scenario else {
        return FaclPolicy::check_body(p).map_err(|e| mismatch(e.to_string()));
    };
    if p.slot >= sc.players().len() {
        return Err(LibraryError::Mismatch(format!(
            "players[{k}].slot {} is not a slot of {}",
            p.slot,
            sc.name()
        )));
    }
    FaclPolicy::from_proto(sc, p.slot, p)
        .map(|_| ())
        .map_err(|e| mismatch(e.to_string()))
}

/// The stored form of each player of an upload.
fn uploaded(file: &PolicyFile, claimed_job: Option<String>) -> Vec<(PolicyInfo, PlayerPolicy)> {
    let now = now_ms();
    let origin = file.origin.as_ref();
    file.players
        .iter()
        .map(|p| {
            let info = PolicyInfo {
                id: new_id("p"),
                role: p.role,
                slot: p.slot,
                scenario: file.scenario.clone(),
                job: claimed_job.clone(),
                trial: origin.map(|o| o.trial),
                payoff: origin.map(|o| o.final_payoff).filter(|p| p.is_finite()),
                source: PolicySource::Upload,
                parent: None,
                claimed: origin.is_some(),
                rules: p.actor.len(),
                created_ms: now,
                level: None,
            };
            (info, p.clone())
        })
        .collect()
}

/// Whether `id` is one of the default guards: of the strongest pair or of any level.
fn is_default_guard(d: &DefaultGuards, id: &str) -> bool {
    d.policies
        .iter()
        .chain(d.levels.iter().flat_map(|l| &l.policies))
        .any(|p| p == id)
}

/// The default guards without the level (or pair) `id` plays in: the next level becomes the
/// strongest; with none left there are none (and the keeper makes them again).
fn without_guard(mut d: DefaultGuards, id: &str) -> DefaultGuards {
    d.levels.retain(|l| !l.policies.iter().any(|p| p == id));
    match d.levels.first_mut() {
        Some(first) if d.policies.iter().any(|p| p == id) => {
            first.strongest = true;
            d.policies = first.policies.clone();
            d.panel = first.panel.clone();
            d.job = None;
        }
        Some(_) => {}
        None => {
            d.policies.clear();
            d.panel = None;
        }
    }
    d
}
