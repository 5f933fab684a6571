//! The embedded engine: SQLite (rusqlite, WAL) in one file under the data directory.
//!
//! Every write is one transaction with `synchronous = FULL`, so what a call returned `Ok` for is
//! on disk before the API reports it: a `kill -9` loses nothing that was reported stored.
//! Claims take SQLite's one write lock (`BEGIN IMMEDIATE`), which serializes claimers as
//! `FOR UPDATE SKIP LOCKED` does on PostgreSQL. The calls are blocking; [`SqliteStore`] runs them
//! on tokio's blocking pool.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use async_trait::async_trait;
use proto::PlayerPolicy;
use proto::api::{
    DefaultGuards, GameInfo, GameRecord, JobCurve, JobInfo, JobStatus, PolicyInfo, SessionInfo,
};
use rusqlite::{Connection, OptionalExtension, TransactionBehavior, params};

use super::{
    Claim, JobRow, MAX_ATTEMPTS, NodeBeat, NodeRow, Owned, Renewal, Result, Retention, SessionRow,
    StorageError, Store, Totals, TrialEnd, curve_of, expired_reason, live_view, settle,
    trial_state,
};
use crate::budget::FreeSpace;
use crate::ids::now_ms;

/// The schema, one migration per entry, applied in order; `PRAGMA user_version` counts those
/// applied. The first is the schema before migrations existed (every statement `IF NOT
/// EXISTS`, so a database of that time migrates too).
const MIGRATIONS: &[&str] = &[
    "
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    status TEXT NOT NULL,
    created_ms INTEGER NOT NULL,
    info TEXT NOT NULL,
    request TEXT NOT NULL,
    scenario TEXT NOT NULL,
    curve TEXT
);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs(status);
CREATE TABLE IF NOT EXISTS job_plots (
    job TEXT NOT NULL,
    name TEXT NOT NULL,
    png BLOB NOT NULL,
    PRIMARY KEY (job, name)
);
CREATE TABLE IF NOT EXISTS policies (
    id TEXT PRIMARY KEY,
    created_ms INTEGER NOT NULL,
    info TEXT NOT NULL,
    body TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS games (
    id TEXT PRIMARY KEY,
    finished_ms INTEGER NOT NULL,
    info TEXT NOT NULL,
    record TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS games_finished ON games(finished_ms);
CREATE TABLE IF NOT EXISTS meta (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
",
    // Trials as leased work items, nodes, and the sessions each node owns. Jobs of the time
    // before work items that were still queued or running have no items to resume: they are
    // interrupted.
    "
ALTER TABLE jobs ADD COLUMN trials INTEGER NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN cancel_requested INTEGER NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN error TEXT;
ALTER TABLE jobs ADD COLUMN started_ms INTEGER;
ALTER TABLE jobs ADD COLUMN finished_ms INTEGER;
UPDATE jobs SET trials = json_extract(info, '$.trials');
UPDATE jobs SET status = 'interrupted',
    error = 'the server stopped while the job was queued or running',
    finished_ms = CAST(strftime('%s', 'now') AS INTEGER) * 1000
    WHERE status IN ('queued', 'running');
CREATE TABLE work (
    job TEXT NOT NULL,
    item INTEGER NOT NULL,
    trials INTEGER NOT NULL,
    created_ms INTEGER NOT NULL,
    ready INTEGER NOT NULL,
    status TEXT NOT NULL,
    owner TEXT,
    attempt INTEGER NOT NULL DEFAULT 0,
    lease_until_ms INTEGER,
    progress TEXT,
    result TEXT,
    error TEXT,
    PRIMARY KEY (job, item)
);
CREATE INDEX work_running ON work(status, lease_until_ms);
CREATE INDEX work_queued ON work(created_ms, job, item) WHERE status = 'queued' AND ready = 1;
CREATE TABLE nodes (
    name TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    url TEXT,
    incarnation TEXT NOT NULL,
    started_ms INTEGER NOT NULL,
    heartbeat_ms INTEGER NOT NULL,
    sessions INTEGER NOT NULL,
    trials INTEGER NOT NULL
);
CREATE TABLE live_sessions (
    id TEXT PRIMARY KEY,
    node TEXT NOT NULL,
    url TEXT NOT NULL,
    info TEXT NOT NULL,
    lease_until_ms INTEGER NOT NULL
);
CREATE INDEX live_sessions_node ON live_sessions(node);
",
    // Ownership (the hash of each thing's owner token), and the size of each game, which
    // retention by bytes sums.
    "
CREATE TABLE owners (
    kind TEXT NOT NULL,
    id TEXT NOT NULL,
    token_hash TEXT NOT NULL,
    PRIMARY KEY (kind, id)
);
ALTER TABLE games ADD COLUMN bytes INTEGER NOT NULL DEFAULT 0;
UPDATE games SET bytes = length(CAST(record AS BLOB));
",
];

/// The database, with blocking calls.
pub struct SqliteDb {
    conn: Mutex<Connection>,
    path: PathBuf,
    dir: PathBuf,
    space: Mutex<FreeSpace>,
}

/// A game's columns, serialized before any lock is taken.
struct GameRow {
    id: String,
    finished_ms: i64,
    info: String,
    record: String,
}

impl GameRow {
    fn bytes(&self) -> i64 {
        (self.info.len() + self.record.len()) as i64
    }
}

impl GameRow {
    fn of(record: &GameRecord) -> Result<Self> {
        Ok(Self {
            id: record.info.id.clone(),
            finished_ms: record.info.finished_ms,
            info: serde_json::to_string(&record.info)?,
            record: serde_json::to_string(record)?,
        })
    }
}

/// A job's stored columns: its view as JSON and the live fields kept beside it.
pub(super) struct JobColumns {
    pub info: String,
    pub status: String,
    pub error: Option<String>,
    pub started_ms: Option<i64>,
    pub finished_ms: Option<i64>,
}

impl JobColumns {
    /// The API view: the stored JSON with the live columns over it.
    pub fn view(self) -> Result<JobInfo> {
        let mut info: JobInfo = serde_json::from_str(&self.info)?;
        if let Some(s) = JobStatus::parse(&self.status) {
            info.status = s;
        }
        if self.error.is_some() {
            info.error = self.error;
        }
        info.started_ms = self.started_ms.or(info.started_ms);
        info.finished_ms = self.finished_ms.or(info.finished_ms);
        Ok(info)
    }
}

const JOB_COLUMNS: &str = "info, status, error, started_ms, finished_ms";

/// Deletes the oldest games past the newest that fit in `?1` bytes (the same SQL on both
/// engines).
pub(super) const PRUNE_BY_BYTES: &str = "DELETE FROM games WHERE id IN (SELECT id FROM (SELECT id, SUM(bytes) OVER (ORDER BY finished_ms DESC, id ROWS UNBOUNDED PRECEDING) AS total FROM games) t WHERE total > $1)";

/// Jobs after the cursor `$1` (a job id; none: from the newest), newest first, at most `$2` (the
/// same SQL on both engines).
pub(super) const JOBS_PAGE: &str =
    "SELECT info, status, error, started_ms, finished_ms, id FROM jobs
     WHERE $1::text IS NULL
        OR created_ms < (SELECT created_ms FROM jobs WHERE id = $1)
        OR (created_ms = (SELECT created_ms FROM jobs WHERE id = $1) AND id > $1)
     ORDER BY created_ms DESC, id LIMIT $2";

fn job_columns(r: &rusqlite::Row<'_>) -> rusqlite::Result<JobColumns> {
    Ok(JobColumns {
        info: r.get(0)?,
        status: r.get(1)?,
        error: r.get(2)?,
        started_ms: r.get(3)?,
        finished_ms: r.get(4)?,
    })
}

impl SqliteDb {
    /// Opens (creating if needed) `territory.db` in `dir`, and migrates it.
    pub fn open(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|source| StorageError::Dir {
            path: dir.to_owned(),
            source,
        })?;
        let path = dir.join("territory.db");
        let mut conn = Connection::open(&path)?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "FULL")?;
        conn.pragma_update(None, "foreign_keys", "ON")?;
        conn.busy_timeout(Duration::from_secs(5))?;
        migrate(&mut conn)?;
        Ok(Self {
            conn: Mutex::new(conn),
            path,
            dir: dir.to_owned(),
            space: Mutex::new(FreeSpace::new(
                super::DEFAULT_MIN_FREE,
                Duration::from_secs(1),
            )),
        })
    }

    /// Sets the free bytes kept in reserve (see [`SqliteDb::check_space`]).
    pub fn set_min_free(&self, bytes: u64) {
        *self.space.lock().unwrap_or_else(|e| e.into_inner()) =
            FreeSpace::new(bytes, Duration::from_secs(1));
    }

    /// Refuses a write that a client asked for while the data directory has less free space
    /// than the reserve. The free space is read at most once a second.
    pub fn check_space(&self) -> Result<u64> {
        let mut space = self.space.lock().unwrap_or_else(|e| e.into_inner());
        let now = std::time::Instant::now();
        if space.stale(now) {
            // A directory whose free space cannot be read is not refused for it.
            let free = fs4::available_space(&self.dir).unwrap_or(u64::MAX);
            space.record(now, free);
        }
        let min_free = space.min_free();
        space
            .check()
            .map_err(|free| StorageError::LowSpace { free, min_free })
    }

    pub fn min_free(&self) -> u64 {
        self.space
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .min_free()
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn conn(&self) -> MutexGuard<'_, Connection> {
        // A panic while holding the lock cannot leave SQLite inconsistent (every write is one
        // statement or one transaction), so a poisoned lock is still usable.
        self.conn.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// `PRAGMA integrity_check`: `ok` for a sound database.
    pub fn integrity_check(&self) -> Result<String> {
        Ok(self
            .conn()
            .query_row("PRAGMA integrity_check", [], |r| r.get(0))?)
    }

    pub fn totals(&self) -> Result<Totals> {
        let (jobs, policies, games, queued): (i64, i64, i64, i64) =
            self.conn().query_row(super::TOTALS, [], |r| {
                Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?))
            })?;
        Ok(Totals {
            jobs: jobs as u64,
            policies: policies as u64,
            games: games as u64,
            queued: queued as u64,
        })
    }

    pub fn is_empty(&self) -> Result<bool> {
        let n: i64 = self.conn().query_row(
            "SELECT (SELECT COUNT(*) FROM jobs) + (SELECT COUNT(*) FROM policies) + (SELECT COUNT(*) FROM games) + (SELECT COUNT(*) FROM meta)",
            [],
            |r| r.get(0),
        )?;
        Ok(n == 0)
    }

    pub fn prune_games(&self, rule: Retention, now_ms: i64) -> Result<usize> {
        let c = self.conn();
        let old = c.execute(
            "DELETE FROM games WHERE finished_ms < ?1",
            [now_ms.saturating_sub(rule.max_age_ms)],
        )?;
        let over = c.execute(
            "DELETE FROM games WHERE id NOT IN (SELECT id FROM games ORDER BY finished_ms DESC, id LIMIT ?1)",
            [rule.keep as i64],
        )?;
        let heavy = c.execute(
            PRUNE_BY_BYTES,
            [i64::try_from(rule.max_bytes).unwrap_or(i64::MAX)],
        )?;
        Ok(old + over + heavy)
    }

    // ---- jobs ----

    pub fn put_job(&self, row: &JobRow) -> Result<()> {
        self.check_space()?;
        let mut c = self.conn();
        let tx = c.transaction()?;
        tx.execute(
            "INSERT INTO jobs (id, status, created_ms, info, request, scenario, trials) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
            params![
                row.info.id,
                row.info.status.as_str(),
                row.info.created_ms,
                serde_json::to_string(&row.info)?,
                serde_json::to_string(&row.request)?,
                serde_json::to_string(&row.scenario)?,
                row.info.trials as i64,
            ],
        )?;
        // One item per trial, ready at once, and the assembly (item = trials), ready once every
        // trial is done.
        for item in 0..=row.info.trials {
            tx.execute(
                "INSERT INTO work (job, item, trials, created_ms, ready, status) VALUES (?1, ?2, ?3, ?4, ?5, 'queued')",
                params![
                    row.info.id,
                    item as i64,
                    row.info.trials as i64,
                    row.info.created_ms,
                    i64::from(item < row.info.trials)
                ],
            )?;
        }
        tx.commit()?;
        Ok(())
    }

    fn items(c: &Connection, job: &str) -> Result<Vec<(proto::api::TrialState, Vec<f64>)>> {
        let mut st = c.prepare_cached(
            "SELECT item, status, owner, attempt, progress FROM work WHERE job = ?1 ORDER BY item",
        )?;
        let rows = st.query_map([job], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, String>(1)?,
                r.get::<_, Option<String>>(2)?,
                r.get::<_, i64>(3)?,
                r.get::<_, Option<String>>(4)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (item, status, owner, attempt, progress) = row?;
            let payoffs = match progress {
                Some(p) => serde_json::from_str(&p)?,
                None => Vec::new(),
            };
            out.push((trial_state(item as usize, &status, owner, attempt), payoffs));
        }
        Ok(out)
    }

    pub fn job(&self, id: &str) -> Result<Option<JobRow>> {
        let c = self.conn();
        let row = c
            .query_row(
                &format!("SELECT {JOB_COLUMNS}, request, scenario FROM jobs WHERE id = ?1"),
                [id],
                |r| {
                    Ok((
                        job_columns(r)?,
                        r.get::<_, String>(5)?,
                        r.get::<_, String>(6)?,
                    ))
                },
            )
            .optional()?;
        let Some((cols, request, scenario)) = row else {
            return Ok(None);
        };
        let mut info = cols.view()?;
        live_view(&mut info, Self::items(&c, id)?);
        Ok(Some(JobRow {
            info,
            request: serde_json::from_str(&request)?,
            scenario: serde_json::from_str(&scenario)?,
        }))
    }

    pub fn jobs(&self) -> Result<Vec<JobInfo>> {
        self.jobs_page(usize::MAX, None)
    }

    pub fn jobs_page(&self, limit: usize, before: Option<&str>) -> Result<Vec<JobInfo>> {
        let c = self.conn();
        // SQLite reads `$1::text` as a column named `text`: the cast is PostgreSQL's.
        let mut st = c.prepare_cached(&JOBS_PAGE.replace("$1::text", "$1"))?;
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        let rows: Vec<JobColumns> = st
            .query_map(params![before, limit], job_columns)?
            .collect::<std::result::Result<_, _>>()?;
        rows.into_iter()
            .map(|cols| {
                let mut info = cols.view()?;
                let items = Self::items(&c, &info.id)?;
                live_view(&mut info, items);
                Ok(info)
            })
            .collect()
    }

    pub fn job_curve(&self, id: &str) -> Result<Option<JobCurve>> {
        let c = self.conn();
        let s: Option<Option<String>> = c
            .query_row("SELECT curve FROM jobs WHERE id = ?1", [id], |r| r.get(0))
            .optional()?;
        match s {
            None => Ok(None),
            Some(Some(s)) => Ok(Some(serde_json::from_str(&s)?)),
            Some(None) => {
                let payoffs: Vec<Vec<f64>> =
                    Self::items(&c, id)?.into_iter().map(|(_, p)| p).collect();
                let n = payoffs.len().saturating_sub(1);
                Ok(Some(curve_of(&payoffs[..n], None)))
            }
        }
    }

    pub fn job_plot(&self, id: &str, name: &str) -> Result<Option<Vec<u8>>> {
        Ok(self
            .conn()
            .query_row(
                "SELECT png FROM job_plots WHERE job = ?1 AND name = ?2",
                [id, name],
                |r| r.get(0),
            )
            .optional()?)
    }

    /// Applies [`settle`] to `job` inside `tx`.
    fn settle_job(tx: &rusqlite::Transaction<'_>, job: &str, now: i64) -> Result<()> {
        let (status, cancel): (String, i64) = tx.query_row(
            "SELECT status, cancel_requested FROM jobs WHERE id = ?1",
            [job],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )?;
        if JobStatus::parse(&status).is_some_and(JobStatus::is_final) {
            return Ok(());
        }
        let items: Vec<(String, Option<String>)> = {
            let mut st = tx.prepare_cached("SELECT status, error FROM work WHERE job = ?1")?;
            st.query_map([job], |r| Ok((r.get(0)?, r.get(1)?)))?
                .collect::<std::result::Result<_, _>>()?
        };
        if let Some((status, error)) = settle(&items, cancel != 0) {
            tx.execute(
                "UPDATE jobs SET status = ?2, error = ?3, finished_ms = ?4, cancel_requested = 1 WHERE id = ?1",
                params![job, status.as_str(), error, now],
            )?;
            tx.execute(
                "UPDATE work SET status = 'cancelled' WHERE job = ?1 AND status = 'queued'",
                [job],
            )?;
        }
        Ok(())
    }

    pub fn cancel_job(&self, id: &str) -> Result<Option<JobInfo>> {
        {
            let mut c = self.conn();
            let tx = c.transaction_with_behavior(TransactionBehavior::Immediate)?;
            let status: Option<String> = tx
                .query_row("SELECT status FROM jobs WHERE id = ?1", [id], |r| r.get(0))
                .optional()?;
            let Some(status) = status else {
                return Ok(None);
            };
            if JobStatus::parse(&status).is_some_and(JobStatus::is_final) {
                return Err(StorageError::Final(id.to_owned(), status));
            }
            tx.execute("UPDATE jobs SET cancel_requested = 1 WHERE id = ?1", [id])?;
            tx.execute(
                "UPDATE work SET status = 'cancelled' WHERE job = ?1 AND status = 'queued'",
                [id],
            )?;
            Self::settle_job(&tx, id, now_ms())?;
            tx.commit()?;
        }
        Ok(self.job(id)?.map(|r| r.info))
    }

    pub fn fail_job(&self, id: &str, reason: &str) -> Result<()> {
        self.conn().execute(
            "UPDATE jobs SET status = 'failed', error = ?2, finished_ms = ?3, cancel_requested = 1
             WHERE id = ?1 AND status IN ('queued', 'running')",
            params![id, reason, now_ms()],
        )?;
        Ok(())
    }

    // ---- work items ----

    pub fn claim(&self, node: &str, lease: Duration) -> Result<Option<Claim>> {
        let now = now_ms();
        let mut c = self.conn();
        let tx = c.transaction_with_behavior(TransactionBehavior::Immediate)?;
        // First an item whose holder's lease ran out (rare: the index on running leases finds
        // them without a scan), else the oldest queued one that is ready.
        let found = match Self::expired(&tx, now)? {
            Some(f) => Some(f),
            None => tx
                .query_row(
                    "SELECT job, item, trials, attempt FROM work WHERE status = 'queued' AND ready = 1
                     ORDER BY created_ms, job, item LIMIT 1",
                    [],
                    |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
                )
                .optional()?,
        };
        let claim = match found {
            None => None,
            Some((job, item, trials, attempt)) => {
                tx.execute(
                    "UPDATE work SET status = 'running', owner = ?3, attempt = ?4, lease_until_ms = ?5, progress = NULL
                     WHERE job = ?1 AND item = ?2",
                    params![job, item, node, attempt + 1, now + lease.as_millis() as i64],
                )?;
                tx.execute(
                    "UPDATE jobs SET status = 'running', started_ms = COALESCE(started_ms, ?2)
                     WHERE id = ?1 AND status = 'queued'",
                    params![job, now],
                )?;
                Some(Claim {
                    job,
                    item: item as usize,
                    trials: trials as usize,
                    attempt: (attempt + 1) as u32,
                    node: node.to_owned(),
                })
            }
        };
        tx.commit()?;
        Ok(claim)
    }

    /// The first running item whose lease ran out and that may be claimed again; on the way,
    /// items of stopped jobs are cancelled and items that expired [`MAX_ATTEMPTS`] times fail
    /// their job.
    fn expired(
        tx: &rusqlite::Transaction<'_>,
        now: i64,
    ) -> Result<Option<(String, i64, i64, i64)>> {
        let rows: Vec<(String, i64, i64, i64, Option<String>, i64)> = {
            let mut st = tx.prepare_cached(
                "SELECT w.job, w.item, w.trials, w.attempt, w.owner, j.cancel_requested
                 FROM work w JOIN jobs j ON j.id = w.job
                 WHERE w.status = 'running' AND w.lease_until_ms < ?1 ORDER BY w.lease_until_ms LIMIT 16",
            )?;
            st.query_map([now], |r| {
                Ok((
                    r.get(0)?,
                    r.get(1)?,
                    r.get(2)?,
                    r.get(3)?,
                    r.get(4)?,
                    r.get(5)?,
                ))
            })?
            .collect::<std::result::Result<_, _>>()?
        };
        for (job, item, trials, attempt, owner, cancel) in rows {
            if cancel != 0 {
                tx.execute(
                    "UPDATE work SET status = 'cancelled' WHERE job = ?1 AND item = ?2",
                    params![job, item],
                )?;
            } else if attempt >= i64::from(MAX_ATTEMPTS) {
                let reason = expired_reason(item as usize, trials as usize, owner.as_deref());
                tx.execute(
                    "UPDATE work SET status = 'failed', error = ?3 WHERE job = ?1 AND item = ?2",
                    params![job, item, reason],
                )?;
            } else {
                return Ok(Some((job, item, trials, attempt)));
            }
            Self::settle_job(tx, &job, now)?;
        }
        Ok(None)
    }

    pub fn renew(
        &self,
        claim: &Claim,
        lease: Duration,
        progress: Option<&[f64]>,
    ) -> Result<Renewal> {
        let until = now_ms() + lease.as_millis() as i64;
        let progress = progress.map(serde_json::to_string).transpose()?;
        let c = self.conn();
        let n = c.execute(
            "UPDATE work SET lease_until_ms = ?5, progress = COALESCE(?6, progress)
             WHERE job = ?1 AND item = ?2 AND attempt = ?3 AND owner = ?4 AND status = 'running'",
            params![
                claim.job,
                claim.item as i64,
                claim.attempt,
                claim.node,
                until,
                progress
            ],
        )?;
        if n == 0 {
            return Ok(Renewal::Lost);
        }
        let cancel: i64 = c.query_row(
            "SELECT cancel_requested FROM jobs WHERE id = ?1",
            [&claim.job],
            |r| r.get(0),
        )?;
        Ok(Renewal::Held {
            cancel: cancel != 0,
        })
    }

    /// Moves `claim`'s item to `status` if the claim still holds it.
    fn fenced(
        tx: &rusqlite::Transaction<'_>,
        claim: &Claim,
        set: &str,
        a: Option<&str>,
    ) -> Result<bool> {
        let n = tx.execute(
            &format!(
                "UPDATE work SET {set}
                 WHERE job = ?1 AND item = ?2 AND attempt = ?3 AND owner = ?4 AND status = 'running'"
            ),
            params![claim.job, claim.item as i64, claim.attempt, claim.node, a],
        )?;
        Ok(n == 1)
    }

    pub fn finish_trial(&self, claim: &Claim, result: &str) -> Result<bool> {
        let mut c = self.conn();
        let tx = c.transaction_with_behavior(TransactionBehavior::Immediate)?;
        let ok = Self::fenced(
            &tx,
            claim,
            "status = 'done', result = ?5, lease_until_ms = NULL",
            Some(result),
        )?;
        if ok {
            // The last trial done makes the assembly claimable; a job asked to stop meanwhile
            // (its assembly cancelled) ends here, its last trial done.
            tx.execute(
                "UPDATE work SET ready = 1 WHERE job = ?1 AND item = trials AND status = 'queued' AND NOT EXISTS (
                     SELECT 1 FROM work d WHERE d.job = ?1 AND d.item < d.trials AND d.status <> 'done')",
                [&claim.job],
            )?;
            Self::settle_job(&tx, &claim.job, now_ms())?;
        }
        tx.commit()?;
        Ok(ok)
    }

    pub fn end_trial(&self, claim: &Claim, end: &TrialEnd) -> Result<bool> {
        let mut c = self.conn();
        let tx = c.transaction_with_behavior(TransactionBehavior::Immediate)?;
        let ok = match end {
            TrialEnd::Cancelled => Self::fenced(
                &tx,
                claim,
                "status = 'cancelled', lease_until_ms = NULL, error = ?5",
                None,
            )?,
            TrialEnd::Failed(reason) => Self::fenced(
                &tx,
                claim,
                "status = 'failed', lease_until_ms = NULL, error = ?5",
                Some(reason),
            )?,
            // The attempt was not the trial's fault: it does not count.
            TrialEnd::Released => Self::fenced(
                &tx,
                claim,
                "status = 'queued', owner = NULL, lease_until_ms = NULL, progress = NULL, attempt = attempt - 1, error = ?5",
                None,
            )?,
        };
        if ok {
            Self::settle_job(&tx, &claim.job, now_ms())?;
        }
        tx.commit()?;
        Ok(ok)
    }

    pub fn trial_results(&self, job: &str) -> Result<Vec<String>> {
        let c = self.conn();
        let mut st = c.prepare(
            "SELECT w.result FROM work w JOIN jobs j ON j.id = w.job
             WHERE w.job = ?1 AND w.item < j.trials AND w.status = 'done' ORDER BY w.item",
        )?;
        let rows = st.query_map([job], |r| r.get::<_, String>(0))?;
        Ok(rows.collect::<std::result::Result<_, _>>()?)
    }

    pub fn finish_job(
        &self,
        claim: &Claim,
        info: &JobInfo,
        curve: &JobCurve,
        plots: &[(&str, Vec<u8>)],
        policies: &[(PolicyInfo, PlayerPolicy)],
    ) -> Result<bool> {
        let mut c = self.conn();
        let tx = c.transaction_with_behavior(TransactionBehavior::Immediate)?;
        if !Self::fenced(
            &tx,
            claim,
            "status = 'done', lease_until_ms = NULL, error = ?5",
            None,
        )? {
            return Ok(false);
        }
        insert_policies(&tx, policies)?;
        for (name, png) in plots {
            tx.execute(
                "INSERT OR REPLACE INTO job_plots (job, name, png) VALUES (?1, ?2, ?3)",
                params![info.id, name, png],
            )?;
        }
        tx.execute(
            "UPDATE jobs SET status = ?2, info = ?3, curve = ?4, error = ?5, finished_ms = ?6 WHERE id = ?1",
            params![
                info.id,
                info.status.as_str(),
                serde_json::to_string(info)?,
                serde_json::to_string(curve)?,
                info.error,
                info.finished_ms,
            ],
        )?;
        tx.commit()?;
        Ok(true)
    }

    pub fn expire_node(&self, node: &str) -> Result<usize> {
        let c = self.conn();
        let n = c.execute(
            "UPDATE work SET lease_until_ms = 0 WHERE owner = ?1 AND status = 'running'",
            [node],
        )?;
        c.execute(
            "UPDATE live_sessions SET lease_until_ms = 0 WHERE node = ?1",
            [node],
        )?;
        Ok(n)
    }

    // ---- policies ----

    pub fn put_policies(&self, items: &[(PolicyInfo, PlayerPolicy)]) -> Result<()> {
        self.check_space()?;
        let mut c = self.conn();
        let tx = c.transaction()?;
        insert_policies(&tx, items)?;
        tx.commit()?;
        Ok(())
    }

    pub fn put_policy(&self, info: &PolicyInfo, body: &PlayerPolicy) -> Result<()> {
        self.put_policies(std::slice::from_ref(&(info.clone(), body.clone())))
    }

    pub fn policy(&self, id: &str) -> Result<Option<(PolicyInfo, PlayerPolicy)>> {
        let row = self
            .conn()
            .query_row("SELECT info, body FROM policies WHERE id = ?1", [id], |r| {
                Ok((r.get::<_, String>(0)?, r.get::<_, String>(1)?))
            })
            .optional()?;
        row.map(|(i, b)| Ok((serde_json::from_str(&i)?, serde_json::from_str(&b)?)))
            .transpose()
    }

    pub fn policies(&self) -> Result<Vec<PolicyInfo>> {
        let c = self.conn();
        let mut st = c.prepare("SELECT info FROM policies ORDER BY created_ms DESC, id")?;
        let rows = st.query_map([], |r| r.get::<_, String>(0))?;
        rows.map(|r| Ok(serde_json::from_str(&r?)?)).collect()
    }

    /// Deletes a policy and its owner row. Never refused for lack of space: deleting is how
    /// space comes back.
    pub fn delete_policy(&self, id: &str) -> Result<bool> {
        let mut c = self.conn();
        let tx = c.transaction()?;
        let n = tx.execute("DELETE FROM policies WHERE id = ?1", [id])?;
        tx.execute("DELETE FROM owners WHERE kind = 'policy' AND id = ?1", [id])?;
        tx.commit()?;
        Ok(n > 0)
    }

    pub fn set_owner(&self, kind: Owned, ids: &[String], hash: &str) -> Result<()> {
        let mut c = self.conn();
        let tx = c.transaction()?;
        for id in ids {
            tx.execute(
                "INSERT INTO owners (kind, id, token_hash) VALUES (?1, ?2, ?3) ON CONFLICT (kind, id) DO UPDATE SET token_hash = excluded.token_hash",
                params![kind.as_str(), id, hash],
            )?;
        }
        tx.commit()?;
        Ok(())
    }

    pub fn owner(&self, kind: Owned, id: &str) -> Result<Option<String>> {
        Ok(self
            .conn()
            .query_row(
                "SELECT token_hash FROM owners WHERE kind = ?1 AND id = ?2",
                params![kind.as_str(), id],
                |r| r.get(0),
            )
            .optional()?)
    }

    // ---- games ----

    pub fn put_game(&self, record: &GameRecord) -> Result<()> {
        self.put_games(&[record])
            .pop()
            .expect("one outcome per game")
    }

    pub fn put_games(&self, records: &[&GameRecord]) -> Vec<Result<()>> {
        if let Err(e) = self.check_space() {
            return refuse_all(e, records.len());
        }
        let mut outcomes: Vec<Option<Result<()>>> = Vec::with_capacity(records.len());
        let mut batch = Vec::with_capacity(records.len());
        for (k, r) in records.iter().enumerate() {
            match GameRow::of(r) {
                Ok(row) => {
                    batch.push((k as u64, row));
                    outcomes.push(None);
                }
                Err(e) => outcomes.push(Some(Err(e))),
            }
        }
        let written = write_games(&mut self.conn(), &batch);
        for ((k, _), o) in batch.iter().zip(written) {
            outcomes[*k as usize] = Some(o.map_err(StorageError::Grouped));
        }
        outcomes.into_iter().map(|o| o.unwrap_or(Ok(()))).collect()
    }

    pub fn game(&self, id: &str) -> Result<Option<GameRecord>> {
        let s: Option<String> = self
            .conn()
            .query_row("SELECT record FROM games WHERE id = ?1", [id], |r| r.get(0))
            .optional()?;
        s.map(|s| Ok(serde_json::from_str(&s)?)).transpose()
    }

    pub fn games(&self, limit: usize) -> Result<Vec<GameInfo>> {
        let c = self.conn();
        let mut st = c.prepare("SELECT info FROM games ORDER BY finished_ms DESC, id LIMIT ?1")?;
        let rows = st.query_map([limit as i64], |r| r.get::<_, String>(0))?;
        rows.map(|r| Ok(serde_json::from_str(&r?)?)).collect()
    }

    // ---- meta ----

    pub fn default_guards(&self) -> Result<Option<DefaultGuards>> {
        let s: Option<String> = self
            .conn()
            .query_row(
                "SELECT value FROM meta WHERE key = 'default_guards'",
                [],
                |r| r.get(0),
            )
            .optional()?;
        s.map(|s| Ok(serde_json::from_str(&s)?)).transpose()
    }

    pub fn set_default_guards(&self, d: &DefaultGuards) -> Result<()> {
        self.conn().execute(
            "INSERT INTO meta (key, value) VALUES ('default_guards', ?1) ON CONFLICT(key) DO UPDATE SET value = excluded.value",
            [serde_json::to_string(d)?],
        )?;
        Ok(())
    }

    pub fn once(&self, what: &str, node: &str) -> Result<bool> {
        let n = self.conn().execute(
            "INSERT INTO meta (key, value) VALUES (?1, ?2) ON CONFLICT(key) DO NOTHING",
            params![format!("once:{what}"), node],
        )?;
        Ok(n == 1)
    }

    // ---- nodes and sessions ----

    pub fn heartbeat(&self, b: &NodeBeat) -> Result<()> {
        let now = now_ms();
        self.conn().execute(
            "INSERT INTO nodes (name, kind, url, incarnation, started_ms, heartbeat_ms, sessions, trials)
             VALUES (?1, ?2, ?3, ?4, ?5, ?5, ?6, ?7)
             ON CONFLICT(name) DO UPDATE SET kind = excluded.kind, url = excluded.url,
                 started_ms = CASE WHEN nodes.incarnation = excluded.incarnation THEN nodes.started_ms ELSE excluded.started_ms END,
                 incarnation = excluded.incarnation, heartbeat_ms = excluded.heartbeat_ms,
                 sessions = excluded.sessions, trials = excluded.trials",
            params![
                b.name,
                b.kind,
                b.url,
                b.incarnation,
                now,
                b.sessions as i64,
                b.running_trials as i64
            ],
        )?;
        Ok(())
    }

    pub fn nodes(&self) -> Result<Vec<NodeRow>> {
        let now = now_ms();
        let c = self.conn();
        let mut st = c.prepare(
            "SELECT name, kind, url, incarnation, started_ms, heartbeat_ms, sessions, trials FROM nodes ORDER BY name",
        )?;
        let rows = st.query_map([], |r| {
            let heartbeat_ms: i64 = r.get(5)?;
            Ok(NodeRow {
                beat: NodeBeat {
                    name: r.get(0)?,
                    kind: r.get(1)?,
                    url: r.get(2)?,
                    incarnation: r.get(3)?,
                    sessions: r.get::<_, i64>(6)? as u64,
                    running_trials: r.get::<_, i64>(7)? as u64,
                },
                started_ms: r.get(4)?,
                heartbeat_ms,
                age_ms: now - heartbeat_ms,
            })
        })?;
        Ok(rows.collect::<std::result::Result<_, _>>()?)
    }

    pub fn publish_sessions(
        &self,
        node: &str,
        changed: &[SessionRow],
        live: &[String],
        lease: Duration,
    ) -> Result<()> {
        let until = now_ms() + lease.as_millis() as i64;
        let rows: Vec<(String, String)> = changed
            .iter()
            .map(|r| Ok((serde_json::to_string(&r.info)?, r.url.clone())))
            .collect::<Result<_>>()?;
        let mut c = self.conn();
        let tx = c.transaction()?;
        for (r, (info, url)) in changed.iter().zip(&rows) {
            tx.execute(
                "INSERT INTO live_sessions (id, node, url, info, lease_until_ms) VALUES (?1, ?2, ?3, ?4, ?5)
                 ON CONFLICT(id) DO UPDATE SET info = excluded.info, url = excluded.url, lease_until_ms = excluded.lease_until_ms",
                params![r.info.id, node, url, info, until],
            )?;
        }
        let ids: Vec<String> = {
            let mut st = tx.prepare_cached("SELECT id FROM live_sessions WHERE node = ?1")?;
            st.query_map([node], |r| r.get(0))?
                .collect::<std::result::Result<_, _>>()?
        };
        let live: std::collections::HashSet<&str> = live.iter().map(String::as_str).collect();
        for id in ids.iter().filter(|id| !live.contains(id.as_str())) {
            tx.execute("DELETE FROM live_sessions WHERE id = ?1", [id])?;
        }
        tx.execute(
            "UPDATE live_sessions SET lease_until_ms = ?2 WHERE node = ?1",
            params![node, until],
        )?;
        tx.commit()?;
        Ok(())
    }

    fn session_rows(&self, filter: Option<&str>) -> Result<Vec<(SessionRow, bool)>> {
        let now = now_ms();
        let c = self.conn();
        let mut st = c.prepare_cached(
            "SELECT info, url, lease_until_ms < ?1 FROM live_sessions
             WHERE ?2 IS NULL OR id = ?2 ORDER BY id",
        )?;
        let rows = st.query_map(params![now, filter], |r| {
            Ok((
                r.get::<_, String>(0)?,
                r.get::<_, String>(1)?,
                r.get::<_, bool>(2)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (info, url, lost) = row?;
            let info: SessionInfo = serde_json::from_str(&info)?;
            out.push((SessionRow { info, url }, lost));
        }
        Ok(out)
    }

    pub fn prune_sessions(&self, age: Duration) -> Result<usize> {
        Ok(self.conn().execute(
            "DELETE FROM live_sessions WHERE lease_until_ms < ?1",
            [now_ms() - age.as_millis() as i64],
        )?)
    }
}

/// Applies the migrations not applied yet, each in its own transaction.
fn migrate(conn: &mut Connection) -> Result<()> {
    let applied: i64 = conn.pragma_query_value(None, "user_version", |r| r.get(0))?;
    for (k, sql) in MIGRATIONS.iter().enumerate().skip(applied.max(0) as usize) {
        let tx = conn.transaction_with_behavior(TransactionBehavior::Immediate)?;
        tx.execute_batch(sql)?;
        tx.pragma_update(None, "user_version", (k + 1) as i64)?;
        tx.commit()?;
    }
    Ok(())
}

fn insert_policies(
    tx: &rusqlite::Transaction<'_>,
    items: &[(PolicyInfo, PlayerPolicy)],
) -> Result<()> {
    for (info, body) in items {
        tx.execute(
            "INSERT INTO policies (id, created_ms, info, body) VALUES (?1, ?2, ?3, ?4)",
            params![
                info.id,
                info.created_ms,
                serde_json::to_string(info)?,
                serde_json::to_string(body)?
            ],
        )?;
    }
    Ok(())
}

/// The same refusal for each of `n` games.
pub(super) fn refuse_all(e: StorageError, n: usize) -> Vec<Result<()>> {
    let (free, min_free) = match e {
        StorageError::LowSpace { free, min_free } => (free, min_free),
        _ => (0, 0),
    };
    (0..n)
        .map(|_| Err(StorageError::LowSpace { free, min_free }))
        .collect()
}

/// Writes `batch` in one transaction; a row that fails (its statement is undone, the others
/// stay) gets its own error; a failed commit fails them all.
fn write_games(
    conn: &mut Connection,
    batch: &[(u64, GameRow)],
) -> Vec<std::result::Result<(), String>> {
    let all = |e: rusqlite::Error| vec![Err(e.to_string()); batch.len()];
    let tx = match conn.transaction() {
        Ok(tx) => tx,
        Err(e) => return all(e),
    };
    let outcomes: Vec<_> = batch
        .iter()
        .map(|(_, g)| {
            tx.execute(
                "INSERT INTO games (id, finished_ms, info, record, bytes) VALUES (?1, ?2, ?3, ?4, ?5)",
                params![g.id, g.finished_ms, g.info, g.record, g.bytes()],
            )
            .map(|_| ())
            .map_err(|e| e.to_string())
        })
        .collect();
    match tx.commit() {
        Ok(()) => outcomes,
        Err(e) => all(e),
    }
}

/// The embedded engine behind the async [`Store`] trait: each call runs on tokio's blocking
/// pool.
#[derive(Clone)]
pub struct SqliteStore {
    db: Arc<SqliteDb>,
}

impl SqliteStore {
    pub async fn open(dir: &Path) -> Result<Self> {
        let dir = dir.to_owned();
        let db = tokio::task::spawn_blocking(move || SqliteDb::open(&dir))
            .await
            .map_err(|e| StorageError::Task(e.to_string()))??;
        Ok(Self { db: Arc::new(db) })
    }

    /// The blocking database, for tests and tools.
    pub fn db(&self) -> &Arc<SqliteDb> {
        &self.db
    }

    pub fn set_min_free(&self, bytes: u64) {
        self.db.set_min_free(bytes);
    }

    async fn run<T: Send + 'static>(
        &self,
        f: impl FnOnce(&SqliteDb) -> Result<T> + Send + 'static,
    ) -> Result<T> {
        let db = self.db.clone();
        tokio::task::spawn_blocking(move || f(&db))
            .await
            .map_err(|e| StorageError::Task(e.to_string()))?
    }
}

#[async_trait]
impl Store for SqliteStore {
    fn engine(&self) -> &'static str {
        "sqlite"
    }

    fn check_space(&self) -> Result<u64> {
        self.db.check_space()
    }

    fn min_free(&self) -> u64 {
        self.db.min_free()
    }

    async fn totals(&self) -> Result<Totals> {
        self.run(|d| d.totals()).await
    }

    async fn is_empty(&self) -> Result<bool> {
        self.run(|d| d.is_empty()).await
    }

    async fn prune_games(&self, rule: Retention) -> Result<usize> {
        self.run(move |d| d.prune_games(rule, now_ms())).await
    }

    async fn put_job(&self, row: &JobRow) -> Result<()> {
        let row = row.clone();
        self.run(move |d| d.put_job(&row)).await
    }

    async fn job(&self, id: &str) -> Result<Option<JobRow>> {
        let id = id.to_owned();
        self.run(move |d| d.job(&id)).await
    }

    async fn jobs(&self) -> Result<Vec<JobInfo>> {
        self.run(|d| d.jobs()).await
    }

    async fn jobs_page(&self, limit: usize, before: Option<&str>) -> Result<Vec<JobInfo>> {
        let before = before.map(str::to_owned);
        self.run(move |d| d.jobs_page(limit, before.as_deref()))
            .await
    }

    async fn set_owner(&self, kind: Owned, ids: &[String], hash: &str) -> Result<()> {
        let (ids, hash) = (ids.to_vec(), hash.to_owned());
        self.run(move |d| d.set_owner(kind, &ids, &hash)).await
    }

    async fn owner(&self, kind: Owned, id: &str) -> Result<Option<String>> {
        let id = id.to_owned();
        self.run(move |d| d.owner(kind, &id)).await
    }

    async fn job_curve(&self, id: &str) -> Result<Option<JobCurve>> {
        let id = id.to_owned();
        self.run(move |d| d.job_curve(&id)).await
    }

    async fn job_plot(&self, id: &str, name: &str) -> Result<Option<Vec<u8>>> {
        let (id, name) = (id.to_owned(), name.to_owned());
        self.run(move |d| d.job_plot(&id, &name)).await
    }

    async fn cancel_job(&self, id: &str) -> Result<Option<JobInfo>> {
        let id = id.to_owned();
        self.run(move |d| d.cancel_job(&id)).await
    }

    async fn fail_job(&self, id: &str, reason: &str) -> Result<()> {
        let (id, reason) = (id.to_owned(), reason.to_owned());
        self.run(move |d| d.fail_job(&id, &reason)).await
    }

    async fn claim(&self, node: &str, lease: Duration) -> Result<Option<Claim>> {
        let node = node.to_owned();
        self.run(move |d| d.claim(&node, lease)).await
    }

    async fn renew(
        &self,
        claim: &Claim,
        lease: Duration,
        progress: Option<&[f64]>,
    ) -> Result<Renewal> {
        let (claim, progress) = (claim.clone(), progress.map(<[f64]>::to_vec));
        self.run(move |d| d.renew(&claim, lease, progress.as_deref()))
            .await
    }

    async fn finish_trial(&self, claim: &Claim, result: &str) -> Result<bool> {
        let (claim, result) = (claim.clone(), result.to_owned());
        self.run(move |d| d.finish_trial(&claim, &result)).await
    }

    async fn end_trial(&self, claim: &Claim, end: &TrialEnd) -> Result<bool> {
        let (claim, end) = (claim.clone(), end.clone());
        self.run(move |d| d.end_trial(&claim, &end)).await
    }

    async fn trial_results(&self, job: &str) -> Result<Vec<String>> {
        let job = job.to_owned();
        self.run(move |d| d.trial_results(&job)).await
    }

    async fn finish_job(
        &self,
        claim: &Claim,
        info: &JobInfo,
        curve: &JobCurve,
        plots: &[(&str, Vec<u8>)],
        policies: &[(PolicyInfo, PlayerPolicy)],
    ) -> Result<bool> {
        let (claim, info, curve, policies) = (
            claim.clone(),
            info.clone(),
            curve.clone(),
            policies.to_vec(),
        );
        let plots: Vec<(String, Vec<u8>)> = plots
            .iter()
            .map(|(n, p)| ((*n).to_owned(), p.clone()))
            .collect();
        self.run(move |d| {
            let refs: Vec<(&str, Vec<u8>)> =
                plots.iter().map(|(n, p)| (n.as_str(), p.clone())).collect();
            d.finish_job(&claim, &info, &curve, &refs, &policies)
        })
        .await
    }

    async fn expire_node(&self, node: &str) -> Result<usize> {
        let node = node.to_owned();
        self.run(move |d| d.expire_node(&node)).await
    }

    async fn put_policies(&self, items: &[(PolicyInfo, PlayerPolicy)]) -> Result<()> {
        let items = items.to_vec();
        self.run(move |d| d.put_policies(&items)).await
    }

    async fn policy(&self, id: &str) -> Result<Option<(PolicyInfo, PlayerPolicy)>> {
        let id = id.to_owned();
        self.run(move |d| d.policy(&id)).await
    }

    async fn policies(&self) -> Result<Vec<PolicyInfo>> {
        self.run(|d| d.policies()).await
    }

    async fn delete_policy(&self, id: &str) -> Result<bool> {
        let id = id.to_owned();
        self.run(move |d| d.delete_policy(&id)).await
    }

    async fn put_games(&self, records: Vec<Arc<GameRecord>>) -> Vec<Result<()>> {
        let n = records.len();
        self.run(move |d| {
            let refs: Vec<&GameRecord> = records.iter().map(|g| &**g).collect();
            Ok(d.put_games(&refs))
        })
        .await
        .unwrap_or_else(|e| {
            let msg = e.to_string();
            (0..n)
                .map(|_| Err(StorageError::Task(msg.clone())))
                .collect()
        })
    }

    async fn game(&self, id: &str) -> Result<Option<GameRecord>> {
        let id = id.to_owned();
        self.run(move |d| d.game(&id)).await
    }

    async fn games(&self, limit: usize) -> Result<Vec<GameInfo>> {
        self.run(move |d| d.games(limit)).await
    }

    async fn default_guards(&self) -> Result<Option<DefaultGuards>> {
        self.run(|d| d.default_guards()).await
    }

    async fn set_default_guards(&self, g: &DefaultGuards) -> Result<()> {
        let g = g.clone();
        self.run(move |d| d.set_default_guards(&g)).await
    }

    async fn once(&self, what: &str, node: &str) -> Result<bool> {
        let (what, node) = (what.to_owned(), node.to_owned());
        self.run(move |d| d.once(&what, &node)).await
    }

    async fn heartbeat(&self, beat: &NodeBeat) -> Result<()> {
        let beat = beat.clone();
        self.run(move |d| d.heartbeat(&beat)).await
    }

    async fn nodes(&self) -> Result<Vec<NodeRow>> {
        self.run(|d| d.nodes()).await
    }

    async fn publish_sessions(
        &self,
        node: &str,
        changed: &[SessionRow],
        live: &[String],
        lease: Duration,
    ) -> Result<()> {
        let (node, changed, live) = (node.to_owned(), changed.to_vec(), live.to_vec());
        self.run(move |d| d.publish_sessions(&node, &changed, &live, lease))
            .await
    }

    async fn sessions(&self) -> Result<Vec<(SessionRow, bool)>> {
        self.run(|d| d.session_rows(None)).await
    }

    async fn session(&self, id: &str) -> Result<Option<(SessionRow, bool)>> {
        let id = id.to_owned();
        self.run(move |d| Ok(d.session_rows(Some(&id))?.pop()))
            .await
    }

    async fn prune_sessions(&self, age: Duration) -> Result<usize> {
        self.run(move |d| d.prune_sessions(age)).await
    }
}

