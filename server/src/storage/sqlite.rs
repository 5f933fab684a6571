//! The embedded engine: SQLite (rusqlite, WAL) in one file under the data directory.
//!
//! Every write is one transaction with `synchronous = FULL`, so what a call returned `Ok` for is
//! on disk before the API reports it: a `kill -9` loses nothing that was reported stored.
//! Writes go through one connection, in turn; each takes SQLite's write lock at its start
//! (`BEGIN IMMEDIATE`), which serializes claimers as `FOR UPDATE SKIP LOCKED` does on
//! PostgreSQL. Reads go through a small pool of other connections (r2d2): in WAL mode a reader
//! sees the last commit and never waits for the writer, so a long batch of games holds up no
//! listing. Each call is one closure run on tokio's blocking pool with a reader or with the
//! writer ([`SqliteStore::read`], [`SqliteStore::write`]); what the engines share is in `rules`
//! and `sql`.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use async_trait::async_trait;
use proto::PlayerPolicy;
use proto::api::{
    DefaultGuards, GameInfo, GameRecord, JobCurve, JobInfo, PolicyInfo, SessionInfo, TrialState,
};
use r2d2_sqlite::SqliteConnectionManager;
use rusqlite::{Connection, OptionalExtension, Transaction, TransactionBehavior, params};

use super::rules::{
    self, Expiry, JobColumns, QueueLimits, Transition, WorkStatus, claim_of, curve_of, fail_all,
    job_status, live_view, on_expiry, refuse_all, settle, trial_state,
};
use super::{
    Claim, Cluster, JobRow, NodeBeat, NodeRow, Owned, Renewal, Result, Retention, Rows, SessionRow,
    StorageError, Totals, TrialEnd, Work, sql,
};
use crate::budget::FreeSpace;
use crate::ids::now_ms;

/// Reader connections at most. Reads are short (a row or a page of rows); four let listings,
/// the job views and `/health` proceed together on two cores while the writer commits.
const READERS: u32 = 4;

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
    // Who queued a job, for its share of the queue.
    "
ALTER TABLE jobs ADD COLUMN address TEXT;
",
    // A policy's stored bytes, which the store's total (--policies-max-mb) sums.
    "
ALTER TABLE policies ADD COLUMN bytes INTEGER NOT NULL DEFAULT 0;
UPDATE policies SET bytes = length(CAST(body AS BLOB));
",
];

/// A statement of `sql` as SQLite reads it: numbered `?N` for PostgreSQL's `$N`, and without
/// PostgreSQL's casts.
fn q(statement: &str) -> String {
    statement.replace("$1::text", "$1").replace('$', "?")
}

/// The embedded store: the writer, the readers, and the free-space rule of the data directory.
#[derive(Clone)]
pub struct SqliteStore {
    db: Arc<Db>,
}

struct Db {
    writer: Mutex<Connection>,
    readers: r2d2::Pool<SqliteConnectionManager>,
    path: PathBuf,
    dir: PathBuf,
    space: Mutex<FreeSpace>,
}

