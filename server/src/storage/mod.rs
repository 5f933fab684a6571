//! SQLite storage (rusqlite, WAL) for jobs, policies, games and job plots, in one file under the
//! data directory.
//!
//! Every write is one transaction with `synchronous = FULL`, so what a call returned `Ok` for is
//! on disk before the API reports it: a `kill -9` loses nothing that was reported stored. Games,
//! which end many at a time, are written in batches by the sessions' one storage writer
//! ([`StoreWriter`]): one transaction (one sync to disk) per batch, each game answered on its
//! own once its batch is committed. The rows keep their API shape as JSON (`proto` types) beside the columns that queries need. The
//! calls are blocking; async callers run them on `spawn_blocking`.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

use proto::api::{DefaultGuards, GameInfo, GameRecord, JobCurve, JobInfo, JobStatus, PolicyInfo};
use proto::{PlayerPolicy, ScenarioSpec};
use rusqlite::{Connection, OptionalExtension, params};

use crate::budget::FreeSpace;

/// Free bytes the data directory keeps in reserve by default: writes that clients ask for are
/// refused below it (a job's own bookkeeping still goes through).
pub const DEFAULT_MIN_FREE: u64 = 256 * 1024 * 1024;

/// A storage failure.
#[derive(Debug, thiserror::Error)]
pub enum StorageError {
    /// SQLite refused an operation.
    #[error("database error: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// A stored document no longer parses (a corrupted or foreign database).
    #[error("stored data is corrupt: {0}")]
    Corrupt(#[from] serde_json::Error),
    /// Writing one game of a batch failed (the message is SQLite's).
    #[error("database error: {0}")]
    Grouped(String),
    /// The data directory is low on space: writes are refused until some is freed.
    #[error(
        "the data directory has {free} bytes free, under the {min_free} this server keeps in reserve; try again later"
    )]
    LowSpace { free: u64, min_free: u64 },
    /// The data directory could not be created.
    #[error("cannot use data directory {path}: {source}")]
    Dir {
        path: PathBuf,
        source: std::io::Error,
    },
}

pub type Result<T> = std::result::Result<T, StorageError>;

mod writer;
pub use writer::{QueueFull, StoreWriter};

/// The database.
pub struct Storage {
    conn: Mutex<Connection>,
    path: PathBuf,
    dir: PathBuf,
    space: Mutex<FreeSpace>,
}

/// What is stored, in rows, for `/health`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Totals {
    pub jobs: u64,
    pub policies: u64,
    pub games: u64,
}

/// How long finished games are kept: the newest `keep` at most, none older than `max_age_ms`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Retention {
    pub keep: u64,
    pub max_age_ms: i64,
}

/// A game's columns, serialized before any lock is taken.
struct GameRow {
    id: String,
    finished_ms: i64,
    info: String,
    record: String,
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

const SCHEMA: &str = "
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
";

/// A job row: its API view, the request that made it (to run or restart it) and its scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct JobRow {
    pub info: JobInfo,
    pub request: proto::api::CreateJob,
    pub scenario: ScenarioSpec,
}

