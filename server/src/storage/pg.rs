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
use deadpool_postgres::{Manager, ManagerConfig, Pool, RecyclingMethod};
use proto::PlayerPolicy;
use proto::api::{
    DefaultGuards, GameInfo, GameRecord, JobCurve, JobInfo, PolicyInfo, SessionInfo, TrialState,
};
use tokio_postgres::{NoTls, Row, Transaction};

use super::rules::{
    self, Expiry, JobColumns, QueueLimits, Transition, WorkStatus, claim_of, curve_of, fail_all,
    job_status, live_view, on_expiry, refuse_all, settle, trial_state,
};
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

    async fn items(
        c: &impl tokio_postgres::GenericClient,
        job: &str,
    ) -> Result<Vec<(TrialState, Vec<f64>)>> {
        let rows = c.query(sql::ITEMS, &[&job]).await?;
        rows.iter()
            .map(|r| {
                let progress: Option<String> = r.get(4);
                let payoffs = match progress {
                    Some(p) => serde_json::from_str(&p)?,
                    None => Vec::new(),
                };
                let item: i64 = r.get(0);
                let status = WorkStatus::from_column(r.get(1))?;
                Ok((
                    trial_state(item as usize, status, r.get(2), r.get(3)),
                    payoffs,
                ))
            })
            .collect()
    }

    async fn now(tx: &Transaction<'_>) -> Result<i64> {
        Ok(tx.query_one(NOW, &[]).await?.get(0))
    }

    /// Applies [`settle`] to `job` inside `tx` (taking the job's row lock).
    async fn settle_job(tx: &Transaction<'_>, job: &str, now: i64) -> Result<()> {
        let row = tx
            .query_one(
                "SELECT status, cancel_requested FROM jobs WHERE id = $1 FOR UPDATE",
                &[&job],
            )
            .await?;
        let status: String = row.get(0);
        let cancel: i64 = row.get(1);
        if job_status(&status)?.is_final() {
            return Ok(());
        }
        let items: Vec<(WorkStatus, Option<String>)> = tx
            .query("SELECT status, error FROM work WHERE job = $1", &[&job])
            .await?
            .iter()
            .map(|r| Ok((WorkStatus::from_column(r.get(0))?, r.get(1))))
            .collect::<Result<_>>()?;
        if let Some((status, error)) = settle(&items, cancel != 0) {
            tx.execute(sql::END_JOB, &[&job, &status.as_str(), &error, &now])
                .await?;
            tx.execute(sql::CANCEL_QUEUED, &[&job]).await?;
        }
        Ok(())
    }

    /// Moves `claim`'s item by `t` if the claim still holds it; `a` is the result or the
    /// reason.
    async fn fenced(
        tx: &Transaction<'_>,
        claim: &Claim,
        t: Transition,
        a: Option<&str>,
    ) -> Result<bool> {
        let n = tx
            .execute(
                &sql::fenced(t),
                &[
                    &claim.job,
                    &(claim.item as i64),
                    &i64::from(claim.attempt),
                    &claim.node,
                    &a,
                ],
            )
            .await?;
        Ok(n == 1)
    }

    /// The first running item whose lease ran out and that may be claimed again (locked for
    /// this transaction); on the way, items of stopped jobs are cancelled and items that
    /// expired too often fail their job.
    async fn expired(tx: &Transaction<'_>, now: i64) -> Result<Option<(String, i64, i64, i64)>> {
        let rows = tx
            .query(
                &format!("{} FOR UPDATE OF w SKIP LOCKED", sql::EXPIRED),
                &[&now],
            )
            .await?;
        for r in &rows {
            let (job, item, trials, attempt, owner, cancel): (
                String,
                i64,
                i64,
                i64,
                Option<String>,
                i64,
            ) = (r.get(0), r.get(1), r.get(2), r.get(3), r.get(4), r.get(5));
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
                        &sql::expire(WorkStatus::Cancelled),
                        &[&job, &item, &None::<String>],
                    )
                    .await?;
                }
                Expiry::Fail(reason) => {
                    tx.execute(&sql::expire(WorkStatus::Failed), &[&job, &item, &reason])
                        .await?;
                }
            }
            Self::settle_job(tx, &job, now).await?;
        }
        Ok(None)
    }

    async fn session_rows(&self, filter: Option<&str>) -> Result<Vec<(SessionRow, bool)>> {
        let c = self.client().await?;
        let rows = c
            .query(
                &format!(
                    "SELECT info, url, lease_until_ms < ({NOW}) FROM live_sessions
                     WHERE $1::text IS NULL OR id = $1 ORDER BY id"
                ),
                &[&filter],
            )
            .await?;
        rows.iter()
            .map(|r| {
                let info: String = r.get(0);
                let info: SessionInfo = serde_json::from_str(&info)?;
                Ok((
                    SessionRow {
                        info,
                        url: r.get(1),
                    },
                    r.get(2),
                ))
            })
            .collect()
    }
}

