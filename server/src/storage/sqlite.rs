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
use proto::api::{DefaultGuards, GameInfo, GameRecord, JobCurve, JobInfo, PolicyInfo, TrialState};
use r2d2_sqlite::SqliteConnectionManager;
use rusqlite::{Connection, Params, Transaction, TransactionBehavior, params, params_from_iter};

use super::rules::{
    self, QueueLimits, Write, curve_of, fail_all, job_status, live_view, refuse_all,
};
use super::sql::Columns;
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
    // Live sessions' checkpoints and hand-offs (`session_checkpoints`, fenced by node and
    // epoch) and their recordings' frames, appended a checkpoint at a time.
    "
CREATE TABLE session_checkpoints (
    id TEXT PRIMARY KEY,
    node TEXT NOT NULL,
    epoch BIGINT NOT NULL,
    tick BIGINT NOT NULL,
    handed BIGINT NOT NULL,
    released_by TEXT,
    body TEXT NOT NULL,
    updated_ms BIGINT NOT NULL
);
CREATE INDEX session_checkpoints_node ON session_checkpoints(node);
ALTER TABLE nodes ADD COLUMN draining BIGINT NOT NULL DEFAULT 0;
CREATE TABLE session_frames (
    id TEXT NOT NULL,
    first_frame BIGINT NOT NULL,
    frames BLOB NOT NULL,
    PRIMARY KEY (id, first_frame)
);
",
];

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

impl sql::Columns for rusqlite::Row<'_> {
    fn col<T: sql::Decode>(&self, i: usize) -> Result<T> {
        Ok(self.get(i)?)
    }
}

impl rusqlite::ToSql for sql::Value {
    fn to_sql(&self) -> rusqlite::Result<rusqlite::types::ToSqlOutput<'_>> {
        match self {
            sql::Value::Text(s) => s.to_sql(),
            sql::Value::Int(i) => i.to_sql(),
            sql::Value::Bytes(b) => b.to_sql(),
        }
    }
}