#[cfg(test)]
mod tests {
    use proto::Role;

    use super::*;

    fn job(id: &str, status: JobStatus) -> JobRow {
        let mut row = JobRow::queued(id, 1, 2);
        row.info.status = status;
        row
    }

    #[test]
    fn rows_survive_reopening() {
        let dir = tempfile::tempdir().unwrap();
        {
            let s = SqliteDb::open(dir.path()).unwrap();
            assert!(s.is_empty().unwrap());
            s.put_job(&job("j-1", JobStatus::Queued)).unwrap();
            let info = PolicyInfo {
                id: "p-1".into(),
                role: Role::Guard,
                slot: 0,
                scenario: "paper-two-guards".into(),
                job: None,
                trial: None,
                payoff: None,
                source: proto::api::PolicySource::Upload,
                parent: None,
                claimed: false,
                rules: 2,
                created_ms: 5,
            };
            let body = PlayerPolicy {
                slot: 0,
                role: Role::Guard,
                inputs: vec![],
                frame: None,
                teacher: None,
                actor: vec![1.0, 2.0],
                critic: vec![0.0, 0.0],
            };
            s.put_policy(&info, &body).unwrap();
        }
        let s = SqliteDb::open(dir.path()).unwrap();
        assert_eq!(s.integrity_check().unwrap(), "ok");
        assert!(!s.is_empty().unwrap());
        // A job of this schema keeps its work items across a restart: it is still queued, with
        // its one trial waiting for a claim.
        let j = s.job("j-1").unwrap().unwrap();
        assert_eq!(j.info.status, JobStatus::Queued);
        assert_eq!(j.info.trial_states.len(), 1);
        assert_eq!(s.jobs().unwrap().len(), 1);
        let (p, b) = s.policy("p-1").unwrap().unwrap();
        assert_eq!(p.source, proto::api::PolicySource::Upload);
        assert_eq!(b.actor, vec![1.0, 2.0]);
        assert!(s.delete_policy("p-1").unwrap());
        assert!(!s.delete_policy("p-1").unwrap());
        assert!(s.policy("p-1").unwrap().is_none());
    }