fn job_columns(r: &Row) -> JobColumns {
    JobColumns {
        info: r.get(0),
        status: r.get(1),
        error: r.get(2),
        started_ms: r.get(3),
        finished_ms: r.get(4),
    }
}

async fn insert_policies(tx: &Transaction<'_>, items: &[(PolicyInfo, PlayerPolicy)]) -> Result<()> {
    for (info, body) in items {
        let body = serde_json::to_string(body)?;
        tx.execute(
            sql::INSERT_POLICY,
            &[
                &info.id,
                &info.created_ms,
                &serde_json::to_string(info)?,
                &body,
                &(body.len() as i64),
            ],
        )
        .await?;
    }
    Ok(())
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
        let r = self.client().await?.query_one(sql::TOTALS, &[]).await?;
        Ok(Totals {
            jobs: r.get::<_, i64>(0) as u64,
            policies: r.get::<_, i64>(1) as u64,
            games: r.get::<_, i64>(2) as u64,
            queued_jobs: r.get::<_, i64>(3) as u64,
            queued_trials: r.get::<_, i64>(4) as u64,
            policy_bytes: r.get::<_, i64>(5) as u64,
        })
    }

    async fn is_empty(&self) -> Result<bool> {
        let r = self.client().await?.query_one(sql::STORED, &[]).await?;
        Ok(r.get::<_, i64>(0) == 0)
    }

    async fn prune_games(&self, rule: Retention) -> Result<usize> {
        let mut c = self.client().await?;
        let tx = c.transaction().await?;
        let now = Self::now(&tx).await?;
        let old = tx
            .execute(
                "DELETE FROM games WHERE finished_ms < $1",
                &[&now.saturating_sub(rule.max_age_ms)],
            )
            .await?;
        let over = tx
            .execute(
                "DELETE FROM games WHERE id NOT IN (SELECT id FROM games ORDER BY finished_ms DESC, id LIMIT $1)",
                &[&(rule.keep as i64)],
            )
            .await?;
        let heavy = tx
            .execute(
                sql::PRUNE_BY_BYTES,
                &[&i64::try_from(rule.max_bytes).unwrap_or(i64::MAX)],
            )
            .await?;
        tx.commit().await?;
        Ok((old + over + heavy) as usize)
    }

    async fn put_job(&self, row: &JobRow, queue: Option<QueueLimits>) -> Result<()> {
        let mut c = self.client().await?;
        let tx = c.transaction().await?;
        if let Some(limits) = queue {
            // Under READ COMMITTED two nodes' transactions would both count the queue before
            // either inserts: the lock, held to the commit, puts them one after the other.
            tx.execute("SELECT pg_advisory_xact_lock($1)", &[&QUEUE_LOCK])
                .await?;
            let r = tx.query_one(sql::QUEUED_JOBS, &[&row.address]).await?;
            rules::admit_job(
                r.get::<_, i64>(0) as u64,
                r.get::<_, i64>(1) as u64,
                row.address.as_deref(),
                limits,
            )?;
        }
        tx.execute(
            sql::INSERT_JOB,
            &[
                &row.info.id,
                &row.info.status.as_str(),
                &row.info.created_ms,
                &serde_json::to_string(&row.info)?,
                &serde_json::to_string(&row.request)?,
                &serde_json::to_string(&row.scenario)?,
                &(row.info.trials as i64),
                &row.address,
            ],
        )
        .await?;
        tx.execute(
            "INSERT INTO work (job, item, trials, created_ms, ready, status)
             SELECT $1, g, $2, $3, CASE WHEN g < $2 THEN 1 ELSE 0 END, $4 FROM generate_series(0, $2::bigint) g",
            &[
                &row.info.id,
                &(row.info.trials as i64),
                &row.info.created_ms,
                &WorkStatus::Queued.column(),
            ],
        )
        .await?;
        tx.commit().await?;
        Ok(())
    }

    async fn job(&self, id: &str) -> Result<Option<JobRow>> {
        let c = self.client().await?;
        let Some(r) = c
            .query_opt(
                "SELECT info, status, error, started_ms, finished_ms, request, scenario, address FROM jobs WHERE id = $1",
                &[&id],
            )
            .await?
        else {
            return Ok(None);
        };
        let mut info = job_columns(&r).view()?;
        live_view(&mut info, Self::items(&**c, id).await?);
        let (request, scenario): (String, String) = (r.get(5), r.get(6));
        Ok(Some(JobRow {
            info,
            request: serde_json::from_str(&request)?,
            scenario: serde_json::from_str(&scenario)?,
            address: r.get(7),
        }))
    }

    async fn jobs_page(&self, limit: usize, before: Option<&str>) -> Result<Vec<JobInfo>> {
        let c = self.client().await?;
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        let rows = c.query(sql::JOBS_PAGE, &[&before, &limit]).await?;
        let ids: Vec<String> = rows.iter().map(|r| r.get(5)).collect();
        let items = c
            .query(
                "SELECT job, item, status, owner, attempt, progress FROM work WHERE job = ANY($1) ORDER BY job, item",
                &[&ids],
            )
            .await?;
        let mut by_job: std::collections::HashMap<String, Vec<(TrialState, Vec<f64>)>> =
            Default::default();
        for r in &items {
            let progress: Option<String> = r.get(5);
            let payoffs = match progress {
                Some(p) => serde_json::from_str(&p)?,
                None => Vec::new(),
            };
            let item: i64 = r.get(1);
            let status = WorkStatus::from_column(r.get(2))?;
            by_job.entry(r.get(0)).or_default().push((
                trial_state(item as usize, status, r.get(3), r.get(4)),
                payoffs,
            ));
        }
        rows.iter()
            .map(|r| {
                let mut info = job_columns(r).view()?;
                let items = by_job.remove(&info.id).unwrap_or_default();
                live_view(&mut info, items);
                Ok(info)
            })
            .collect()
    }

    async fn job_curve(&self, id: &str) -> Result<Option<JobCurve>> {
        let c = self.client().await?;
        let Some(r) = c
            .query_opt("SELECT curve FROM jobs WHERE id = $1", &[&id])
            .await?
        else {
            return Ok(None);
        };
        if let Some(s) = r.get::<_, Option<String>>(0) {
            return Ok(Some(serde_json::from_str(&s)?));
        }
        let payoffs: Vec<Vec<f64>> = Self::items(&**c, id)
            .await?
            .into_iter()
            .map(|(_, p)| p)
            .collect();
        Ok(Some(curve_of(&payoffs, None)))
    }

    async fn job_plot(&self, id: &str, name: &str) -> Result<Option<Vec<u8>>> {
        Ok(self
            .client()
            .await?
            .query_opt(
                "SELECT png FROM job_plots WHERE job = $1 AND name = $2",
                &[&id, &name],
            )
            .await?
            .map(|r| r.get(0)))
    }

    async fn cancel_job(&self, id: &str) -> Result<Option<JobInfo>> {
        {
            let mut c = self.client().await?;
            let tx = c.transaction().await?;
            let Some(r) = tx
                .query_opt("SELECT status FROM jobs WHERE id = $1", &[&id])
                .await?
            else {
                return Ok(None);
            };
            let status = job_status(r.get(0))?;
            if status.is_final() {
                return Err(StorageError::Final(
                    id.to_owned(),
                    status.as_str().to_owned(),
                ));
            }
            let now = Self::now(&tx).await?;
            // Work rows first, then the job's: the order every transaction takes them in.
            tx.execute(sql::CANCEL_QUEUED, &[&id]).await?;
            tx.execute("UPDATE jobs SET cancel_requested = 1 WHERE id = $1", &[&id])
                .await?;
            Self::settle_job(&tx, id, now).await?;
            tx.commit().await?;
        }
        Ok(self.job(id).await?.map(|r| r.info))
    }

    async fn fail_job(&self, id: &str, reason: &str) -> Result<()> {
        self.client()
            .await?
            .execute(
                &format!(
                    "UPDATE jobs SET status = 'failed', error = $2, finished_ms = ({NOW}), cancel_requested = 1
                     WHERE id = $1 AND status IN ('queued', 'running')"
                ),
                &[&id, &reason],
            )
            .await?;
        Ok(())
    }

    async fn put_policies(&self, items: &[(PolicyInfo, PlayerPolicy)]) -> Result<()> {
        let mut c = self.client().await?;
        let tx = c.transaction().await?;
        insert_policies(&tx, items).await?;
        tx.commit().await?;
        Ok(())
    }

    async fn policy(&self, id: &str) -> Result<Option<(PolicyInfo, PlayerPolicy)>> {
        let row = self
            .client()
            .await?
            .query_opt("SELECT info, body FROM policies WHERE id = $1", &[&id])
            .await?;
        row.map(|r| {
            let (i, b): (String, String) = (r.get(0), r.get(1));
            Ok((serde_json::from_str(&i)?, serde_json::from_str(&b)?))
        })
        .transpose()
    }

    async fn policies(&self) -> Result<Vec<PolicyInfo>> {
        self.client()
            .await?
            .query(
                "SELECT info FROM policies ORDER BY created_ms DESC, id",
                &[],
            )
            .await?
            .iter()
            .map(|r| Ok(serde_json::from_str(r.get::<_, &str>(0))?))
            .collect()
    }

    async fn policy_sizes(&self) -> Result<Vec<(PolicyInfo, u64)>> {
        self.client()
            .await?
            .query(sql::POLICY_SIZES, &[])
            .await?
            .iter()
            .map(|r| {
                Ok((
                    serde_json::from_str(r.get::<_, &str>(0))?,
                    r.get::<_, i64>(1) as u64,
                ))
            })
            .collect()
    }

    async fn job_requests(&self) -> Result<Vec<proto::api::CreateJob>> {
        self.client()
            .await?
            .query(sql::JOB_REQUESTS, &[])
            .await?
            .iter()
            .map(|r| Ok(serde_json::from_str(r.get::<_, &str>(0))?))
            .collect()
    }

    async fn delete_policy(&self, id: &str) -> Result<bool> {
        let mut c = self.client().await?;
        let tx = c.transaction().await?;
        let n = tx
            .execute("DELETE FROM policies WHERE id = $1", &[&id])
            .await?;
        tx.execute(
            "DELETE FROM owners WHERE kind = $1 AND id = $2",
            &[&Owned::Policy.as_str(), &id],
        )
        .await?;
        tx.commit().await?;
        Ok(n > 0)
    }

    async fn set_owner(&self, kind: Owned, ids: &[String], hash: &str) -> Result<()> {
        self.client()
            .await?
            .execute(
                "INSERT INTO owners (kind, id, token_hash) SELECT $1, unnest($2::text[]), $3
                 ON CONFLICT (kind, id) DO UPDATE SET token_hash = excluded.token_hash",
                &[&kind.as_str(), &ids, &hash],
            )
            .await?;
        Ok(())
    }

    async fn owner(&self, kind: Owned, id: &str) -> Result<Option<String>> {
        Ok(self
            .client()
            .await?
            .query_opt(
                "SELECT token_hash FROM owners WHERE kind = $1 AND id = $2",
                &[&kind.as_str(), &id],
            )
            .await?
            .map(|r| r.get(0)))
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
            // A savepoint per game: a failing row is undone alone, as on SQLite.
            let sp = format!("g{k}");
            let row = (|| -> Result<(String, String)> {
                Ok((
                    serde_json::to_string(&g.info)?,
                    serde_json::to_string(&**g)?,
                ))
            })();
            let outcome = match row {
                Err(e) => Err(e),
                Ok((info, record)) => {
                    let _ = tx.batch_execute(&format!("SAVEPOINT {sp}")).await;
                    match tx
                        .execute(
                            "INSERT INTO games (id, finished_ms, info, record, bytes) VALUES ($1, $2, $3, $4, $5)",
                            &[&g.info.id, &g.info.finished_ms, &info, &record, &((info.len() + record.len()) as i64)],
                        )
                        .await
                    {
                        Ok(_) => Ok(()),
                        Err(e) => {
                            let _ = tx.batch_execute(&format!("ROLLBACK TO SAVEPOINT {sp}")).await;
                            Err(StorageError::Grouped(e.to_string()))
                        }
                    }
                }
            };
            outcomes.push(outcome);
        }
        match tx.commit().await {
            Ok(()) => outcomes,
            Err(e) => all(e.into()),
        }
    }

    async fn game(&self, id: &str) -> Result<Option<GameRecord>> {
        self.client()
            .await?
            .query_opt("SELECT record FROM games WHERE id = $1", &[&id])
            .await?
            .map(|r| Ok(serde_json::from_str(r.get::<_, &str>(0))?))
            .transpose()
    }

    async fn games(&self, limit: usize) -> Result<Vec<GameInfo>> {
        self.client()
            .await?
            .query(
                "SELECT info FROM games ORDER BY finished_ms DESC, id LIMIT $1",
                &[&(limit as i64)],
            )
            .await?
            .iter()
            .map(|r| Ok(serde_json::from_str(r.get::<_, &str>(0))?))
            .collect()
    }

    async fn default_guards(&self) -> Result<Option<DefaultGuards>> {
        self.client()
            .await?
            .query_opt("SELECT value FROM meta WHERE key = 'default_guards'", &[])
            .await?
            .map(|r| Ok(serde_json::from_str(r.get::<_, &str>(0))?))
            .transpose()
    }

    async fn set_default_guards(&self, d: &DefaultGuards) -> Result<()> {
        self.client()
            .await?
            .execute(
                "INSERT INTO meta (key, value) VALUES ('default_guards', $1)
                 ON CONFLICT (key) DO UPDATE SET value = excluded.value",
                &[&serde_json::to_string(d)?],
            )
            .await?;
        Ok(())
    }
}

