//! The shared engine: PostgreSQL through tokio-postgres, with a deadpool-postgres pool.
//!
//! Work items are claimed with `FOR UPDATE SKIP LOCKED`: concurrent claimers never wait for each
//! other and never take the same item. Every lease compares times read from the database's own
//! clock (`clock_timestamp()`), so the nodes' clocks do not matter. Locks are always taken work
//! rows first, then the job's row, so claims, cancels and ends of trials cannot deadlock.

use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

use async_trait::async_trait;
use deadpool_postgres::{
    GenericClient, Manager, ManagerConfig, Pool, RecyclingMethod, Transaction,
};
use proto::PlayerPolicy;
use proto::api::{DefaultGuards, GameInfo, GameRecord, JobCurve, JobInfo, PolicyInfo, TrialState};
use tokio_postgres::types::ToSql;
use tokio_postgres::{NoTls, Row};

use super::rules::{
    self, QueueLimits, Write, curve_of, fail_all, job_status, live_view, refuse_all,
};
use super::sql::Columns;
use super::{
    Claim, Cluster, JobRow, NodeBeat, NodeRow, Owned, Renewal, Result, Retention, Rows, SessionRow,
    StorageError, Totals, TrialEnd, Work, sql,
};

/// The schema, one migration per entry; `territory_schema.version` counts those applied.
const MIGRATIONS: &[&str] = &[
    "
CREATE TABLE jobs (
    id TEXT PRIMARY KEY,
    status TEXT NOT NULL,
    created_ms BIGINT NOT NULL,
    info TEXT NOT NULL,
    request TEXT NOT NULL,
    scenario TEXT NOT NULL,
    curve TEXT,
    trials BIGINT NOT NULL,
    cancel_requested BIGINT NOT NULL DEFAULT 0,
    error TEXT,
    started_ms BIGINT,
    finished_ms BIGINT
);
CREATE INDEX jobs_status ON jobs(status);
CREATE TABLE job_plots (
    job TEXT NOT NULL,
    name TEXT NOT NULL,
    png BYTEA NOT NULL,
    PRIMARY KEY (job, name)
);
CREATE TABLE policies (
    id TEXT PRIMARY KEY,
    created_ms BIGINT NOT NULL,
    info TEXT NOT NULL,
    body TEXT NOT NULL
);
CREATE TABLE games (
    id TEXT PRIMARY KEY,
    finished_ms BIGINT NOT NULL,
    info TEXT NOT NULL,
    record TEXT NOT NULL
);
CREATE INDEX games_finished ON games(finished_ms);
CREATE TABLE meta (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE work (
    job TEXT NOT NULL,
    item BIGINT NOT NULL,
    trials BIGINT NOT NULL,
    created_ms BIGINT NOT NULL,
    ready BIGINT NOT NULL,
    status TEXT NOT NULL,
    owner TEXT,
    attempt BIGINT NOT NULL DEFAULT 0,
    lease_until_ms BIGINT,
    progress TEXT,
    result TEXT,
    error TEXT,
    PRIMARY KEY (job, item)
);
CREATE INDEX work_running ON work(lease_until_ms) WHERE status = 'running';
CREATE INDEX work_queued ON work(created_ms, job, item) WHERE status = 'queued' AND ready = 1;
CREATE TABLE nodes (
    name TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    url TEXT,
    incarnation TEXT NOT NULL,
    started_ms BIGINT NOT NULL,
    heartbeat_ms BIGINT NOT NULL,
    sessions BIGINT NOT NULL,
    trials BIGINT NOT NULL
);
CREATE TABLE live_sessions (
    id TEXT PRIMARY KEY,
    node TEXT NOT NULL,
    url TEXT NOT NULL,
    info TEXT NOT NULL,
    lease_until_ms BIGINT NOT NULL
);
CREATE INDEX live_sessions_node ON live_sessions(node);
",
    "
CREATE TABLE owners (
    kind TEXT NOT NULL,
    id TEXT NOT NULL,
    token_hash TEXT NOT NULL,
    PRIMARY KEY (kind, id)
);
ALTER TABLE games ADD COLUMN bytes BIGINT NOT NULL DEFAULT 0;
UPDATE games SET bytes = octet_length(record);
",
    // Who queued a job, for its share of the queue.
    "
ALTER TABLE jobs ADD COLUMN address TEXT;
",
    // A policy's stored bytes, which the store's total (--policies-max-mb) sums.
    "
ALTER TABLE policies ADD COLUMN bytes BIGINT NOT NULL DEFAULT 0;
UPDATE policies SET bytes = octet_length(body);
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
    frames BYTEA NOT NULL,
    PRIMARY KEY (id, first_frame)
);
",
];