impl Storage {
    /// Opens (creating if needed) `territory.db` in `dir`.
    pub fn open(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|source| StorageError::Dir {
            path: dir.to_owned(),
            source,
        })?;
        let path = dir.join("territory.db");
        let conn = Connection::open(&path)?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "FULL")?;
        conn.pragma_update(None, "foreign_keys", "ON")?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        conn.execute_batch(SCHEMA)?;
        Ok(Self {
            conn: Mutex::new(conn),
            path,
            dir: dir.to_owned(),
            space: Mutex::new(FreeSpace::new(
                DEFAULT_MIN_FREE,
                std::time::Duration::from_secs(1),
            )),
        })
    }

    /// Sets the free bytes kept in reserve (see [`Storage::check_space`]).
    pub fn set_min_free(&self, bytes: u64) {
        *self.space.lock().unwrap_or_else(|e| e.into_inner()) =
            FreeSpace::new(bytes, std::time::Duration::from_secs(1));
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

    /// The free bytes kept in reserve.
    pub fn min_free(&self) -> u64 {
        self.space
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .min_free()
    }

    /// Rows stored, by kind.
    pub fn totals(&self) -> Result<Totals> {
        let c = self.conn();
        let (jobs, policies, games): (i64, i64, i64) = c.query_row(
            "SELECT (SELECT COUNT(*) FROM jobs), (SELECT COUNT(*) FROM policies), (SELECT COUNT(*) FROM games)",
            [],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
        )?;
        Ok(Totals {
            jobs: jobs as u64,
            policies: policies as u64,
            games: games as u64,
        })
    }

    /// Deletes the games that `rule` no longer keeps, as of `now_ms`; returns how many.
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
        Ok(old + over)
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

    /// Whether nothing has ever been stored (a first start).
    pub fn is_empty(&self) -> Result<bool> {
        let c = self.conn();
        let n: i64 = c.query_row(
            "SELECT (SELECT COUNT(*) FROM jobs) + (SELECT COUNT(*) FROM policies) + (SELECT COUNT(*) FROM games) + (SELECT COUNT(*) FROM meta)",
            [],
            |r| r.get(0),
        )?;
        Ok(n == 0)
    }

    // ---- jobs ----

    /// Stores a new job (refused while the data directory is low on space).
    pub fn put_job(&self, row: &JobRow) -> Result<()> {
        self.check_space()?;
        self.conn().execute(
            "INSERT INTO jobs (id, status, created_ms, info, request, scenario) VALUES (?1, ?2, ?3, ?4, ?5, ?6)
             ON CONFLICT(id) DO UPDATE SET status = excluded.status, info = excluded.info",
            params![
                row.info.id,
                row.info.status.as_str(),
                row.info.created_ms,
                serde_json::to_string(&row.info)?,
                serde_json::to_string(&row.request)?,
                serde_json::to_string(&row.scenario)?
            ],
        )?;
        Ok(())
    }

    /// Updates a job's API view (status, progress, summary).
    pub fn update_job(&self, info: &JobInfo) -> Result<()> {
        self.conn().execute(
            "UPDATE jobs SET status = ?2, info = ?3 WHERE id = ?1",
            params![info.id, info.status.as_str(), serde_json::to_string(info)?],
        )?;
        Ok(())
    }

    /// Stores a finished job's results in one transaction: its final view, curve, plots and the
    /// policies it learned.
    pub fn finish_job(
        &self,
        info: &JobInfo,
        curve: &JobCurve,
        plots: &[(&str, Vec<u8>)],
        policies: &[(PolicyInfo, PlayerPolicy)],
    ) -> Result<()> {
        let mut c = self.conn();
        let tx = c.transaction()?;
        for (p, body) in policies {
            tx.execute(
                "INSERT INTO policies (id, created_ms, info, body) VALUES (?1, ?2, ?3, ?4)",
                params![
                    p.id,
                    p.created_ms,
                    serde_json::to_string(p)?,
                    serde_json::to_string(body)?
                ],
            )?;
        }
        for (name, png) in plots {
            tx.execute(
                "INSERT OR REPLACE INTO job_plots (job, name, png) VALUES (?1, ?2, ?3)",
                params![info.id, name, png],
            )?;
        }
        tx.execute(
            "UPDATE jobs SET status = ?2, info = ?3, curve = ?4 WHERE id = ?1",
            params![
                info.id,
                info.status.as_str(),
                serde_json::to_string(info)?,
                serde_json::to_string(curve)?
            ],
        )?;
        tx.commit()?;
        Ok(())
    }

    pub fn job(&self, id: &str) -> Result<Option<JobRow>> {
        let c = self.conn();
        let row = c
            .query_row(
                "SELECT info, request, scenario FROM jobs WHERE id = ?1",
                [id],
                |r| {
                    Ok((
                        r.get::<_, String>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, String>(2)?,
                    ))
                },
            )
            .optional()?;
        row.map(|(i, q, s)| {
            Ok(JobRow {
                info: serde_json::from_str(&i)?,
                request: serde_json::from_str(&q)?,
                scenario: serde_json::from_str(&s)?,
            })
        })
        .transpose()
    }

    /// Every job, newest first.
    pub fn jobs(&self) -> Result<Vec<JobInfo>> {
        let c = self.conn();
        let mut st = c.prepare("SELECT info FROM jobs ORDER BY created_ms DESC, id")?;
        let rows = st.query_map([], |r| r.get::<_, String>(0))?;
        rows.map(|r| Ok(serde_json::from_str(&r?)?)).collect()
    }

    /// The stored curve of a finished job.
    pub fn job_curve(&self, id: &str) -> Result<Option<JobCurve>> {
        let c = self.conn();
        let s: Option<Option<String>> = c
            .query_row("SELECT curve FROM jobs WHERE id = ?1", [id], |r| r.get(0))
            .optional()?;
        s.flatten()
            .map(|s| Ok(serde_json::from_str(&s)?))
            .transpose()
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

    /// Marks every job that was queued or running as interrupted (at start-up, after a stop or
    /// crash); returns how many.
    pub fn interrupt_unfinished(&self, reason: &str, now_ms: i64) -> Result<usize> {
        let mut c = self.conn();
        let tx = c.transaction()?;
        let rows: Vec<String> = {
            let mut st =
                tx.prepare("SELECT info FROM jobs WHERE status IN ('queued', 'running')")?;
            st.query_map([], |r| r.get::<_, String>(0))?
                .collect::<std::result::Result<_, _>>()?
        };
        for text in &rows {
            let mut info: JobInfo = serde_json::from_str(text)?;
            info.status = JobStatus::Interrupted;
            info.error = Some(reason.to_owned());
            info.finished_ms = Some(now_ms);
            tx.execute(
                "UPDATE jobs SET status = ?2, info = ?3 WHERE id = ?1",
                params![info.id, info.status.as_str(), serde_json::to_string(&info)?],
            )?;
        }
        tx.commit()?;
        Ok(rows.len())
    }

    // ---- policies ----

    pub fn put_policy(&self, info: &PolicyInfo, body: &PlayerPolicy) -> Result<()> {
        self.put_policies(std::slice::from_ref(&(info.clone(), body.clone())))
    }

    /// Several policies in one transaction (refused while the data directory is low on space;
    /// a finished job's policies go through [`Storage::finish_job`], which is not).
    pub fn put_policies(&self, items: &[(PolicyInfo, PlayerPolicy)]) -> Result<()> {
        self.check_space()?;
        let mut c = self.conn();
        let tx = c.transaction()?;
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
        tx.commit()?;
        Ok(())
    }

    pub fn policy(&self, id: &str) -> Result<Option<(PolicyInfo, PlayerPolicy)>> {
        let c = self.conn();
        let row = c
            .query_row("SELECT info, body FROM policies WHERE id = ?1", [id], |r| {
                Ok((r.get::<_, String>(0)?, r.get::<_, String>(1)?))
            })
            .optional()?;
        row.map(|(i, b)| Ok((serde_json::from_str(&i)?, serde_json::from_str(&b)?)))
            .transpose()
    }

    /// Every policy, newest first.
    pub fn policies(&self) -> Result<Vec<PolicyInfo>> {
        let c = self.conn();
        let mut st = c.prepare("SELECT info FROM policies ORDER BY created_ms DESC, id")?;
        let rows = st.query_map([], |r| r.get::<_, String>(0))?;
        rows.map(|r| Ok(serde_json::from_str(&r?)?)).collect()
    }

    /// Deletes a policy; false if there was none.
    pub fn delete_policy(&self, id: &str) -> Result<bool> {
        Ok(self
            .conn()
            .execute("DELETE FROM policies WHERE id = ?1", [id])?
            > 0)
    }

    // ---- games ----

    /// Stores one finished game; returns once it is on disk.
    pub fn put_game(&self, record: &GameRecord) -> Result<()> {
        self.put_games(&[record])
            .pop()
            .expect("one outcome per game")
    }

    /// Stores several finished games in one transaction (one sync to disk); one outcome per
    /// game, in order (a failing row fails alone). Refused whole while space is low.
    pub fn put_games(&self, records: &[&GameRecord]) -> Vec<Result<()>> {
        if let Err(e) = self.check_space() {
            let (free, min_free) = match e {
                StorageError::LowSpace { free, min_free } => (free, min_free),
                _ => (0, 0),
            };
            return records
                .iter()
                .map(|_| Err(StorageError::LowSpace { free, min_free }))
                .collect();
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
        let c = self.conn();
        let s: Option<String> = c
            .query_row("SELECT record FROM games WHERE id = ?1", [id], |r| r.get(0))
            .optional()?;
        s.map(|s| Ok(serde_json::from_str(&s)?)).transpose()
    }

    /// The newest `limit` games, newest first.
    pub fn games(&self, limit: usize) -> Result<Vec<GameInfo>> {
        let c = self.conn();
        let mut st = c.prepare("SELECT info FROM games ORDER BY finished_ms DESC, id LIMIT ?1")?;
        let rows = st.query_map([limit as i64], |r| r.get::<_, String>(0))?;
        rows.map(|r| Ok(serde_json::from_str(&r?)?)).collect()
    }

    // ---- meta ----

    pub fn default_guards(&self) -> Result<Option<DefaultGuards>> {
        let c = self.conn();
        let s: Option<String> = c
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
                "INSERT INTO games (id, finished_ms, info, record) VALUES (?1, ?2, ?3, ?4)",
                params![g.id, g.finished_ms, g.info, g.record],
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

#[cfg(test)]
mod tests {
    use proto::Role;
    use proto::api::{CreateJob, JobProgress, ScenarioRef};

    use super::*;

    fn job(id: &str, status: JobStatus) -> JobRow {
        JobRow {
            info: JobInfo {
                id: id.into(),
                label: None,
                status,
                scenario: "paper-two-guards".into(),
                trials: 1,
                epochs: 2,
                seed: 3,
                overrides: vec![],
                progress: JobProgress {
                    epochs_done: 0,
                    epochs_total: 2,
                    mean_payoff: None,
                },
                error: None,
                created_ms: 1,
                started_ms: None,
                finished_ms: None,
                summary: None,
                policies: vec![],
            },
            request: CreateJob {
                scenario: ScenarioRef::Name("paper-two-guards".into()),
                trials: 1,
                epochs: 2,
                seed: 3,
                overrides: vec![],
                guards: None,
                invader: None,
                slots: None,
                label: None,
            },
            scenario: crate::game::builtin("paper-two-guards").unwrap(),
        }
    }

    #[test]
    fn rows_survive_reopening_and_unfinished_jobs_become_interrupted() {
        let dir = tempfile::tempdir().unwrap();
        {
            let s = Storage::open(dir.path()).unwrap();
            assert!(s.is_empty().unwrap());
            s.put_job(&job("j-1", JobStatus::Running)).unwrap();
            s.put_job(&job("j-2", JobStatus::Succeeded)).unwrap();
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
                rules: 2,
                created_ms: 5,
            };
            let body = PlayerPolicy {
                slot: 0,
                role: Role::Guard,
                inputs: vec![],
                actor: vec![1.0, 2.0],
                critic: vec![0.0, 0.0],
            };
            s.put_policy(&info, &body).unwrap();
        }
        let s = Storage::open(dir.path()).unwrap();
        assert_eq!(s.integrity_check().unwrap(), "ok");
        assert!(!s.is_empty().unwrap());
        assert_eq!(s.interrupt_unfinished("stopped", 9).unwrap(), 1);
        let j = s.job("j-1").unwrap().unwrap();
        assert_eq!(j.info.status, JobStatus::Interrupted);
        assert_eq!(j.info.error.as_deref(), Some("stopped"));
        assert_eq!(
            s.job("j-2").unwrap().unwrap().info.status,
            JobStatus::Succeeded
        );
        assert_eq!(s.jobs().unwrap().len(), 2);
        let (p, b) = s.policy("p-1").unwrap().unwrap();
        assert_eq!(p.source, proto::api::PolicySource::Upload);
        assert_eq!(b.actor, vec![1.0, 2.0]);
        assert!(s.delete_policy("p-1").unwrap());
        assert!(!s.delete_policy("p-1").unwrap());
        assert!(s.policy("p-1").unwrap().is_none());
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
        let s = Storage::open(dir.path()).unwrap();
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
        let s = Storage::open(dir.path()).unwrap();
        for k in 0..10 {
            s.put_game(&game(&format!("g-{k}"), 1000 + k)).unwrap();
        }
        // Older than 5 ms at 1009: games finished before 1004 go; then the newest 4 stay.
        let rule = Retention {
            keep: 4,
            max_age_ms: 5,
        };
        assert_eq!(s.prune_games(rule, 1009).unwrap(), 6);
        let ids: Vec<String> = s.games(100).unwrap().into_iter().map(|g| g.id).collect();
        assert_eq!(ids, ["g-9", "g-8", "g-7", "g-6"]);
        assert_eq!(s.totals().unwrap().games, 4);
        assert_eq!(s.prune_games(rule, 1009).unwrap(), 0);
    }

    #[test]
    fn writes_clients_ask_for_are_refused_while_space_is_low() {
        let dir = tempfile::tempdir().unwrap();
        let s = Storage::open(dir.path()).unwrap();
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
                games: 1
            }
        );
        s.set_min_free(0);
        s.put_game(&game("g-2", 2)).unwrap();
    }
}