#[async_trait]
impl Work for PgStore {
    async fn claim(&self, node: &str, lease: Duration) -> Result<Option<Claim>> {
        let mut c = self.client().await?;
        let tx = c.transaction().await?;
        let now = Self::now(&tx).await?;
        // First an item whose holder's lease ran out, else the oldest ready queued one; both
        // through partial indexes, skipping rows other claimers hold.
        let found = match Self::expired(&tx, now).await? {
            Some(f) => Some(f),
            None => tx
                .query_opt(
                    &format!("{} LIMIT 1 FOR UPDATE SKIP LOCKED", sql::NEXT_QUEUED),
                    &[],
                )
                .await?
                .map(|r| (r.get(0), r.get(1), r.get(2), r.get(3))),
        };
        let claim = match found {
            None => None,
            Some((job, item, trials, attempt)) => {
                let claim = claim_of(job, item, trials, attempt, node);
                let until = now + lease.as_millis() as i64;
                tx.execute(
                    sql::TAKE,
                    &[&claim.job, &item, &node, &i64::from(claim.attempt), &until],
                )
                .await?;
                tx.execute(sql::START_JOB, &[&claim.job, &now]).await?;
                Some(claim)
            }
        };
        tx.commit().await?;
        Ok(claim)
    }

    async fn renew(
        &self,
        claim: &Claim,
        lease: Duration,
        progress: Option<&[f64]>,
    ) -> Result<Renewal> {
        let progress = progress.map(serde_json::to_string).transpose()?;
        let row = self
            .client()
            .await?
            .query_opt(
                &format!(
                    "UPDATE work SET lease_until_ms = ({NOW}) + $5, progress = COALESCE($6, progress)
                     WHERE {}
                     RETURNING (SELECT cancel_requested FROM jobs WHERE id = $1)",
                    sql::FENCE
                ),
                &[
                    &claim.job,
                    &(claim.item as i64),
                    &i64::from(claim.attempt),
                    &claim.node,
                    &(lease.as_millis() as i64),
                    &progress,
                ],
            )
            .await?;
        Ok(match row {
            None => Renewal::Lost,
            Some(r) => Renewal::Held {
                cancel: r.get::<_, i64>(0) != 0,
            },
        })
    }