/// The key of the advisory lock that serializes the queue's count and insert across nodes.
const QUEUE_LOCK: i64 = 0x7e44_1710;

/// The key of the advisory lock that serializes migrations across nodes starting together.
const MIGRATION_LOCK: i64 = 0x7e44_1709;

/// The database's clock, in Unix milliseconds.
const NOW: &str = "SELECT (extract(epoch FROM clock_timestamp()) * 1000)::bigint";

/// PostgreSQL, shared by every node and worker of a cluster.
#[derive(Clone)]
pub struct PgStore {
    pool: Pool,
}

fn pool_err(e: impl std::fmt::Display) -> StorageError {
    StorageError::Pool(e.to_string())
}

impl PgStore {
    /// One try of `publish_sessions`, `rows` its `changed` as JSON.
    async fn publish_once(
        &self,
        node: &str,
        changed: &[SessionRow],
        rows: &[String],
        live: &[String],
        lease: Duration,
    ) -> Result<()> {
        let mut c = self.client().await?;
        let t = c.transaction().await?;
        let tx = &t;
        let until = Self::now(tx).await? + lease.as_millis() as i64;
        for (r, info) in changed.iter().zip(rows) {
            let p: [&(dyn ToSql + Sync); 5] = [&r.info.id, &node, &r.url, info, &until];
            exec(tx, sql::UPSERT_SESSION, &p).await?;
        }
        exec(
            tx,
            "DELETE FROM live_sessions WHERE node = $1 AND NOT (id = ANY($2))",
            &[&node, &live],
        )
        .await?;
        exec(tx, sql::RENEW_SESSIONS, &[&node, &until]).await?;
        t.commit().await?;
        Ok(())
    }

    /// Connects (failing within 10 s when the database cannot be reached), and migrates.
    pub async fn connect(url: &str) -> Result<Self> {
        let mut cfg = tokio_postgres::Config::from_str(url)
            .map_err(|e| StorageError::Pool(format!("bad database URL: {e}")))?;
        if cfg.get_connect_timeout().is_none() {
            cfg.connect_timeout(Duration::from_secs(10));
        }
        let mgr = Manager::from_config(
            cfg,
            NoTls,
            ManagerConfig {
                recycling_method: RecyclingMethod::Fast,
            },
        );
        let pool = Pool::builder(mgr)
            .max_size(16)
            .runtime(deadpool_postgres::Runtime::Tokio1)
            .wait_timeout(Some(Duration::from_secs(10)))
            .create_timeout(Some(Duration::from_secs(10)))
            .build()
            .map_err(pool_err)?;
        let store = Self { pool };
        store.migrate().await?;
        Ok(store)
    }

    async fn client(&self) -> Result<deadpool_postgres::Object> {
        self.pool.get().await.map_err(pool_err)
    }

    async fn migrate(&self) -> Result<()> {
        let mut c = self.client().await?;
        let tx = c.transaction().await?;
        tx.execute("SELECT pg_advisory_xact_lock($1)", &[&MIGRATION_LOCK])
            .await?;
        tx.batch_execute("CREATE TABLE IF NOT EXISTS territory_schema (version BIGINT NOT NULL)")
            .await?;
        let applied: i64 = tx
            .query_opt("SELECT version FROM territory_schema", &[])
            .await?
            .map_or(0, |r| r.get(0));
        for sql in MIGRATIONS.iter().skip(applied.max(0) as usize) {
            tx.batch_execute(sql).await?;
        }
        tx.execute("DELETE FROM territory_schema", &[]).await?;
        tx.execute(
            "INSERT INTO territory_schema (version) VALUES ($1)",
            &[&(MIGRATIONS.len() as i64)],
        )
        .await?;
        tx.commit().await?;
        Ok(())
    }