impl Db {
    /// Opens (creating if needed) `territory.db` in `dir`, migrates it, and opens the readers.
    fn open(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|source| StorageError::Dir {
            path: dir.to_owned(),
            source,
        })?;
        let path = dir.join("territory.db");
        let mut writer = Connection::open(&path)?;
        writer.pragma_update(None, "journal_mode", "WAL")?;
        writer.pragma_update(None, "synchronous", "FULL")?;
        writer.pragma_update(None, "foreign_keys", "ON")?;
        writer.busy_timeout(Duration::from_secs(5))?;
        migrate(&mut writer)?;
        // WAL is a property of the file, set above; a reader only has to refuse writes (a bug
        // that wrote through one would bypass the writer's order) and to wait out a checkpoint.
        let readers = SqliteConnectionManager::file(&path).with_init(|c| {
            c.busy_timeout(Duration::from_secs(5))?;
            c.pragma_update(None, "query_only", true)
        });
        let readers = r2d2::Pool::builder()
            .max_size(READERS)
            .connection_timeout(Duration::from_secs(10))
            // A connection to a local file does not go stale.
            .test_on_check_out(false)
            .build(readers)
            .map_err(|e| StorageError::Pool(e.to_string()))?;
        Ok(Self {
            writer: Mutex::new(writer),
            readers,
            path,
            dir: dir.to_owned(),
            space: Mutex::new(FreeSpace::new(
                super::DEFAULT_MIN_FREE,
                Duration::from_secs(1),
            )),
        })
    }

    fn writer(&self) -> MutexGuard<'_, Connection> {
        // A panic while holding the lock cannot leave SQLite inconsistent (every write is one
        // transaction, rolled back when dropped), so a poisoned lock is still usable.
        self.writer.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// `f` in one read transaction of a reader: it sees one commit throughout.
    fn read<T>(&self, f: impl FnOnce(&Transaction<'_>) -> Result<T>) -> Result<T> {
        let mut c = self
            .readers
            .get()
            .map_err(|e| StorageError::Pool(e.to_string()))?;
        let tx = c.transaction()?;
        let out = f(&tx)?;
        tx.commit()?;
        Ok(out)
    }

    /// `f` in one write transaction of the writer, committed if it returns `Ok` (rolled back
    /// otherwise).
    fn write<T>(&self, f: impl FnOnce(&Transaction<'_>) -> Result<T>) -> Result<T> {
        let mut c = self.writer();
        let tx = c.transaction_with_behavior(TransactionBehavior::Immediate)?;
        let out = f(&tx)?;
        tx.commit()?;
        Ok(out)
    }

    /// Refuses a write that a client asked for while the data directory has less free space
    /// than the reserve. The free space is read at most once a second.
    fn check_space(&self) -> Result<u64> {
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
}

/// A test's hold on the writer ([`SqliteStore::hold_writer`]): until it is dropped, the writer
/// sits inside an open write transaction and every write waits.
pub struct WriterHold {
    _release: std::sync::mpsc::Sender<()>,
}

impl SqliteStore {
    pub async fn open(dir: &Path) -> Result<Self> {
        let dir = dir.to_owned();
        let db = tokio::task::spawn_blocking(move || Db::open(&dir))
            .await
            .map_err(|e| StorageError::Task(e.to_string()))??;
        Ok(Self { db: Arc::new(db) })
    }

    /// Sets the free bytes kept in reserve: writes clients ask for are refused below them.
    pub fn set_min_free(&self, bytes: u64) {
        *self.db.space.lock().unwrap_or_else(|e| e.into_inner()) =
            FreeSpace::new(bytes, Duration::from_secs(1));
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.db.path
    }

    /// `PRAGMA integrity_check`: `ok` for a sound database.
    pub async fn integrity_check(&self) -> Result<String> {
        self.read(|c| Ok(c.query_row("PRAGMA integrity_check", [], |r| r.get(0))?))
            .await
    }

    /// Holds the writer inside an open write transaction until the hold is dropped, for a test
    /// to show that reads go on meanwhile (and that writes wait). Returns once it holds it.
    #[doc(hidden)]
    pub async fn hold_writer(&self) -> Result<WriterHold> {
        let (held, holding) = tokio::sync::oneshot::channel();
        let (release, released) = std::sync::mpsc::channel::<()>();
        let db = self.db.clone();
        tokio::task::spawn_blocking(move || {
            let mut c = db.writer();
            let tx = c.transaction_with_behavior(TransactionBehavior::Immediate);
            let ok = tx.as_ref().map(|_| ()).map_err(|e| e.to_string());
            let _ = held.send(ok);
            // Until the hold is dropped (its sender with it).
            let _ = released.recv();
        });
        holding
            .await
            .map_err(|e| StorageError::Task(e.to_string()))?
            .map_err(StorageError::Task)?;
        Ok(WriterHold { _release: release })
    }

    /// `f` with the database, on tokio's blocking pool.
    async fn run<T: Send + 'static>(&self, f: impl FnOnce(&Db) -> T + Send + 'static) -> Result<T> {
        let db = self.db.clone();
        tokio::task::spawn_blocking(move || f(&db))
            .await
            .map_err(|e| StorageError::Task(e.to_string()))
    }

    /// `f` in a read transaction of a reader, on the blocking pool.
    async fn read<T: Send + 'static>(
        &self,
        f: impl FnOnce(&Transaction<'_>) -> Result<T> + Send + 'static,
    ) -> Result<T> {
        self.run(move |db| db.read(f)).await?
    }

    /// `f` in a write transaction of the writer, on the blocking pool.
    async fn write<T: Send + 'static>(
        &self,
        f: impl FnOnce(&Transaction<'_>) -> Result<T> + Send + 'static,
    ) -> Result<T> {
        self.run(move |db| db.write(f)).await?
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

// ---- reading and writing rows, inside a transaction of either kind ----

fn job_columns(r: &rusqlite::Row<'_>) -> rusqlite::Result<JobColumns> {
    Ok(JobColumns {
        info: r.get(0)?,
        status: r.get(1)?,
        error: r.get(2)?,
        started_ms: r.get(3)?,
        finished_ms: r.get(4)?,
    })
}

/// A job's items as the live view reads them.
fn items(c: &Connection, job: &str) -> Result<Vec<(TrialState, Vec<f64>)>> {
    let mut st = c.prepare_cached(&q(sql::ITEMS))?;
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
        let status = WorkStatus::from_column(&status)?;
        out.push((trial_state(item as usize, status, owner, attempt), payoffs));
    }
    Ok(out)
}

fn job_row(c: &Connection, id: &str) -> Result<Option<JobRow>> {
    let row = c
        .query_row(
            &format!(
                "SELECT {}, request, scenario, address FROM jobs WHERE id = ?1",
                sql::JOB_COLUMNS
            ),
            [id],
            |r| {
                Ok((
                    job_columns(r)?,
                    r.get::<_, String>(5)?,
                    r.get::<_, String>(6)?,
                    r.get::<_, Option<String>>(7)?,
                ))
            },
        )
        .optional()?;
    let Some((cols, request, scenario, address)) = row else {
        return Ok(None);
    };
    let mut info = cols.view()?;
    live_view(&mut info, items(c, id)?);
    Ok(Some(JobRow {
        info,
        request: serde_json::from_str(&request)?,
        scenario: serde_json::from_str(&scenario)?,
        address,
    }))
}

/// Applies [`settle`] to `job`.
fn settle_job(tx: &Transaction<'_>, job: &str, now: i64) -> Result<()> {
    let (status, cancel): (String, i64) = tx.query_row(
        "SELECT status, cancel_requested FROM jobs WHERE id = ?1",
        [job],
        |r| Ok((r.get(0)?, r.get(1)?)),
    )?;
    if job_status(&status)?.is_final() {
        return Ok(());
    }
    let items: Vec<(WorkStatus, Option<String>)> = {
        let mut st = tx.prepare_cached("SELECT status, error FROM work WHERE job = ?1")?;
        let rows = st.query_map([job], |r| {
            Ok((r.get::<_, String>(0)?, r.get::<_, Option<String>>(1)?))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (s, e) = row?;
            out.push((WorkStatus::from_column(&s)?, e));
        }
        out
    };
    if let Some((status, error)) = settle(&items, cancel != 0) {
        tx.execute(&q(sql::END_JOB), params![job, status.as_str(), error, now])?;
        tx.execute(&q(sql::CANCEL_QUEUED), [job])?;
    }
    Ok(())
}

/// The first running item whose lease ran out and that may be claimed again; on the way,
/// items of stopped jobs are cancelled and items that expired too often fail their job.
fn expired(tx: &Transaction<'_>, now: i64) -> Result<Option<(String, i64, i64, i64)>> {
    type Row = (String, i64, i64, i64, Option<String>, i64);
    let rows: Vec<Row> = {
        let mut st = tx.prepare_cached(&q(sql::EXPIRED))?;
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
        match on_expiry(
            item as usize,
            trials as usize,
            attempt,
            owner.as_deref(),
            cancel != 0,
        ) {
            Expiry::Reclaim => return Ok(Some((job, item, trials, attempt))),
            Expiry::Cancel => {
                tx.execute(
                    &q(&sql::expire(WorkStatus::Cancelled)),
                    params![job, item, None::<String>],
                )?;
            }
            Expiry::Fail(reason) => {
                tx.execute(
                    &q(&sql::expire(WorkStatus::Failed)),
                    params![job, item, reason],
                )?;
            }
        }
        settle_job(tx, &job, now)?;
    }
    Ok(None)
}

/// Moves `claim`'s item by `t` if the claim still holds it; `a` is the result or the reason.
fn fenced(tx: &Transaction<'_>, claim: &Claim, t: Transition, a: Option<&str>) -> Result<bool> {
    let n = tx.execute(
        &q(&sql::fenced(t)),
        params![claim.job, claim.item as i64, claim.attempt, claim.node, a],
    )?;
    Ok(n == 1)
}

fn insert_policies(tx: &Transaction<'_>, items: &[(PolicyInfo, PlayerPolicy)]) -> Result<()> {
    for (info, body) in items {
        let body = serde_json::to_string(body)?;
        tx.execute(
            &q(sql::INSERT_POLICY),
            params![
                info.id,
                info.created_ms,
                serde_json::to_string(info)?,
                body,
                body.len() as i64
            ],
        )?;
    }
    Ok(())
}

fn prune_games(tx: &Transaction<'_>, rule: Retention, now_ms: i64) -> Result<usize> {
    let old = tx.execute(
        "DELETE FROM games WHERE finished_ms < ?1",
        [now_ms.saturating_sub(rule.max_age_ms)],
    )?;
    let over = tx.execute(
        "DELETE FROM games WHERE id NOT IN (SELECT id FROM games ORDER BY finished_ms DESC, id LIMIT ?1)",
        [rule.keep as i64],
    )?;
    let heavy = tx.execute(
        &q(sql::PRUNE_BY_BYTES),
        [i64::try_from(rule.max_bytes).unwrap_or(i64::MAX)],
    )?;
    Ok(old + over + heavy)
}

/// A game's columns.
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

    fn bytes(&self) -> i64 {
        (self.info.len() + self.record.len()) as i64
    }
}

/// Writes `records` in one transaction: a row that fails (its statement is undone, the others
/// stay) gets its own error; a failed commit fails them all. Each game is serialized before
/// the writer is taken.
fn put_games(db: &Db, records: &[Arc<GameRecord>]) -> Vec<Result<()>> {
    let mut outcomes: Vec<Option<Result<()>>> = Vec::with_capacity(records.len());
    let mut batch = Vec::with_capacity(records.len());
    for (k, r) in records.iter().enumerate() {
        match GameRow::of(r) {
            Ok(row) => {
                batch.push((k, row));
                outcomes.push(None);
            }
            Err(e) => outcomes.push(Some(Err(e))),
        }
    }
    let written = db.write(|tx| {
        Ok(batch
            .iter()
            .map(|(_, g)| {
                tx.execute(
                    "INSERT INTO games (id, finished_ms, info, record, bytes) VALUES (?1, ?2, ?3, ?4, ?5)",
                    params![g.id, g.finished_ms, g.info, g.record, g.bytes()],
                )
                .map(|_| ())
                .map_err(|e| StorageError::Grouped(e.to_string()))
            })
            .collect::<Vec<_>>())
    });
    let written = written.unwrap_or_else(|e| fail_all(&e, batch.len()));
    for ((k, _), o) in batch.iter().zip(written) {
        outcomes[*k] = Some(o);
    }
    outcomes.into_iter().map(|o| o.unwrap_or(Ok(()))).collect()
}

fn session_rows(c: &Connection, filter: Option<&str>) -> Result<Vec<(SessionRow, bool)>> {
    let mut st = c.prepare_cached(
        "SELECT info, url, lease_until_ms < ?1 FROM live_sessions
         WHERE ?2 IS NULL OR id = ?2 ORDER BY id",
    )?;
    let rows = st.query_map(params![now_ms(), filter], |r| {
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

#[async_trait]
impl Rows for SqliteStore {
    fn engine(&self) -> &'static str {
        "sqlite"
    }

    fn check_space(&self) -> Result<u64> {
        self.db.check_space()
    }

    fn min_free(&self) -> u64 {
        self.db
            .space
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .min_free()
    }

    async fn totals(&self) -> Result<Totals> {
        self.read(|c| {
            c.query_row(&q(sql::TOTALS), [], |r| {
                Ok(Totals {
                    jobs: r.get::<_, i64>(0)? as u64,
                    policies: r.get::<_, i64>(1)? as u64,
                    games: r.get::<_, i64>(2)? as u64,
                    queued_jobs: r.get::<_, i64>(3)? as u64,
                    queued_trials: r.get::<_, i64>(4)? as u64,
                    policy_bytes: r.get::<_, i64>(5)? as u64,
                })
            })
            .map_err(Into::into)
        })
        .await
    }

    async fn is_empty(&self) -> Result<bool> {
        self.read(|c| Ok(c.query_row(sql::STORED, [], |r| r.get::<_, i64>(0))? == 0))
            .await
    }

    async fn prune_games(&self, rule: Retention) -> Result<usize> {
        self.write(move |tx| prune_games(tx, rule, now_ms())).await
    }

    async fn put_job(&self, row: &JobRow, queue: Option<QueueLimits>) -> Result<()> {
        self.check_space()?;
        let row = row.clone();
        self.write(move |tx| {
            // The one writer's transaction: no other job is queued between the count and the
            // insert.
            if let Some(limits) = queue {
                let (waiting, of_address): (i64, i64) =
                    tx.query_row(&q(sql::QUEUED_JOBS), [&row.address], |r| {
                        Ok((r.get(0)?, r.get(1)?))
                    })?;
                rules::admit_job(
                    waiting as u64,
                    of_address as u64,
                    row.address.as_deref(),
                    limits,
                )?;
            }
            tx.execute(
                &q(sql::INSERT_JOB),
                params![
                    row.info.id,
                    row.info.status.as_str(),
                    row.info.created_ms,
                    serde_json::to_string(&row.info)?,
                    serde_json::to_string(&row.request)?,
                    serde_json::to_string(&row.scenario)?,
                    row.info.trials as i64,
                    row.address,
                ],
            )?;
            // One item per trial, ready at once, and the assembly (item = trials), ready once
            // every trial is done.
            for item in 0..=row.info.trials {
                tx.execute(
                    "INSERT INTO work (job, item, trials, created_ms, ready, status) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                    params![
                        row.info.id,
                        item as i64,
                        row.info.trials as i64,
                        row.info.created_ms,
                        i64::from(item < row.info.trials),
                        WorkStatus::Queued.column(),
                    ],
                )?;
            }
            Ok(())
        })
        .await
    }

    async fn job(&self, id: &str) -> Result<Option<JobRow>> {
        let id = id.to_owned();
        self.read(move |c| job_row(c, &id)).await
    }

    async fn jobs_page(&self, limit: usize, before: Option<&str>) -> Result<Vec<JobInfo>> {
        let before = before.map(str::to_owned);
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        self.read(move |c| {
            let mut st = c.prepare_cached(&q(sql::JOBS_PAGE))?;
            let rows: Vec<JobColumns> = st
                .query_map(params![before, limit], job_columns)?
                .collect::<std::result::Result<_, _>>()?;
            rows.into_iter()
                .map(|cols| {
                    let mut info = cols.view()?;
                    let items = items(c, &info.id)?;
                    live_view(&mut info, items);
                    Ok(info)
                })
                .collect()
        })
        .await
    }

    async fn job_curve(&self, id: &str) -> Result<Option<JobCurve>> {
        let id = id.to_owned();
        self.read(move |c| {
            let s: Option<Option<String>> = c
                .query_row("SELECT curve FROM jobs WHERE id = ?1", [&id], |r| r.get(0))
                .optional()?;
            match s {
                None => Ok(None),
                Some(Some(s)) => Ok(Some(serde_json::from_str(&s)?)),
                Some(None) => {
                    let payoffs: Vec<Vec<f64>> =
                        items(c, &id)?.into_iter().map(|(_, p)| p).collect();
                    Ok(Some(curve_of(&payoffs, None)))
                }
            }
        })
        .await
    }

    async fn job_plot(&self, id: &str, name: &str) -> Result<Option<Vec<u8>>> {
        let (id, name) = (id.to_owned(), name.to_owned());
        self.read(move |c| {
            Ok(c.query_row(
                "SELECT png FROM job_plots WHERE job = ?1 AND name = ?2",
                [id, name],
                |r| r.get(0),
            )
            .optional()?)
        })
        .await
    }

    async fn cancel_job(&self, id: &str) -> Result<Option<JobInfo>> {
        let id = id.to_owned();
        self.write(move |tx| {
            let status: Option<String> = tx
                .query_row("SELECT status FROM jobs WHERE id = ?1", [&id], |r| r.get(0))
                .optional()?;
            let Some(status) = status else {
                return Ok(None);
            };
            let status = job_status(&status)?;
            if status.is_final() {
                return Err(StorageError::Final(id, status.as_str().to_owned()));
            }
            tx.execute("UPDATE jobs SET cancel_requested = 1 WHERE id = ?1", [&id])?;
            tx.execute(&q(sql::CANCEL_QUEUED), [&id])?;
            settle_job(tx, &id, now_ms())?;
            Ok(job_row(tx, &id)?.map(|r| r.info))
        })
        .await
    }

    async fn fail_job(&self, id: &str, reason: &str) -> Result<()> {
        let (id, reason) = (id.to_owned(), reason.to_owned());
        self.write(move |tx| {
            tx.execute(
                "UPDATE jobs SET status = 'failed', error = ?2, finished_ms = ?3, cancel_requested = 1
                 WHERE id = ?1 AND status IN ('queued', 'running')",
                params![id, reason, now_ms()],
            )?;
            Ok(())
        })
        .await
    }

    async fn put_policies(&self, items: &[(PolicyInfo, PlayerPolicy)]) -> Result<()> {
        self.check_space()?;
        let items = items.to_vec();
        self.write(move |tx| insert_policies(tx, &items)).await
    }

    async fn policy(&self, id: &str) -> Result<Option<(PolicyInfo, PlayerPolicy)>> {
        let id = id.to_owned();
        self.read(move |c| {
            let row = c
                .query_row(
                    "SELECT info, body FROM policies WHERE id = ?1",
                    [&id],
                    |r| Ok((r.get::<_, String>(0)?, r.get::<_, String>(1)?)),
                )
                .optional()?;
            row.map(|(i, b)| Ok((serde_json::from_str(&i)?, serde_json::from_str(&b)?)))
                .transpose()
        })
        .await
    }

    async fn policies(&self) -> Result<Vec<PolicyInfo>> {
        self.read(|c| {
            let mut st = c.prepare("SELECT info FROM policies ORDER BY created_ms DESC, id")?;
            let rows = st.query_map([], |r| r.get::<_, String>(0))?;
            rows.map(|r| Ok(serde_json::from_str(&r?)?)).collect()
        })
        .await
    }

    async fn policy_sizes(&self) -> Result<Vec<(PolicyInfo, u64)>> {
        self.read(|c| {
            let mut st = c.prepare(&q(sql::POLICY_SIZES))?;
            let rows = st.query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, i64>(1)?)))?;
            rows.map(|r| {
                let (info, bytes) = r?;
                Ok((serde_json::from_str(&info)?, bytes as u64))
            })
            .collect()
        })
        .await
    }

    async fn job_requests(&self) -> Result<Vec<proto::api::CreateJob>> {
        self.read(|c| {
            let mut st = c.prepare(&q(sql::JOB_REQUESTS))?;
            let rows = st.query_map([], |r| r.get::<_, String>(0))?;
            rows.map(|r| Ok(serde_json::from_str(&r?)?)).collect()
        })
        .await
    }

    async fn delete_policy(&self, id: &str) -> Result<bool> {
        let id = id.to_owned();
        self.write(move |tx| {
            let n = tx.execute("DELETE FROM policies WHERE id = ?1", [&id])?;
            tx.execute(
                "DELETE FROM owners WHERE kind = ?1 AND id = ?2",
                [Owned::Policy.as_str(), &id],
            )?;
            Ok(n > 0)
        })
        .await
    }

    async fn set_owner(&self, kind: Owned, ids: &[String], hash: &str) -> Result<()> {
        let (ids, hash) = (ids.to_vec(), hash.to_owned());
        self.write(move |tx| {
            for id in &ids {
                tx.execute(
                    "INSERT INTO owners (kind, id, token_hash) VALUES (?1, ?2, ?3) ON CONFLICT (kind, id) DO UPDATE SET token_hash = excluded.token_hash",
                    params![kind.as_str(), id, hash],
                )?;
            }
            Ok(())
        })
        .await
    }

    async fn owner(&self, kind: Owned, id: &str) -> Result<Option<String>> {
        let id = id.to_owned();
        self.read(move |c| {
            Ok(c.query_row(
                "SELECT token_hash FROM owners WHERE kind = ?1 AND id = ?2",
                params![kind.as_str(), id],
                |r| r.get(0),
            )
            .optional()?)
        })
        .await
    }

    async fn put_games(&self, records: Vec<Arc<GameRecord>>) -> Vec<Result<()>> {
        let n = records.len();
        if let Err(e) = self.check_space() {
            return refuse_all(e, n);
        }
        self.run(move |db| put_games(db, &records))
            .await
            .unwrap_or_else(|e| fail_all(&e, n))
    }

    async fn game(&self, id: &str) -> Result<Option<GameRecord>> {
        let id = id.to_owned();
        self.read(move |c| {
            let s: Option<String> = c
                .query_row("SELECT record FROM games WHERE id = ?1", [&id], |r| {
                    r.get(0)
                })
                .optional()?;
            s.map(|s| Ok(serde_json::from_str(&s)?)).transpose()
        })
        .await
    }

    async fn games(&self, limit: usize) -> Result<Vec<GameInfo>> {
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        self.read(move |c| {
            let mut st =
                c.prepare_cached("SELECT info FROM games ORDER BY finished_ms DESC, id LIMIT ?1")?;
            let rows = st.query_map([limit], |r| r.get::<_, String>(0))?;
            rows.map(|r| Ok(serde_json::from_str(&r?)?)).collect()
        })
        .await
    }

    async fn default_guards(&self) -> Result<Option<DefaultGuards>> {
        self.read(|c| {
            let s: Option<String> = c
                .query_row(
                    "SELECT value FROM meta WHERE key = 'default_guards'",
                    [],
                    |r| r.get(0),
                )
                .optional()?;
            s.map(|s| Ok(serde_json::from_str(&s)?)).transpose()
        })
        .await
    }

    async fn set_default_guards(&self, d: &DefaultGuards) -> Result<()> {
        let value = serde_json::to_string(d)?;
        self.write(move |tx| {
            tx.execute(
                "INSERT INTO meta (key, value) VALUES ('default_guards', ?1) ON CONFLICT(key) DO UPDATE SET value = excluded.value",
                [value],
            )?;
            Ok(())
        })
        .await
    }
}