    async fn finish_trial(&self, claim: &Claim, result: &str) -> Result<bool> {
        let mut c = self.client().await?;
        let tx = c.transaction().await?;
        let ok = Self::fenced(&tx, claim, Transition::Finish, Some(result)).await?;
        if ok {
            // Finishers of one job take its row lock in turn, so the last of them sees every
            // other's commit and makes the assembly claimable.
            tx.execute("SELECT 1 FROM jobs WHERE id = $1 FOR UPDATE", &[&claim.job])
                .await?;
            tx.execute(sql::READY_ASSEMBLY, &[&claim.job]).await?;
            // A job asked to stop meanwhile (its assembly cancelled) ends here.
            let now = Self::now(&tx).await?;
            Self::settle_job(&tx, &claim.job, now).await?;
        }
        tx.commit().await?;
        Ok(ok)
    }

    async fn end_trial(&self, claim: &Claim, end: &TrialEnd) -> Result<bool> {
        let mut c = self.client().await?;
        let tx = c.transaction().await?;
        let reason = match end {
            TrialEnd::Failed(reason) => Some(reason.as_str()),
            TrialEnd::Cancelled | TrialEnd::Released => None,
        };
        let ok = Self::fenced(&tx, claim, Transition::of(end), reason).await?;
        if ok {
            let now = Self::now(&tx).await?;
            Self::settle_job(&tx, &claim.job, now).await?;
        }
        tx.commit().await?;
        Ok(ok)
    }