    async fn now(tx: &Transaction<'_>) -> Result<i64> {
        Ok(tx.query_one(NOW, &[]).await?.get(0))
    }
}

impl sql::Columns for Row {
    fn col<T: sql::Decode>(&self, i: usize) -> Result<T> {
        Ok(self.try_get(i)?)
    }
}

/// Every row `statement` (of `sql`) reads, each decoded by `f`.
async fn all<T>(
    c: &impl GenericClient,
    statement: &str,
    p: &[&(dyn ToSql + Sync)],
    f: impl Fn(&Row) -> Result<T>,
) -> Result<Vec<T>> {
    c.query(&*sql::pg(statement), p)
        .await?
        .iter()
        .map(f)
        .collect()
}

/// The row `statement` reads, if any, decoded by `f`.
async fn one<T>(
    c: &impl GenericClient,
    statement: &str,
    p: &[&(dyn ToSql + Sync)],
    f: impl FnOnce(&Row) -> Result<T>,
) -> Result<Option<T>> {
    c.query_opt(&*sql::pg(statement), p)
        .await?
        .as_ref()
        .map(f)
        .transpose()
}

/// PostgreSQL aborted the transaction to break a deadlock.
fn deadlocked(e: &tokio_postgres::Error) -> bool {
    e.code() == Some(&tokio_postgres::error::SqlState::T_R_DEADLOCK_DETECTED)
}

/// Runs `statement`; the rows it changed.
async fn exec(c: &impl GenericClient, statement: &str, p: &[&(dyn ToSql + Sync)]) -> Result<u64> {
    Ok(c.execute(&*sql::pg(statement), p).await?)
}

/// Carries out a write of the rules; the rows it changed.
async fn apply(tx: &Transaction<'_>, w: &Write) -> Result<u64> {
    let (statement, values) = sql::write(w);
    let p: Vec<&(dyn ToSql + Sync)> = values
        .iter()
        .map(|v| -> &(dyn ToSql + Sync) {
            match v {
                sql::Value::Text(s) => s,
                sql::Value::Int(i) => i,
                sql::Value::Bytes(b) => b,
            }
        })
        .collect();
    exec(tx, &statement, &p).await
}

/// Carries out each write of a plan, in order.
async fn apply_all(tx: &Transaction<'_>, writes: &[Write]) -> Result<()> {
    for w in writes {
        apply(tx, w).await?;
    }
    Ok(())
}

/// A job's items as the live view reads them.
async fn items(c: &impl GenericClient, job: &str) -> Result<Vec<(TrialState, Vec<f64>)>> {
    all(c, sql::ITEMS, &[&job], |r| sql::item(r, 0)).await
}

/// Carries out [`rules::settle_job`] for `job` (taking the job's row lock).
async fn settle_job(tx: &Transaction<'_>, job: &str, now: i64) -> Result<()> {
    let statement = format!("{} FOR UPDATE", sql::JOB_STATE);
    let Some(state) = one(tx, &statement, &[&job], sql::job_state).await? else {
        return Ok(());
    };
    let items = all(tx, sql::ITEM_STATES, &[&job], sql::item_state).await?;
    apply_all(tx, &rules::settle_job(job, state, &items, now)).await
}

/// Applies a holder's fenced write and, when it held, the writes that follow and the job's
/// settling; whether it held. Finishers of one job take its row lock in turn before what
/// follows, so the last of them sees every other's commit and makes the assembly claimable.
async fn fenced(tx: &Transaction<'_>, fenced: &Write, then: &[Write]) -> Result<bool> {
    if apply(tx, fenced).await? != 1 {
        return Ok(false);
    }
    let job = fenced.job().unwrap_or_default();
    if !then.is_empty() {
        exec(tx, "SELECT 1 FROM jobs WHERE id = $1 FOR UPDATE", &[&job]).await?;
    }
    apply_all(tx, then).await?;
    let now = PgStore::now(tx).await?;
    settle_job(tx, job, now).await?;
    Ok(true)
}