    #[test]
    fn a_database_from_before_work_items_migrates_and_its_unfinished_jobs_are_interrupted() {
        let dir = tempfile::tempdir().unwrap();
        {
            // The schema of the time, with a running job in it.
            let c = Connection::open(dir.path().join("territory.db")).unwrap();
            c.execute_batch(MIGRATIONS[0]).unwrap();
            let row = job("j-old", JobStatus::Running);
            c.execute(
                "INSERT INTO jobs (id, status, created_ms, info, request, scenario) VALUES (?1, 'running', 1, ?2, ?3, ?4)",
                params![
                    row.info.id,
                    serde_json::to_string(&row.info).unwrap(),
                    serde_json::to_string(&row.request).unwrap(),
                    serde_json::to_string(&row.scenario).unwrap()
                ],
            )
            .unwrap();
        }
        let s = SqliteDb::open(dir.path()).unwrap();
        let j = s.job("j-old").unwrap().unwrap();
        assert_eq!(j.info.status, JobStatus::Interrupted);
        assert!(j.info.error.unwrap().contains("stopped"));
        assert!(s.claim("n", Duration::from_secs(1)).unwrap().is_none());
    }

    fn game(id: &str, finished_ms: i64) -> GameRecord {
        GameRecord {
            info: GameInfo {
                id: id.into(),
                session: "s-1".into(),
                scenario: "paper-two-guards".into(),
                players: vec![],
                outcome: proto::Outcome::Captured,
                payoff: 4.5,
                optimal_payoff: 5.17,
                time: 1.0,
                steps: 2,
                finished_ms,
            },
            scenario: crate::game::builtin("paper-two-guards").unwrap(),
            trajectory: proto::api::TrajectoryData {
                dt: 0.01,
                frames: vec![vec![[1.0, 2.0, 0.5, 1.0]; 3]; 2],
            },
        }
    }