    async fn trial_results(&self, job: &str) -> Result<Vec<String>> {
        Ok(self
            .client()
            .await?
            .query(sql::TRIAL_RESULTS, &[&job])
            .await?
            .iter()
            .map(|r| r.get(0))
            .collect())
    }

    async fn finish_job(
        &self,
        claim: &Claim,
        info: &JobInfo,
        curve: &JobCurve,
        plots: &[(&str, Vec<u8>)],
        policies: &[(PolicyInfo, PlayerPolicy)],
    ) -> Result<bool> {
        let mut c = self.client().await?;
        let tx = c.transaction().await?;
        if !Self::fenced(&tx, claim, Transition::Finish, None).await? {
            return Ok(false);
        }
        insert_policies(&tx, policies).await?;
        for (name, png) in plots {
            tx.execute(
                "INSERT INTO job_plots (job, name, png) VALUES ($1, $2, $3)
                 ON CONFLICT (job, name) DO UPDATE SET png = excluded.png",
                &[&info.id, name, png],
            )
            .await?;
        }
        tx.execute(
            sql::FINISH_JOB,
            &[
                &info.id,
                &info.status.as_str(),
                &serde_json::to_string(info)?,
                &serde_json::to_string(curve)?,
                &info.error,
                &info.finished_ms,
            ],
        )
        .await?;
        tx.commit().await?;
        Ok(true)
    }