/// The first running item whose lease ran out and that may be claimed again (locked for this
/// transaction); on the way, [`rules::expiry_plan`]'s writes, each followed by its job's
/// settling.
async fn expired(tx: &Transaction<'_>, now: i64) -> Result<Option<rules::Claimable>> {
    let statement = format!("{} FOR UPDATE OF w SKIP LOCKED", sql::EXPIRED);
    let rows = all(tx, &statement, &[&now], sql::expired).await?;
    let (found, writes) = rules::expiry_plan(rows);
    for w in &writes {
        apply(tx, w).await?;
        settle_job(tx, w.job().unwrap_or_default(), now).await?;
    }
    Ok(found)
}

#[async_trait]
impl Rows for PgStore {
    fn engine(&self) -> &'static str {
        "postgres"
    }

    fn check_space(&self) -> Result<u64> {
        Ok(u64::MAX)
    }

    fn min_free(&self) -> u64 {
        0
    }

    async fn totals(&self) -> Result<Totals> {
        sql::totals(&self.client().await?.query_one(sql::TOTALS, &[]).await?)
    }

    async fn is_empty(&self) -> Result<bool> {
        let r = self.client().await?.query_one(sql::STORED, &[]).await?;
        Ok(r.get::<_, i64>(0) == 0)
    }

    async fn prune_games(&self, rule: Retention) -> Result<usize> {
        let mut c = self.client().await?;
        let t = c.transaction().await?;
        let tx = &t;
        let now = Self::now(tx).await?;
        let before = now.saturating_sub(rule.max_age_ms);
        let old = exec(tx, sql::PRUNE_BY_AGE, &[&before]).await?;
        let over = exec(tx, sql::PRUNE_BY_COUNT, &[&(rule.keep as i64)]).await?;
        let max = i64::try_from(rule.max_bytes).unwrap_or(i64::MAX);
        let heavy = exec(tx, sql::PRUNE_BY_BYTES, &[&max]).await?;
        let out = (old + over + heavy) as usize;
        t.commit().await?;
        Ok(out)
    }

    async fn put_job(&self, row: &JobRow, queue: Option<QueueLimits>) -> Result<()> {
        let writes = rules::new_job(row)?;
        let mut c = self.client().await?;
        let t = c.transaction().await?;
        let tx = &t;
        if let Some(limits) = queue {
            // Under READ COMMITTED two nodes' transactions would both count the queue
            // before either inserts: the lock, held to the commit, puts them one after
            // the other.
            exec(tx, "SELECT pg_advisory_xact_lock($1)", &[&QUEUE_LOCK]).await?;
            let r = tx.query_one(sql::QUEUED_JOBS, &[&row.address]).await?;
            rules::admit_job(
                r.get::<_, i64>(0) as u64,
                r.get::<_, i64>(1) as u64,
                row.address.as_deref(),
                limits,
            )?;
        }
        let out = apply_all(tx, &writes).await?;
        t.commit().await?;
        Ok(out)
    }

    async fn job(&self, id: &str) -> Result<Option<JobRow>> {
        let c = self.client().await?;
        let row = one(&c, sql::JOB_ROW, &[&id], |r| {
            Ok((
                sql::job_columns(r, 0)?,
                sql::json(r, 5)?,
                sql::json(r, 6)?,
                r.col(7)?,
            ))
        })
        .await?;
        let Some((cols, request, scenario, address)) = row else {
            return Ok(None);
        };
        let mut info = cols.view()?;
        live_view(&mut info, items(&c, id).await?);
        Ok(Some(JobRow {
            info,
            request,
            scenario,
            address,
        }))
    }

    async fn jobs_page(&self, limit: usize, before: Option<&str>) -> Result<Vec<JobInfo>> {
        let c = self.client().await?;
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        let rows = c.query(sql::JOBS_PAGE, &[&before, &limit]).await?;
        let ids: Vec<String> = rows.iter().map(|r| r.get(5)).collect();
        // Every listed job's items in one query: the job's id first, then `sql::ITEMS`' columns.
        let items = all(
            &c,
            "SELECT job, item, status, owner, attempt, progress FROM work WHERE job = ANY($1) ORDER BY job, item",
            &[&ids],
            |r| Ok((r.col::<String>(0)?, sql::item(r, 1)?)),
        )
        .await?;
        let mut by_job: std::collections::HashMap<String, Vec<(TrialState, Vec<f64>)>> =
            Default::default();
        for (job, item) in items {
            by_job.entry(job).or_default().push(item);
        }
        rows.iter()
            .map(|r| {
                let mut info = sql::job_columns(r, 0)?.view()?;
                let items = by_job.remove(&info.id).unwrap_or_default();
                live_view(&mut info, items);
                Ok(info)
            })
            .collect()
    }

    async fn job_curve(&self, id: &str) -> Result<Option<JobCurve>> {
        let c = self.client().await?;
        match one(&c, sql::JOB_CURVE, &[&id], |r| r.col::<Option<String>>(0)).await? {
            None => Ok(None),
            Some(Some(s)) => Ok(Some(serde_json::from_str(&s)?)),
            Some(None) => {
                let payoffs: Vec<Vec<f64>> =
                    items(&c, id).await?.into_iter().map(|(_, p)| p).collect();
                Ok(Some(curve_of(&payoffs, None)))
            }
        }
    }

    async fn job_plot(&self, id: &str, name: &str) -> Result<Option<Vec<u8>>> {
        one(&self.client().await?, sql::JOB_PLOT, &[&id, &name], |r| {
            r.col(0)
        })
        .await
    }

    async fn cancel_job(&self, id: &str) -> Result<Option<JobInfo>> {
        {
            let mut c = self.client().await?;
            let tx = c.transaction().await?;
            let Some(status) = one(&tx, sql::JOB_STATUS, &[&id], |r| r.col::<String>(0)).await?
            else {
                return Ok(None);
            };
            let now = Self::now(&tx).await?;
            apply_all(&tx, &rules::cancel_job(id, job_status(&status)?)?).await?;
            settle_job(&tx, id, now).await?;
            tx.commit().await?;
        }
        Ok(self.job(id).await?.map(|r| r.info))
    }

    async fn fail_job(&self, id: &str, reason: &str) -> Result<()> {
        exec(&self.client().await?, sql::FAIL_JOB, &[&id, &reason]).await?;
        Ok(())
    }

    async fn put_policies(&self, items: &[(PolicyInfo, PlayerPolicy)]) -> Result<()> {
        let writes = rules::new_policies(items)?;
        let mut c = self.client().await?;
        let t = c.transaction().await?;
        let tx = &t;

        let out = apply_all(tx, &writes).await?;
        t.commit().await?;
        Ok(out)
    }

    async fn policy(&self, id: &str) -> Result<Option<(PolicyInfo, PlayerPolicy)>> {
        one(&self.client().await?, sql::POLICY, &[&id], |r| {
            Ok((sql::json(r, 0)?, sql::json(r, 1)?))
        })
        .await
    }

    async fn policies(&self) -> Result<Vec<PolicyInfo>> {
        all(&self.client().await?, sql::POLICIES, &[], |r| {
            sql::json(r, 0)
        })
        .await
    }

    async fn policy_sizes(&self) -> Result<Vec<(PolicyInfo, u64)>> {
        all(&self.client().await?, sql::POLICY_SIZES, &[], |r| {
            Ok((sql::json(r, 0)?, r.col::<i64>(1)? as u64))
        })
        .await
    }

    async fn job_requests(&self) -> Result<Vec<proto::api::CreateJob>> {
        all(&self.client().await?, sql::JOB_REQUESTS, &[], |r| {
            sql::json(r, 0)
        })
        .await
    }

    async fn delete_policy(&self, id: &str) -> Result<bool> {
        let mut c = self.client().await?;
        let t = c.transaction().await?;
        let tx = &t;
        let n = exec(tx, sql::DELETE_POLICY, &[&id]).await?;
        exec(tx, sql::DELETE_OWNER, &[&Owned::Policy.as_str(), &id]).await?;
        let out = n > 0;
        t.commit().await?;
        Ok(out)
    }

    async fn set_owner(&self, kind: Owned, ids: &[String], hash: &str) -> Result<()> {
        exec(
            &self.client().await?,
            "INSERT INTO owners (kind, id, token_hash) SELECT $1, unnest($2::text[]), $3
             ON CONFLICT (kind, id) DO UPDATE SET token_hash = excluded.token_hash",
            &[&kind.as_str(), &ids, &hash],
        )
        .await?;
        Ok(())
    }

    async fn owner(&self, kind: Owned, id: &str) -> Result<Option<String>> {
        one(
            &self.client().await?,
            sql::OWNER,
            &[&kind.as_str(), &id],
            |r| r.col(0),
        )
        .await
    }

    async fn put_games(&self, records: Vec<Arc<GameRecord>>) -> Vec<Result<()>> {
        if let Err(e) = self.check_space() {
            return refuse_all(e, records.len());
        }
        let all = |e: StorageError| fail_all(&e, records.len());
        let mut c = match self.client().await {
            Ok(c) => c,
            Err(e) => return all(e),
        };
        let tx = match c.transaction().await {
            Ok(tx) => tx,
            Err(e) => return all(e.into()),
        };
        let mut outcomes = Vec::with_capacity(records.len());
        for (k, g) in records.iter().enumerate() {
            outcomes.push(put_game(&tx, k, g).await);
        }
        match tx.commit().await {
            Ok(()) => outcomes,
            Err(e) => all(e.into()),
        }
    }

    async fn game(&self, id: &str) -> Result<Option<GameRecord>> {
        one(&self.client().await?, sql::GAME, &[&id], |r| {
            sql::json(r, 0)
        })
        .await
    }

    async fn games(&self, limit: usize) -> Result<Vec<GameInfo>> {
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        all(&self.client().await?, sql::GAMES, &[&limit], |r| {
            sql::json(r, 0)
        })
        .await
    }

    async fn default_guards(&self) -> Result<Option<DefaultGuards>> {
        one(&self.client().await?, sql::DEFAULT_GUARDS, &[], |r| {
            sql::json(r, 0)
        })
        .await
    }

    async fn set_default_guards(&self, d: &DefaultGuards) -> Result<()> {
        let value = serde_json::to_string(d)?;
        exec(&self.client().await?, sql::SET_DEFAULT_GUARDS, &[&value]).await?;
        Ok(())
    }
}