#[async_trait]
impl Work for SqliteStore {
    async fn claim(&self, node: &str, lease: Duration) -> Result<Option<Claim>> {
        let node = node.to_owned();
        self.write(move |tx| {
            let now = now_ms();
            // First an item whose holder's lease ran out (rare: the index on running leases
            // finds them without a scan), else the oldest queued one that is ready.
            let found = match expired(tx, now)? {
                Some(f) => Some(f),
                None => tx
                    .query_row(&format!("{} LIMIT 1", q(sql::NEXT_QUEUED)), [], |r| {
                        Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?))
                    })
                    .optional()?,
            };
            let Some((job, item, trials, attempt)) = found else {
                return Ok(None);
            };
            let claim = claim_of(job, item, trials, attempt, &node);
            tx.execute(
                &q(sql::TAKE),
                params![
                    claim.job,
                    item,
                    node,
                    claim.attempt,
                    now + lease.as_millis() as i64
                ],
            )?;
            tx.execute(&q(sql::START_JOB), params![claim.job, now])?;
            Ok(Some(claim))
        })
        .await
    }

    async fn renew(
        &self,
        claim: &Claim,
        lease: Duration,
        progress: Option<&[f64]>,
    ) -> Result<Renewal> {
        let progress = progress.map(serde_json::to_string).transpose()?;
        let claim = claim.clone();
        self.write(move |tx| {
            let until = now_ms() + lease.as_millis() as i64;
            let n = tx.execute(
                &q(&format!(
                    "UPDATE work SET lease_until_ms = $5, progress = COALESCE($6, progress) WHERE {}",
                    sql::FENCE
                )),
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
            let cancel: i64 = tx.query_row(
                "SELECT cancel_requested FROM jobs WHERE id = ?1",
                [&claim.job],
                |r| r.get(0),
            )?;
            Ok(Renewal::Held {
                cancel: cancel != 0,
            })
        })
        .await
    }

    async fn finish_trial(&self, claim: &Claim, result: &str) -> Result<bool> {
        let (claim, result) = (claim.clone(), result.to_owned());
        self.write(move |tx| {
            let ok = fenced(tx, &claim, Transition::Finish, Some(&result))?;
            if ok {
                // The last trial done makes the assembly claimable; a job asked to stop
                // meanwhile (its assembly cancelled) ends here, its last trial done.
                tx.execute(&q(sql::READY_ASSEMBLY), [&claim.job])?;
                settle_job(tx, &claim.job, now_ms())?;
            }
            Ok(ok)
        })
        .await
    }

    async fn end_trial(&self, claim: &Claim, end: &TrialEnd) -> Result<bool> {
        let (claim, end) = (claim.clone(), end.clone());
        self.write(move |tx| {
            let reason = match &end {
                TrialEnd::Failed(reason) => Some(reason.as_str()),
                TrialEnd::Cancelled | TrialEnd::Released => None,
            };
            let ok = fenced(tx, &claim, Transition::of(&end), reason)?;
            if ok {
                settle_job(tx, &claim.job, now_ms())?;
            }
            Ok(ok)
        })
        .await
    }

    async fn trial_results(&self, job: &str) -> Result<Vec<String>> {
        let job = job.to_owned();
        self.read(move |c| {
            let mut st = c.prepare_cached(&q(sql::TRIAL_RESULTS))?;
            let rows = st.query_map([&job], |r| r.get::<_, String>(0))?;
            Ok(rows.collect::<std::result::Result<_, _>>()?)
        })
        .await
    }

    async fn finish_job(
        &self,
        claim: &Claim,
        info: &JobInfo,
        curve: &JobCurve,
        plots: &[(&str, Vec<u8>)],
        policies: &[(PolicyInfo, PlayerPolicy)],
    ) -> Result<bool> {
        let claim = claim.clone();
        let (view, curve) = (serde_json::to_string(info)?, serde_json::to_string(curve)?);
        let info = info.clone();
        let policies = policies.to_vec();
        let plots: Vec<(String, Vec<u8>)> = plots
            .iter()
            .map(|(n, p)| ((*n).to_owned(), p.clone()))
            .collect();
        self.write(move |tx| {
            if !fenced(tx, &claim, Transition::Finish, None)? {
                return Ok(false);
            }
            insert_policies(tx, &policies)?;
            for (name, png) in &plots {
                tx.execute(
                    "INSERT OR REPLACE INTO job_plots (job, name, png) VALUES (?1, ?2, ?3)",
                    params![info.id, name, png],
                )?;
            }
            tx.execute(
                &q(sql::FINISH_JOB),
                params![
                    info.id,
                    info.status.as_str(),
                    view,
                    curve,
                    info.error,
                    info.finished_ms,
                ],
            )?;
            Ok(true)
        })
        .await
    }

    async fn expire_node(&self, node: &str) -> Result<usize> {
        let node = node.to_owned();
        self.write(move |tx| {
            let n = tx.execute(
                "UPDATE work SET lease_until_ms = 0 WHERE owner = ?1 AND status = 'running'",
                [&node],
            )?;
            tx.execute(
                "UPDATE live_sessions SET lease_until_ms = 0 WHERE node = ?1",
                [&node],
            )?;
            Ok(n)
        })
        .await
    }
}