    async fn expire_node(&self, node: &str) -> Result<usize> {
        let mut c = self.client().await?;
        let tx = c.transaction().await?;
        let n = tx
            .execute(
                "UPDATE work SET lease_until_ms = 0 WHERE owner = $1 AND status = 'running'",
                &[&node],
            )
            .await?;
        tx.execute(
            "UPDATE live_sessions SET lease_until_ms = 0 WHERE node = $1",
            &[&node],
        )
        .await?;
        tx.commit().await?;
        Ok(n as usize)
    }
}

#[async_trait]
impl Cluster for PgStore {
    async fn heartbeat(&self, b: &NodeBeat) -> Result<()> {
        self.client()
            .await?
            .execute(
                &format!(
                    "INSERT INTO nodes (name, kind, url, incarnation, started_ms, heartbeat_ms, sessions, trials)
                     VALUES ($1, $2, $3, $4, ({NOW}), ({NOW}), $5, $6)
                     ON CONFLICT (name) DO UPDATE SET kind = excluded.kind, url = excluded.url,
                         started_ms = CASE WHEN nodes.incarnation = excluded.incarnation THEN nodes.started_ms ELSE excluded.started_ms END,
                         incarnation = excluded.incarnation, heartbeat_ms = excluded.heartbeat_ms,
                         sessions = excluded.sessions, trials = excluded.trials"
                ),
                &[
                    &b.name,
                    &b.kind,
                    &b.url,
                    &b.incarnation,
                    &(b.sessions as i64),
                    &(b.running_trials as i64),
                ],
            )
            .await?;
        Ok(())
    }