/// Game `k` of a batch, under a savepoint of its own: a failing row is undone alone, as on
/// SQLite.
async fn put_game(tx: &Transaction<'_>, k: usize, g: &GameRecord) -> Result<()> {
    let (info, record) = (serde_json::to_string(&g.info)?, serde_json::to_string(g)?);
    let sp = format!("g{k}");
    let _ = tx.batch_execute(&format!("SAVEPOINT {sp}")).await;
    let bytes = (info.len() + record.len()) as i64;
    let p: [&(dyn ToSql + Sync); 5] = [&g.info.id, &g.info.finished_ms, &info, &record, &bytes];
    match tx.execute(sql::INSERT_GAME, &p).await {
        Ok(_) => Ok(()),
        Err(e) => {
            let _ = tx
                .batch_execute(&format!("ROLLBACK TO SAVEPOINT {sp}"))
                .await;
            Err(StorageError::Grouped(e.to_string()))
        }
    }
}

#[async_trait]
impl Work for PgStore {
    async fn claim(&self, node: &str, lease: Duration) -> Result<Option<Claim>> {
        let mut c = self.client().await?;
        let t = c.transaction().await?;
        let tx = &t;
        let now = Self::now(tx).await?;
        // First an item whose holder's lease ran out, else the oldest ready queued one;
        // both through partial indexes, skipping rows other claimers hold.
        let found = match expired(tx, now).await? {
            Some(f) => Some(f),
            None => {
                let next = format!("{} LIMIT 1 FOR UPDATE SKIP LOCKED", sql::NEXT_QUEUED);
                one(tx, &next, &[], sql::claimable).await?
            }
        };
        let (claim, writes) = rules::claim_step(found, node, now, lease.as_millis() as i64);
        apply_all(tx, &writes).await?;
        let out = claim;
        t.commit().await?;
        Ok(out)
    }