#[async_trait]
impl Cluster for SqliteStore {
    async fn heartbeat(&self, b: &NodeBeat) -> Result<()> {
        let b = b.clone();
        self.write(move |tx| {
            tx.execute(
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
                    now_ms(),
                    b.sessions as i64,
                    b.running_trials as i64
                ],
            )?;
            Ok(())
        })
        .await
    }

    async fn nodes(&self) -> Result<Vec<NodeRow>> {
        self.read(|c| {
            let now = now_ms();
            let mut st = c.prepare_cached(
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
        })
        .await
    }

    async fn publish_sessions(
        &self,
        node: &str,
        changed: &[SessionRow],
        live: &[String],
        lease: Duration,
    ) -> Result<()> {
        let rows: Vec<(String, String, String)> = changed
            .iter()
            .map(|r| {
                Ok((
                    r.info.id.clone(),
                    serde_json::to_string(&r.info)?,
                    r.url.clone(),
                ))
            })
            .collect::<Result<_>>()?;
        let (node, live) = (node.to_owned(), live.to_vec());
        self.write(move |tx| {
            let until = now_ms() + lease.as_millis() as i64;
            for (id, info, url) in &rows {
                tx.execute(
                    "INSERT INTO live_sessions (id, node, url, info, lease_until_ms) VALUES (?1, ?2, ?3, ?4, ?5)
                     ON CONFLICT(id) DO UPDATE SET info = excluded.info, url = excluded.url, lease_until_ms = excluded.lease_until_ms",
                    params![id, node, url, info, until],
                )?;
            }
            let ids: Vec<String> = {
                let mut st = tx.prepare_cached("SELECT id FROM live_sessions WHERE node = ?1")?;
                st.query_map([&node], |r| r.get(0))?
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
            Ok(())
        })
        .await
    }

    async fn sessions(&self) -> Result<Vec<(SessionRow, bool)>> {
        self.read(|c| session_rows(c, None)).await
    }

    async fn session(&self, id: &str) -> Result<Option<(SessionRow, bool)>> {
        let id = id.to_owned();
        self.read(move |c| Ok(session_rows(c, Some(&id))?.pop()))
            .await
    }

    async fn prune_sessions(&self, age: Duration) -> Result<usize> {
        self.write(move |tx| {
            Ok(tx.execute(
                "DELETE FROM live_sessions WHERE lease_until_ms < ?1",
                [now_ms() - age.as_millis() as i64],
            )?)
        })
        .await
    }

    async fn once(&self, what: &str, node: &str) -> Result<bool> {
        let (key, node) = (format!("once:{what}"), node.to_owned());
        self.write(move |tx| {
            let n = tx.execute(
                "INSERT INTO meta (key, value) VALUES (?1, ?2) ON CONFLICT(key) DO NOTHING",
                params![key, node],
            )?;
            Ok(n == 1)
        })
        .await
    }
}

#[cfg(test)]
mod tests {
    use proto::Role;
    use proto::api::JobStatus;

    use super::*;

    fn job(id: &str, status: JobStatus) -> JobRow {
        let mut row = super::super::tests::job_row(id, 1, 2);
        row.info.status = status;
        row
    }

    #[tokio::test]
    async fn rows_survive_reopening() {
        let dir = tempfile::tempdir().unwrap();
        {
            let s = SqliteStore::open(dir.path()).await.unwrap();
            assert!(s.is_empty().await.unwrap());
            s.put_job(&job("j-1", JobStatus::Queued), None)
                .await
                .unwrap();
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
            s.put_policies(&[(info, body)]).await.unwrap();
        }
        let s = SqliteStore::open(dir.path()).await.unwrap();
        assert_eq!(s.integrity_check().await.unwrap(), "ok");
        assert!(!s.is_empty().await.unwrap());
        // A job of this schema keeps its work items across a restart: it is still queued, with
        // its one trial waiting for a claim.
        let j = s.job("j-1").await.unwrap().unwrap();
        assert_eq!(j.info.status, JobStatus::Queued);
        assert_eq!(j.info.trial_states.len(), 1);
        assert_eq!(s.jobs().await.unwrap().len(), 1);
        let t = s.totals().await.unwrap();
        assert_eq!((t.queued_jobs, t.queued_trials), (1, 1));
        let (p, b) = s.policy("p-1").await.unwrap().unwrap();
        assert_eq!(p.source, proto::api::PolicySource::Upload);
        assert_eq!(b.actor, vec![1.0, 2.0]);
        assert!(s.delete_policy("p-1").await.unwrap());
        assert!(!s.delete_policy("p-1").await.unwrap());
        assert!(s.policy("p-1").await.unwrap().is_none());
    }

    #[tokio::test]
    async fn a_database_from_before_work_items_migrates_and_its_unfinished_jobs_are_interrupted() {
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
        let s = SqliteStore::open(dir.path()).await.unwrap();
        let j = s.job("j-old").await.unwrap().unwrap();
        assert_eq!(j.info.status, JobStatus::Interrupted);
        assert!(j.info.error.unwrap().contains("stopped"));
        assert!(
            s.claim("n", Duration::from_secs(1))
                .await
                .unwrap()
                .is_none()
        );
    }

    #[tokio::test]
    async fn a_work_item_whose_status_no_mapping_knows_is_an_error_not_a_queued_trial() {
        let dir = tempfile::tempdir().unwrap();
        let s = SqliteStore::open(dir.path()).await.unwrap();
        s.put_job(&job("j-1", JobStatus::Queued), None)
            .await
            .unwrap();
        s.write(|tx| {
            tx.execute("UPDATE work SET status = 'paused' WHERE item = 0", [])?;
            Ok(())
        })
        .await
        .unwrap();
        let e = s.job("j-1").await.unwrap_err();
        assert!(
            matches!(&e, StorageError::Unknown { column: "work.status", value } if value == "paused"),
            "{e:?}"
        );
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

    async fn put_game(s: &SqliteStore, g: GameRecord) -> Result<()> {
        s.put_games(vec![Arc::new(g)]).await.pop().unwrap()
    }

    async fn prune_at(s: &SqliteStore, rule: Retention, now: i64) -> usize {
        s.write(move |tx| prune_games(tx, rule, now)).await.unwrap()
    }

    #[tokio::test]
    async fn a_batch_of_games_is_one_transaction_in_which_a_failing_row_fails_alone() {
        let dir = tempfile::tempdir().unwrap();
        let s = SqliteStore::open(dir.path()).await.unwrap();
        put_game(&s, game("g-dup", 0)).await.unwrap();
        // 160 games, one of whose ids is taken: only that row fails.
        let records: Vec<Arc<GameRecord>> = (0..160)
            .map(|k| {
                let id = if k == 75 {
                    "g-dup".to_owned()
                } else {
                    format!("g-{k}")
                };
                Arc::new(game(&id, k))
            })
            .collect();
        let outcomes = s.put_games(records).await;
        assert_eq!(outcomes.len(), 160);
        for (k, o) in outcomes.iter().enumerate() {
            assert_eq!(o.is_ok(), k != 75, "game {k}: {o:?}");
        }
        assert_eq!(s.games(1000).await.unwrap().len(), 1 + 159);
        assert_eq!(s.game("g-34").await.unwrap().unwrap(), game("g-34", 34));
    }

    #[tokio::test]
    async fn retention_keeps_the_newest_games_and_none_too_old() {
        let dir = tempfile::tempdir().unwrap();
        let s = SqliteStore::open(dir.path()).await.unwrap();
        for k in 0..10 {
            put_game(&s, game(&format!("g-{k}"), 1000 + k))
                .await
                .unwrap();
        }
        // Older than 5 ms at 1009: games finished before 1004 go; then the newest 4 stay.
        let rule = Retention {
            keep: 4,
            max_age_ms: 5,
            max_bytes: u64::MAX,
        };
        assert_eq!(prune_at(&s, rule, 1009).await, 6);
        let ids: Vec<String> = s
            .games(100)
            .await
            .unwrap()
            .into_iter()
            .map(|g| g.id)
            .collect();
        assert_eq!(ids, ["g-9", "g-8", "g-7", "g-6"]);
        assert_eq!(s.totals().await.unwrap().games, 4);
        assert_eq!(prune_at(&s, rule, 1009).await, 0);
    }

    #[tokio::test]
    async fn retention_by_bytes_keeps_the_newest_games_that_fit() {
        let dir = tempfile::tempdir().unwrap();
        let s = SqliteStore::open(dir.path()).await.unwrap();
        for k in 0..10 {
            put_game(&s, game(&format!("g-{k}"), 1000 + k))
                .await
                .unwrap();
        }
        let one: i64 = s
            .read(
                |c| Ok(c.query_row("SELECT bytes FROM games WHERE id = 'g-0'", [], |r| r.get(0))?),
            )
            .await
            .unwrap();
        assert!(one > 100, "a game's bytes are counted: {one}");
        // Room for three games and a half: the newest three stay.
        let rule = Retention {
            keep: 100,
            max_age_ms: i64::MAX,
            max_bytes: (one as u64) * 7 / 2,
        };
        assert_eq!(prune_at(&s, rule, 1009).await, 7);
        let ids: Vec<String> = s
            .games(100)
            .await
            .unwrap()
            .into_iter()
            .map(|g| g.id)
            .collect();
        assert_eq!(ids, ["g-9", "g-8", "g-7"]);
        assert_eq!(prune_at(&s, rule, 1009).await, 0);
    }

    #[tokio::test]
    async fn writes_clients_ask_for_are_refused_while_space_is_low() {
        let dir = tempfile::tempdir().unwrap();
        let s = SqliteStore::open(dir.path()).await.unwrap();
        put_game(&s, game("g-1", 1)).await.unwrap();
        // No disk has this much free: every client write is refused, and nothing is written.
        s.set_min_free(u64::MAX);
        let e = put_game(&s, game("g-2", 2)).await.unwrap_err();
        assert!(matches!(e, StorageError::LowSpace { .. }), "{e}");
        assert!(matches!(
            s.put_job(&job("j-1", JobStatus::Queued), None)
                .await
                .unwrap_err(),
            StorageError::LowSpace { .. }
        ));
        assert_eq!(
            s.totals().await.unwrap(),
            Totals {
                jobs: 0,
                policies: 0,
                games: 1,
                queued_jobs: 0,
                policy_bytes: 0,
                queued_trials: 0,
            }
        );
        s.set_min_free(0);
        put_game(&s, game("g-2", 2)).await.unwrap();
    }

    #[tokio::test]
    async fn a_reader_refuses_to_write() {
        let dir = tempfile::tempdir().unwrap();
        let s = SqliteStore::open(dir.path()).await.unwrap();
        let e = s
            .read(|c| Ok(c.execute("DELETE FROM games", [])?))
            .await
            .unwrap_err();
        assert!(e.to_string().contains("readonly"), "{e}");
    }
}