    async fn nodes(&self) -> Result<Vec<NodeRow>> {
        let rows = self
            .client()
            .await?
            .query(
                &format!(
                    "SELECT name, kind, url, incarnation, started_ms, heartbeat_ms, sessions, trials,
                            ({NOW}) - heartbeat_ms FROM nodes ORDER BY name"
                ),
                &[],
            )
            .await?;
        Ok(rows
            .iter()
            .map(|r| NodeRow {
                beat: NodeBeat {
                    name: r.get(0),
                    kind: r.get(1),
                    url: r.get(2),
                    incarnation: r.get(3),
                    sessions: r.get::<_, i64>(6) as u64,
                    running_trials: r.get::<_, i64>(7) as u64,
                },
                started_ms: r.get(4),
                heartbeat_ms: r.get(5),
                age_ms: r.get(8),
            })
            .collect())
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
        let mut c = self.client().await?;
        let tx = c.transaction().await?;
        let until = Self::now(&tx).await? + lease.as_millis() as i64;
        for (r, info) in changed.iter().zip(&rows) {
            tx.execute(
                "INSERT INTO live_sessions (id, node, url, info, lease_until_ms) VALUES ($1, $2, $3, $4, $5)
                 ON CONFLICT (id) DO UPDATE SET info = excluded.info, url = excluded.url, lease_until_ms = excluded.lease_until_ms",
                &[&r.info.id, &node, &r.url, info, &until],
            )
            .await?;
        }
        tx.execute(
            "DELETE FROM live_sessions WHERE node = $1 AND NOT (id = ANY($2))",
            &[&node, &live],
        )
        .await?;
        tx.execute(
            "UPDATE live_sessions SET lease_until_ms = $2 WHERE node = $1",
            &[&node, &until],
        )
        .await?;
        tx.commit().await?;
        Ok(())
    }

    async fn sessions(&self) -> Result<Vec<(SessionRow, bool)>> {
        self.session_rows(None).await
    }

    async fn session(&self, id: &str) -> Result<Option<(SessionRow, bool)>> {
        Ok(self.session_rows(Some(id)).await?.pop())
    }

    async fn prune_sessions(&self, age: Duration) -> Result<usize> {
        Ok(self
            .client()
            .await?
            .execute(
                &format!("DELETE FROM live_sessions WHERE lease_until_ms < ({NOW}) - $1"),
                &[&(age.as_millis() as i64)],
            )
            .await? as usize)
    }

    async fn once(&self, what: &str, node: &str) -> Result<bool> {
        let n = self
            .client()
            .await?
            .execute(
                "INSERT INTO meta (key, value) VALUES ($1, $2) ON CONFLICT (key) DO NOTHING",
                &[&format!("once:{what}"), &node],
            )
            .await?;
        Ok(n == 1)
    }
}