/// Every row `statement` (of `sql`) reads, each decoded by `f`.
fn all<T>(
    c: &Connection,
    statement: &str,
    p: impl Params,
    f: impl Fn(&rusqlite::Row<'_>) -> Result<T>,
) -> Result<Vec<T>> {
    let mut st = c.prepare_cached(&sql::sqlite(statement))?;
    let mut rows = st.query(p)?;
    let mut out = Vec::new();
    while let Some(r) = rows.next()? {
        out.push(f(r)?);
    }
    Ok(out)
}

/// The first row `statement` reads, if any, decoded by `f`.
fn one<T>(
    c: &Connection,
    statement: &str,
    p: impl Params,
    f: impl FnOnce(&rusqlite::Row<'_>) -> Result<T>,
) -> Result<Option<T>> {
    let mut st = c.prepare_cached(&sql::sqlite(statement))?;
    let mut rows = st.query(p)?;
    rows.next()?.map(f).transpose()
}

/// Runs `statement`; the rows it changed.
fn exec(c: &Connection, statement: &str, p: impl Params) -> Result<usize> {
    Ok(c.prepare_cached(&sql::sqlite(statement))?.execute(p)?)
}

/// Carries out a write of the rules; the rows it changed.
fn apply(c: &Connection, w: &Write) -> Result<usize> {
    let (statement, values) = sql::write(w);
    exec(c, &statement, params_from_iter(values.iter()))
}

/// Carries out each write of a plan, in order.
fn apply_all(c: &Connection, writes: &[Write]) -> Result<()> {
    writes.iter().try_for_each(|w| apply(c, w).map(drop))
}

/// A job's items as the live view reads them.
fn items(c: &Connection, job: &str) -> Result<Vec<(TrialState, Vec<f64>)>> {
    all(c, sql::ITEMS, [job], |r| sql::item(r, 0))
}

fn job_row(c: &Connection, id: &str) -> Result<Option<JobRow>> {
    let row = one(c, sql::JOB_ROW, [id], |r| {
        Ok((
            sql::job_columns(r, 0)?,
            sql::json(r, 5)?,
            sql::json(r, 6)?,
            r.col(7)?,
        ))
    })?;
    let Some((cols, request, scenario, address)) = row else {
        return Ok(None);
    };
    let mut info = cols.view()?;
    live_view(&mut info, items(c, id)?);
    Ok(Some(JobRow {
        info,
        request,
        scenario,
        address,
    }))
}

/// Carries out [`rules::settle_job`] for `job`.
fn settle_job(tx: &Transaction<'_>, job: &str, now: i64) -> Result<()> {
    let Some(state) = one(tx, sql::JOB_STATE, [job], |r| sql::job_state(r))? else {
        return Ok(());
    };
    let items = all(tx, sql::ITEM_STATES, [job], |r| sql::item_state(r))?;
    apply_all(tx, &rules::settle_job(job, state, &items, now))
}

/// Applies a holder's fenced write and, when it held, the writes that follow and the job's
/// settling; whether it held.
fn fenced(tx: &Transaction<'_>, fenced: &Write, then: &[Write], now: i64) -> Result<bool> {
    if apply(tx, fenced)? != 1 {
        return Ok(false);
    }
    apply_all(tx, then)?;
    if let Some(job) = fenced.job() {
        settle_job(tx, job, now)?;
    }
    Ok(true)
}

fn prune_games(tx: &Transaction<'_>, rule: Retention, now_ms: i64) -> Result<usize> {
    let old = exec(
        tx,
        sql::PRUNE_BY_AGE,
        [now_ms.saturating_sub(rule.max_age_ms)],
    )?;
    let over = exec(tx, sql::PRUNE_BY_COUNT, [rule.keep as i64])?;
    let heavy = exec(
        tx,
        sql::PRUNE_BY_BYTES,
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
                let p = params![g.id, g.finished_ms, g.info, g.record, g.bytes()];
                exec(tx, sql::INSERT_GAME, p)
                    .map(drop)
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
        self.read(|c| one(c, sql::TOTALS, [], |r| sql::totals(r))?.ok_or(no_row()))
            .await
    }

    async fn is_empty(&self) -> Result<bool> {
        self.read(|c| Ok(one(c, sql::STORED, [], |r| r.col::<i64>(0))? == Some(0)))
            .await
    }

    async fn prune_games(&self, rule: Retention) -> Result<usize> {
        self.write(move |tx| prune_games(tx, rule, now_ms())).await
    }

    async fn put_job(&self, row: &JobRow, queue: Option<QueueLimits>) -> Result<()> {
        self.check_space()?;
        let writes = rules::new_job(row)?;
        let address = row.address.clone();
        self.write(move |tx| {
            // The one writer's transaction: no other job is queued between the count and the
            // insert.
            if let Some(limits) = queue {
                let (waiting, of_address) = one(tx, sql::QUEUED_JOBS, [&address], |r| {
                    Ok((r.col::<i64>(0)?, r.col::<i64>(1)?))
                })?
                .ok_or(no_row())?;
                rules::admit_job(
                    waiting as u64,
                    of_address as u64,
                    address.as_deref(),
                    limits,
                )?;
            }
            apply_all(tx, &writes)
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
            let rows = all(c, sql::JOBS_PAGE, params![before, limit], |r| {
                sql::job_columns(r, 0)
            })?;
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
        self.read(
            move |c| match one(c, sql::JOB_CURVE, [&id], |r| r.col::<Option<String>>(0))? {
                None => Ok(None),
                Some(Some(s)) => Ok(Some(serde_json::from_str(&s)?)),
                Some(None) => {
                    let payoffs: Vec<Vec<f64>> =
                        items(c, &id)?.into_iter().map(|(_, p)| p).collect();
                    Ok(Some(curve_of(&payoffs, None)))
                }
            },
        )
        .await
    }

    async fn job_plot(&self, id: &str, name: &str) -> Result<Option<Vec<u8>>> {
        let (id, name) = (id.to_owned(), name.to_owned());
        self.read(move |c| one(c, sql::JOB_PLOT, [id, name], |r| r.col(0)))
            .await
    }

    async fn cancel_job(&self, id: &str) -> Result<Option<JobInfo>> {
        let id = id.to_owned();
        self.write(move |tx| {
            let Some(status) = one(tx, sql::JOB_STATUS, [&id], |r| r.col::<String>(0))? else {
                return Ok(None);
            };
            apply_all(tx, &rules::cancel_job(&id, job_status(&status)?)?)?;
            settle_job(tx, &id, now_ms())?;
            Ok(job_row(tx, &id)?.map(|r| r.info))
        })
        .await
    }

    async fn fail_job(&self, id: &str, reason: &str) -> Result<()> {
        let (id, reason) = (id.to_owned(), reason.to_owned());
        self.write(move |tx| exec(tx, sql::FAIL_JOB, [id, reason]).map(drop))
            .await
    }

    async fn put_policies(&self, items: &[(PolicyInfo, PlayerPolicy)]) -> Result<()> {
        self.check_space()?;
        let writes = rules::new_policies(items)?;
        self.write(move |tx| apply_all(tx, &writes)).await
    }

    async fn policy(&self, id: &str) -> Result<Option<(PolicyInfo, PlayerPolicy)>> {
        let id = id.to_owned();
        self.read(move |c| {
            one(c, sql::POLICY, [&id], |r| {
                Ok((sql::json(r, 0)?, sql::json(r, 1)?))
            })
        })
        .await
    }

    async fn policies(&self) -> Result<Vec<PolicyInfo>> {
        self.read(|c| all(c, sql::POLICIES, [], |r| sql::json(r, 0)))
            .await
    }

    async fn policy_sizes(&self) -> Result<Vec<(PolicyInfo, u64)>> {
        self.read(|c| {
            all(c, sql::POLICY_SIZES, [], |r| {
                Ok((sql::json(r, 0)?, r.col::<i64>(1)? as u64))
            })
        })
        .await
    }

    async fn job_requests(&self) -> Result<Vec<proto::api::CreateJob>> {
        self.read(|c| all(c, sql::JOB_REQUESTS, [], |r| sql::json(r, 0)))
            .await
    }

    async fn delete_policy(&self, id: &str) -> Result<bool> {
        let id = id.to_owned();
        self.write(move |tx| {
            let n = exec(tx, sql::DELETE_POLICY, [&id])?;
            exec(tx, sql::DELETE_OWNER, [Owned::Policy.as_str(), &id])?;
            Ok(n > 0)
        })
        .await
    }

    async fn set_owner(&self, kind: Owned, ids: &[String], hash: &str) -> Result<()> {
        let (ids, hash) = (ids.to_vec(), hash.to_owned());
        self.write(move |tx| {
            for id in &ids {
                exec(tx, SET_OWNER, params![kind.as_str(), id, hash])?;
            }
            Ok(())
        })
        .await
    }

    async fn owner(&self, kind: Owned, id: &str) -> Result<Option<String>> {
        let id = id.to_owned();
        self.read(move |c| one(c, sql::OWNER, params![kind.as_str(), id], |r| r.col(0)))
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
        self.read(move |c| one(c, sql::GAME, [&id], |r| sql::json(r, 0)))
            .await
    }

    async fn games(&self, limit: usize) -> Result<Vec<GameInfo>> {
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        self.read(move |c| all(c, sql::GAMES, [limit], |r| sql::json(r, 0)))
            .await
    }

    async fn default_guards(&self) -> Result<Option<DefaultGuards>> {
        self.read(|c| one(c, sql::DEFAULT_GUARDS, [], |r| sql::json(r, 0)))
            .await
    }

    async fn set_default_guards(&self, d: &DefaultGuards) -> Result<()> {
        let value = serde_json::to_string(d)?;
        self.write(move |tx| exec(tx, sql::SET_DEFAULT_GUARDS, [value]).map(drop))
            .await
    }
}

/// One owner row; PostgreSQL writes several in one statement, from an array.
const SET_OWNER: &str = "INSERT INTO owners (kind, id, token_hash) VALUES ($1, $2, $3)
     ON CONFLICT (kind, id) DO UPDATE SET token_hash = excluded.token_hash";

/// A query of one row (a count) that read none.
fn no_row() -> StorageError {
    rusqlite::Error::QueryReturnedNoRows.into()
}

#[async_trait]
impl Work for SqliteStore {
    async fn claim(&self, node: &str, lease: Duration) -> Result<Option<Claim>> {
        let node = node.to_owned();
        self.write(move |tx| {
            let now = now_ms();
            // First an item whose holder's lease ran out (rare: the index on running leases
            // finds them without a scan), else the oldest queued one that is ready.
            let expired = all(tx, sql::EXPIRED, [now], |r| sql::expired(r))?;
            let (found, expiries) = rules::expiry_plan(expired);
            for w in &expiries {
                apply(tx, w)?;
                settle_job(tx, w.job().unwrap_or_default(), now)?;
            }
            let found = match found {
                Some(f) => Some(f),
                None => one(tx, &format!("{} LIMIT 1", sql::NEXT_QUEUED), [], |r| {
                    sql::claimable(r)
                })?,
            };
            let (claim, writes) = rules::claim_step(found, &node, now, lease.as_millis() as i64);
            apply_all(tx, &writes)?;
            Ok(claim)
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
            let p = params![
                claim.job,
                claim.item as i64,
                claim.attempt,
                claim.node,
                lease.as_millis() as i64,
                progress
            ];
            let cancel = one(tx, sql::RENEW, p, |r| r.col::<i64>(0))?;
            Ok(cancel.map_or(Renewal::Lost, |c| Renewal::Held { cancel: c != 0 }))
        })
        .await
    }

    async fn finish_trial(&self, claim: &Claim, result: &str) -> Result<bool> {
        let (write, then) = rules::finish_trial(claim, result);
        self.write(move |tx| fenced(tx, &write, &then, now_ms()))
            .await
    }

    async fn end_trial(&self, claim: &Claim, end: &TrialEnd) -> Result<bool> {
        let write = rules::end_trial(claim, end);
        self.write(move |tx| fenced(tx, &write, &[], now_ms()))
            .await
    }

    async fn trial_results(&self, job: &str) -> Result<Vec<String>> {
        let job = job.to_owned();
        self.read(move |c| all(c, sql::TRIAL_RESULTS, [&job], |r| r.col(0)))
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
        let (write, then) = rules::finish_job(claim, info, curve, plots, policies)?;
        self.write(move |tx| {
            if apply(tx, &write)? != 1 {
                return Ok(false);
            }
            apply_all(tx, &then)?;
            Ok(true)
        })
        .await
    }

    async fn expire_node(&self, node: &str) -> Result<usize> {
        let node = node.to_owned();
        self.write(move |tx| {
            let n = exec(tx, sql::EXPIRE_NODE_WORK, [&node])?;
            exec(tx, sql::EXPIRE_NODE_SESSIONS, [&node])?;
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
            let p = params![
                b.name,
                b.kind,
                b.url,
                b.incarnation,
                b.sessions as i64,
                b.running_trials as i64,
                i64::from(b.draining)
            ];
            exec(tx, sql::HEARTBEAT, p).map(drop)
        })
        .await
    }

    async fn nodes(&self) -> Result<Vec<NodeRow>> {
        self.read(|c| all(c, sql::NODES, [], |r| sql::node(r)))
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
                exec(tx, sql::UPSERT_SESSION, params![id, node, url, info, until])?;
            }
            let ids = all(
                tx,
                "SELECT id FROM live_sessions WHERE node = $1",
                [&node],
                |r| r.col::<String>(0),
            )?;
            let live: std::collections::HashSet<&str> = live.iter().map(String::as_str).collect();
            for id in ids.iter().filter(|id| !live.contains(id.as_str())) {
                exec(tx, "DELETE FROM live_sessions WHERE id = $1", [id])?;
            }
            exec(tx, sql::RENEW_SESSIONS, params![node, until]).map(drop)
        })
        .await
    }

    async fn sessions(&self) -> Result<Vec<(SessionRow, bool)>> {
        self.read(|c| all(c, sql::SESSIONS, [None::<String>], |r| sql::session(r)))
            .await
    }

    async fn session(&self, id: &str) -> Result<Option<(SessionRow, bool)>> {
        let id = id.to_owned();
        self.read(move |c| one(c, sql::SESSIONS, [Some(id)], |r| sql::session(r)))
            .await
    }

    async fn prune_sessions(&self, age: Duration) -> Result<usize> {
        self.write(move |tx| exec(tx, sql::PRUNE_SESSIONS, [age.as_millis() as i64]))
            .await
    }

    async fn put_checkpoints(&self, rows: &[super::CheckpointRow]) -> Result<Vec<bool>> {
        let plans: Vec<_> = rows.iter().map(rules::checkpoint_plan).collect();
        self.write(move |tx| {
            plans
                .iter()
                .map(|(fenced, then)| {
                    if apply(tx, fenced)? != 1 {
                        return Ok(false);
                    }
                    apply_all(tx, then)?;
                    Ok(true)
                })
                .collect()
        })
        .await
    }

    async fn orphans(&self, alive_within: Duration) -> Result<Vec<super::Orphan>> {
        let within = alive_within.as_millis() as i64;
        self.read(move |c| all(c, sql::ORPHANS, [within], |r| sql::orphan(r)))
            .await
    }

    async fn orphan(&self, id: &str, alive_within: Duration) -> Result<Option<super::Orphan>> {
        let within = alive_within.as_millis() as i64;
        let id = id.to_owned();
        self.read(move |c| {
            one(c, sql::ORPHAN, rusqlite::params![within, id], |r| {
                sql::orphan(r)
            })
        })
        .await
    }

    async fn adopt(&self, o: &super::Orphan, node: &str) -> Result<Option<super::Adopted>> {
        let take = Write::Adopt {
            id: o.id.clone(),
            from: o.node.clone(),
            epoch: o.epoch,
            to: node.to_owned(),
        };
        let id = o.id.clone();
        self.write(move |tx| {
            if apply(tx, &take)? != 1 {
                return Ok(None);
            }
            let Some((epoch, body)) =
                one(tx, sql::CHECKPOINT, [&id], |r| Ok((r.col(0)?, r.col(1)?)))?
            else {
                return Ok(None);
            };
            let frames: Vec<Vec<u8>> = all(tx, sql::FRAMES, [&id], |r| r.col(0))?;
            Ok(Some(super::Adopted {
                epoch,
                body,
                frames: frames.concat(),
            }))
        })
        .await
    }

    async fn drop_checkpoint(&self, id: &str, node: &str, epoch: i64) -> Result<()> {
        let w = Write::DropCheckpoint {
            id: id.to_owned(),
            node: node.to_owned(),
            epoch,
        };
        let id = id.to_owned();
        self.write(move |tx| {
            apply(tx, &w)?;
            exec(tx, sql::DROP_ORPHAN_FRAMES, [&id]).map(drop)
        })
        .await
    }

    async fn release_node(&self, node: &str) -> Result<usize> {
        let node = node.to_owned();
        self.write(move |tx| exec(tx, sql::RELEASE_NODE, [&node]))
            .await
    }

    async fn once(&self, what: &str, node: &str) -> Result<bool> {
        let (key, node) = (format!("once:{what}"), node.to_owned());
        self.write(move |tx| Ok(exec(tx, sql::ONCE, params![key, node])? == 1))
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
                level: None,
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
                rewinds: vec![],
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