    #[test]
    fn a_batch_of_games_is_one_transaction_in_which_a_failing_row_fails_alone() {
        let dir = tempfile::tempdir().unwrap();
        let s = SqliteDb::open(dir.path()).unwrap();
        s.put_game(&game("g-dup", 0)).unwrap();
        // 160 games, one of whose ids is taken: only that row fails.
        let records: Vec<GameRecord> = (0..160)
            .map(|k| {
                let id = if k == 75 {
                    "g-dup".to_owned()
                } else {
                    format!("g-{k}")
                };
                game(&id, k)
            })
            .collect();
        let refs: Vec<&GameRecord> = records.iter().collect();
        let outcomes = s.put_games(&refs);
        assert_eq!(outcomes.len(), 160);
        for (k, o) in outcomes.iter().enumerate() {
            assert_eq!(o.is_ok(), k != 75, "game {k}: {o:?}");
        }
        assert_eq!(s.games(1000).unwrap().len(), 1 + 159);
        assert_eq!(s.game("g-34").unwrap().unwrap(), game("g-34", 34));
    }

    #[test]
    fn retention_keeps_the_newest_games_and_none_too_old() {
        let dir = tempfile::tempdir().unwrap();
        let s = SqliteDb::open(dir.path()).unwrap();
        for k in 0..10 {
            s.put_game(&game(&format!("g-{k}"), 1000 + k)).unwrap();
        }
        // Older than 5 ms at 1009: games finished before 1004 go; then the newest 4 stay.
        let rule = Retention {
            keep: 4,
            max_age_ms: 5,
            max_bytes: u64::MAX,
        };
        assert_eq!(s.prune_games(rule, 1009).unwrap(), 6);
        let ids: Vec<String> = s.games(100).unwrap().into_iter().map(|g| g.id).collect();
        assert_eq!(ids, ["g-9", "g-8", "g-7", "g-6"]);
        assert_eq!(s.totals().unwrap().games, 4);
        assert_eq!(s.prune_games(rule, 1009).unwrap(), 0);
    }