    async fn renew(
        &self,
        claim: &Claim,
        lease: Duration,
        progress: Option<&[f64]>,
    ) -> Result<Renewal> {
        let progress = progress.map(serde_json::to_string).transpose()?;
        let cancel = one(
            &self.client().await?,
            sql::RENEW,
            &[
                &claim.job,
                &(claim.item as i64),
                &i64::from(claim.attempt),
                &claim.node,
                &(lease.as_millis() as i64),
                &progress,
            ],
            |r| r.col::<i64>(0),
        )
        .await?;
        Ok(cancel.map_or(Renewal::Lost, |c| Renewal::Held { cancel: c != 0 }))
    }

    async fn finish_trial(&self, claim: &Claim, result: &str) -> Result<bool> {
        let (write, then) = rules::finish_trial(claim, result);
        let mut c = self.client().await?;
        let t = c.transaction().await?;
        let tx = &t;

        let out = fenced(tx, &write, &then).await?;
        t.commit().await?;
        Ok(out)
    }

    async fn end_trial(&self, claim: &Claim, end: &TrialEnd) -> Result<bool> {
        let write = rules::end_trial(claim, end);
        let mut c = self.client().await?;
        let t = c.transaction().await?;
        let tx = &t;

        let out = fenced(tx, &write, &[]).await?;
        t.commit().await?;
        Ok(out)
    }

    async fn trial_results(&self, job: &str) -> Result<Vec<String>> {
        all(&self.client().await?, sql::TRIAL_RESULTS, &[&job], |r| {
            r.col(0)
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
        let (write, then) = rules::finish_job(claim, info, curve, plots, policies)?;
        let mut c = self.client().await?;
        let t = c.transaction().await?;
        let tx = &t;
        if apply(tx, &write).await? != 1 {
            return Ok(false);
        }
        apply_all(tx, &then).await?;
        let out = true;
        t.commit().await?;
        Ok(out)
    }

    async fn expire_node(&self, node: &str) -> Result<usize> {
        let mut c = self.client().await?;
        let t = c.transaction().await?;
        let tx = &t;
        let n = exec(tx, sql::EXPIRE_NODE_WORK, &[&node]).await?;
        exec(tx, sql::EXPIRE_NODE_SESSIONS, &[&node]).await?;
        let out = n as usize;
        t.commit().await?;
        Ok(out)
    }
}

#[async_trait]
impl Cluster for PgStore {
    async fn heartbeat(&self, b: &NodeBeat) -> Result<()> {
        let p: [&(dyn ToSql + Sync); 7] = [
            &b.name,
            &b.kind,
            &b.url,
            &b.incarnation,
            &(b.sessions as i64),
            &(b.running_trials as i64),
            &i64::from(b.draining),
        ];
        exec(&self.client().await?, sql::HEARTBEAT, &p).await?;
        Ok(())
    }

    async fn nodes(&self) -> Result<Vec<NodeRow>> {
        all(&self.client().await?, sql::NODES, &[], sql::node).await
    }

    async fn publish_sessions(
        &self,
        node: &str,
        changed: &[SessionRow],
        live: &[String],
        lease: Duration,
    ) -> Result<()> {
        let rows: Vec<String> = changed
            .iter()
            .map(|r| serde_json::to_string(&r.info))
            .collect::<std::result::Result<_, _>>()?;
        // A session moving between two nodes is in both nodes' publications for a moment; two
        // of them at once may deadlock, and PostgreSQL then aborts one: it is tried again.
        let mut tries = 0;
        loop {
            match self.publish_once(node, changed, &rows, live, lease).await {
                Err(StorageError::Postgres(e)) if tries < 3 && deadlocked(&e) => tries += 1,
                other => return other,
            }
        }
    }

    async fn sessions(&self) -> Result<Vec<(SessionRow, bool)>> {
        all(
            &self.client().await?,
            sql::SESSIONS,
            &[&None::<&str>],
            sql::session,
        )
        .await
    }

    async fn session(&self, id: &str) -> Result<Option<(SessionRow, bool)>> {
        one(
            &self.client().await?,
            sql::SESSIONS,
            &[&Some(id)],
            sql::session,
        )
        .await
    }

    async fn prune_sessions(&self, age: Duration) -> Result<usize> {
        let age = age.as_millis() as i64;
        Ok(exec(&self.client().await?, sql::PRUNE_SESSIONS, &[&age]).await? as usize)
    }

    async fn put_checkpoints(&self, rows: &[super::CheckpointRow]) -> Result<Vec<bool>> {
        let mut c = self.client().await?;
        let mut held = Vec::with_capacity(rows.len());
        for row in rows {
            let (fenced, then) = rules::checkpoint_plan(row);
            let tx = c.transaction().await?;
            if apply(&tx, &fenced).await? != 1 {
                held.push(false);
                continue;
            }
            apply_all(&tx, &then).await?;
            tx.commit().await?;
            held.push(true);
        }
        Ok(held)
    }

    async fn orphans(&self, alive_within: Duration) -> Result<Vec<super::Orphan>> {
        let within = alive_within.as_millis() as i64;
        all(&self.client().await?, sql::ORPHANS, &[&within], sql::orphan).await
    }

    async fn orphan(&self, id: &str, alive_within: Duration) -> Result<Option<super::Orphan>> {
        let within = alive_within.as_millis() as i64;
        one(
            &self.client().await?,
            sql::ORPHAN,
            &[&within, &id],
            sql::orphan,
        )
        .await
    }

    async fn adopt(&self, o: &super::Orphan, node: &str) -> Result<Option<super::Adopted>> {
        let take = Write::Adopt {
            id: o.id.clone(),
            from: o.node.clone(),
            epoch: o.epoch,
            to: node.to_owned(),
        };
        let mut c = self.client().await?;
        let tx = c.transaction().await?;
        if apply(&tx, &take).await? != 1 {
            return Ok(None);
        }
        let Some((epoch, body)) = one(&tx, sql::CHECKPOINT, &[&o.id], |r| {
            Ok((r.col(0)?, r.col(1)?))
        })
        .await?
        else {
            return Ok(None);
        };
        let frames: Vec<Vec<u8>> = all(&tx, sql::FRAMES, &[&o.id], |r| r.col(0)).await?;
        tx.commit().await?;
        Ok(Some(super::Adopted {
            epoch,
            body,
            frames: frames.concat(),
        }))
    }

    async fn drop_checkpoint(&self, id: &str, node: &str, epoch: i64) -> Result<()> {
        let w = Write::DropCheckpoint {
            id: id.to_owned(),
            node: node.to_owned(),
            epoch,
        };
        let mut c = self.client().await?;
        let tx = c.transaction().await?;
        apply(&tx, &w).await?;
        exec(&tx, sql::DROP_ORPHAN_FRAMES, &[&id]).await?;
        tx.commit().await?;
        Ok(())
    }

    async fn release_node(&self, node: &str) -> Result<usize> {
        Ok(exec(&self.client().await?, sql::RELEASE_NODE, &[&node]).await? as usize)
    }

    async fn once(&self, what: &str, node: &str) -> Result<bool> {
        let key = format!("once:{what}");
        Ok(exec(&self.client().await?, sql::ONCE, &[&key, &node]).await? == 1)
    }
}