    #[test]
    fn retention_by_bytes_keeps_the_newest_games_that_fit() {
        let dir = tempfile::tempdir().unwrap();
        let s = SqliteDb::open(dir.path()).unwrap();
        for k in 0..10 {
            s.put_game(&game(&format!("g-{k}"), 1000 + k)).unwrap();
        }
        let one: i64 = s
            .conn()
            .query_row("SELECT bytes FROM games WHERE id = 'g-0'", [], |r| r.get(0))
            .unwrap();
        assert!(one > 100, "a game's bytes are counted: {one}");
        // Room for three games and a half: the newest three stay.
        let rule = Retention {
            keep: 100,
            max_age_ms: i64::MAX,
            max_bytes: (one as u64) * 7 / 2,
        };
        assert_eq!(s.prune_games(rule, 1009).unwrap(), 7);
        let ids: Vec<String> = s.games(100).unwrap().into_iter().map(|g| g.id).collect();
        assert_eq!(ids, ["g-9", "g-8", "g-7"]);
        assert_eq!(s.prune_games(rule, 1009).unwrap(), 0);
    }

    #[test]
    fn writes_clients_ask_for_are_refused_while_space_is_low() {
        let dir = tempfile::tempdir().unwrap();
        let s = SqliteDb::open(dir.path()).unwrap();
        s.put_game(&game("g-1", 1)).unwrap();
        // No disk has this much free: every client write is refused, and nothing is written.
        s.set_min_free(u64::MAX);
        let e = s.put_game(&game("g-2", 2)).unwrap_err();
        assert!(matches!(e, StorageError::LowSpace { .. }), "{e}");
        assert!(matches!(
            s.put_job(&job("j-1", JobStatus::Queued)).unwrap_err(),
            StorageError::LowSpace { .. }
        ));
        assert_eq!(
            s.totals().unwrap(),
            Totals {
                jobs: 0,
                policies: 0,
                games: 1,
                queued: 0,
            }
        );
        s.set_min_free(0);
        s.put_game(&game("g-2", 2)).unwrap();
    }
}
