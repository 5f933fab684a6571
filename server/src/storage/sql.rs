//! The statements both engines run, written once in PostgreSQL's `$N` placeholders: PostgreSQL
//! reads each through [`pg`], SQLite through [`sqlite`], which writes them `?N` (numbered, so
//! the order in which placeholders appear does not matter on either engine). `{now}` in a
//! statement is the database's clock in Unix milliseconds (PostgreSQL's, so that nodes whose
//! clocks disagree agree on leases; SQLite's is the machine's). Also here: the statement and
//! parameters of each of the rules' [`Write`]s, and the decoding of the rows both read alike,
//! through [`Columns`], which either driver's row is.

use std::borrow::Cow;

use proto::api::{SessionInfo, TrialState};

use super::rules::{self, Claimable, Expired, JobColumns, Transition, WorkStatus, Write};
use super::{NodeBeat, NodeRow, Result, SessionRow, Totals};

/// PostgreSQL's clock, in Unix milliseconds (`clock_timestamp()`: the time now, not the
/// transaction's start).
pub const PG_NOW: &str = "(extract(epoch FROM clock_timestamp()) * 1000)::bigint";

/// SQLite's clock, in Unix milliseconds (`julianday('now')` is kept to the millisecond).
const SQLITE_NOW: &str = "CAST(ROUND((julianday('now') - 2440587.5) * 86400000) AS INTEGER)";

/// A statement as PostgreSQL reads it: `{now}` its clock.
pub fn pg(statement: &str) -> Cow<'_, str> {
    if statement.contains("{now}") {
        Cow::Owned(statement.replace("{now}", PG_NOW))
    } else {
        Cow::Borrowed(statement)
    }
}

/// A statement as SQLite reads it: numbered `?N` for `$N`, without PostgreSQL's casts, and
/// `{now}` its clock.
pub fn sqlite(statement: &str) -> String {
    statement
        .replace("$1::text", "$1")
        .replace('$', "?")
        .replace("{now}", SQLITE_NOW)
}

/// The text of [`FENCE`], for the statements that name it.
macro_rules! fence {
    () => {
        "job = $1 AND item = $2 AND attempt = $3 AND owner = $4 AND status = 'running'"
    };
}

/// A value a [`Write`] binds: each engine binds it with its driver's own conversion.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Text(Option<String>),
    Int(Option<i64>),
    Bytes(Vec<u8>),
}

fn text(s: &str) -> Value {
    Value::Text(Some(s.to_owned()))
}

fn int(i: i64) -> Value {
    Value::Int(Some(i))
}

/// A statement and what it binds.
type Bound = (Cow<'static, str>, Vec<Value>);

/// The statement that carries out `w`, and what it binds.
pub fn write(w: &Write) -> Bound {
    new_row(w)
        .or_else(|| work(w))
        .or_else(|| checkpoint(w))
        .expect("every write is a new row, a change of a job's work or a session's checkpoint")
}

/// The statement of a write of a session's checkpoint.
fn checkpoint(w: &Write) -> Option<Bound> {
    Some(match w {
        Write::Checkpoint {
            id,
            node,
            epoch,
            tick,
            handed,
            body,
        } => (
            PUT_CHECKPOINT.into(),
            vec![
                text(id),
                text(node),
                int(*epoch),
                int(*tick),
                int(i64::from(*handed)),
                text(body),
            ],
        ),
        Write::ClearFrames { id } => (CLEAR_FRAMES.into(), vec![text(id)]),
        Write::Frames { id, first, rows } => (
            PUT_FRAMES.into(),
            vec![text(id), int(*first), Value::Bytes(rows.clone())],
        ),
        Write::Release { id, node, epoch } => {
            (RELEASE.into(), vec![text(id), text(node), int(*epoch)])
        }
        Write::Adopt {
            id,
            from,
            epoch,
            to,
        } => (
            ADOPT.into(),
            vec![text(id), text(from), int(*epoch), text(to)],
        ),
        Write::DropCheckpoint { id, node, epoch } => (
            DROP_CHECKPOINT.into(),
            vec![text(id), text(node), int(*epoch)],
        ),
        _ => return None,
    })
}

/// A checkpoint of session `$1` by its holder `$2` at epoch `$3`: a first one, or over the
/// holder's own (a fenced holder's changes nothing).
pub const PUT_CHECKPOINT: &str =
    "INSERT INTO session_checkpoints (id, node, epoch, tick, handed, released_by, body, updated_ms)
     VALUES ($1, $2, $3, $4, $5, NULL, $6, {now})
     ON CONFLICT (id) DO UPDATE SET tick = excluded.tick, handed = excluded.handed,
         body = excluded.body, updated_ms = excluded.updated_ms
     WHERE session_checkpoints.node = excluded.node AND session_checkpoints.epoch = excluded.epoch";

pub const CLEAR_FRAMES: &str = "DELETE FROM session_frames WHERE id = $1";

pub const PUT_FRAMES: &str =
    "INSERT INTO session_frames (id, first_frame, frames) VALUES ($1, $2, $3)
     ON CONFLICT (id, first_frame) DO UPDATE SET frames = excluded.frames";

/// The holder `$2` at epoch `$3` lets session `$1` go.
pub const RELEASE: &str =
    "UPDATE session_checkpoints SET released_by = node, node = '', updated_ms = {now}
     WHERE id = $1 AND node = $2 AND epoch = $3";

/// Node `$4` takes session `$1` from `$2` at epoch `$3`, if no one did since.
pub const ADOPT: &str = "UPDATE session_checkpoints SET node = $4, epoch = epoch + 1, released_by = NULL, updated_ms = {now}
     WHERE id = $1 AND node = $2 AND epoch = $3";

pub const DROP_CHECKPOINT: &str =
    "DELETE FROM session_checkpoints WHERE id = $1 AND node = $2 AND epoch = $3";

/// The frames of sessions whose checkpoint is gone.
pub const DROP_ORPHAN_FRAMES: &str = "DELETE FROM session_frames WHERE id = $1 AND NOT EXISTS (SELECT 1 FROM session_checkpoints c WHERE c.id = $1)";

/// Every node `$1` holds, released.
pub const RELEASE_NODE: &str = "UPDATE session_checkpoints SET released_by = NULL, node = '', updated_ms = {now} WHERE node = $1";

/// The checkpoints no alive node holds: released, or of a node that has not beaten for `$1`
/// milliseconds (or never registered).
pub const ORPHANS: &str =
    "SELECT c.id, c.node, c.epoch, c.tick, c.handed, c.released_by, {now} - c.updated_ms
     FROM session_checkpoints c
     WHERE c.node = '' OR NOT EXISTS (
         SELECT 1 FROM nodes n WHERE n.name = c.node AND n.heartbeat_ms >= {now} - $1)
     ORDER BY c.id";

/// Session `$2`'s row of [`ORPHANS`], if it is one.
pub const ORPHAN: &str =
    "SELECT c.id, c.node, c.epoch, c.tick, c.handed, c.released_by, {now} - c.updated_ms
     FROM session_checkpoints c
     WHERE c.id = $2 AND (c.node = '' OR NOT EXISTS (
         SELECT 1 FROM nodes n WHERE n.name = c.node AND n.heartbeat_ms >= {now} - $1))";

/// An adopted checkpoint's body and epoch.
pub const CHECKPOINT: &str = "SELECT epoch, body FROM session_checkpoints WHERE id = $1";

/// A session's frames in order.
pub const FRAMES: &str = "SELECT frames FROM session_frames WHERE id = $1 ORDER BY first_frame";

/// A row of [`ORPHANS`].
pub fn orphan(r: &impl Columns) -> Result<super::Orphan> {
    Ok(super::Orphan {
        id: r.col(0)?,
        node: r.col(1)?,
        epoch: r.col(2)?,
        tick: count(r, 3)?,
        handed: r.col::<i64>(4)? != 0,
        released_by: r.col(5)?,
        age_ms: r.col(6)?,
    })
}

/// The statement of a write that adds rows (or a job's final view).
fn new_row(w: &Write) -> Option<Bound> {
    use Value::{Bytes, Int, Text};
    Some(match w {
        Write::InsertJob {
            job,
            status,
            created_ms,
            info,
            request,
            scenario,
            trials,
            address,
        } => (
            INSERT_JOB.into(),
            vec![
                text(job),
                text(status.as_str()),
                int(*created_ms),
                text(info),
                text(request),
                text(scenario),
                int(*trials),
                Text(address.clone()),
            ],
        ),
        Write::InsertItems {
            job,
            trials,
            created_ms,
        } => (
            INSERT_ITEMS.into(),
            vec![
                text(job),
                int(*trials),
                int(*created_ms),
                text(WorkStatus::Queued.column()),
            ],
        ),
        Write::InsertPolicy {
            id,
            created_ms,
            info,
            body,
        } => (
            INSERT_POLICY.into(),
            vec![
                text(id),
                int(*created_ms),
                text(info),
                text(body),
                int(body.len() as i64),
            ],
        ),
        Write::InsertPlot { job, name, png } => (
            INSERT_PLOT.into(),
            vec![text(job), text(name), Bytes(png.clone())],
        ),
        Write::FinishJob {
            job,
            status,
            info,
            curve,
            error,
            finished_ms,
        } => (
            FINISH_JOB.into(),
            vec![
                text(job),
                text(status.as_str()),
                text(info),
                text(curve),
                Text(error.clone()),
                Int(*finished_ms),
            ],
        ),
        _ => return None,
    })
}

/// The statement of a write that moves a job or its work items.
fn work(w: &Write) -> Option<Bound> {
    use Value::Text;
    let fence = |c: &super::Claim| {
        vec![
            text(&c.job),
            int(c.item as i64),
            int(c.attempt.into()),
            text(&c.node),
        ]
    };
    Some(match w {
        Write::RequestCancel { job } => (REQUEST_CANCEL.into(), vec![text(job)]),
        Write::CancelQueued { job } => (CANCEL_QUEUED.into(), vec![text(job)]),
        Write::EndJob {
            job,
            status,
            error,
            at,
        } => (
            END_JOB.into(),
            vec![text(job), text(status.as_str()), text(error), int(*at)],
        ),
        Write::Expire {
            job,
            item,
            to,
            error,
        } => (
            expire(*to).into(),
            vec![text(job), int(*item), Text(error.clone())],
        ),
        Write::Take { claim, until } => (
            TAKE.into(),
            vec![
                text(&claim.job),
                int(claim.item as i64),
                text(&claim.node),
                int(claim.attempt.into()),
                int(*until),
            ],
        ),
        Write::StartJob { job, at } => (START_JOB.into(), vec![text(job), int(*at)]),
        Write::Fenced {
            claim,
            transition,
            arg,
        } => {
            let mut values = fence(claim);
            values.push(Text(arg.clone()));
            (fenced(*transition).into(), values)
        }
        Write::ReadyAssembly { job } => (READY_ASSEMBLY.into(), vec![text(job)]),
        _ => return None,
    })
}

/// A type both drivers read from a column.
pub trait Decode: rusqlite::types::FromSql + for<'a> tokio_postgres::types::FromSql<'a> {}

impl<T: rusqlite::types::FromSql + for<'a> tokio_postgres::types::FromSql<'a>> Decode for T {}

/// A row of either driver: its `i`-th column, as `T`.
pub trait Columns {
    fn col<T: Decode>(&self, i: usize) -> Result<T>;
}

/// A count, as the database holds it (a `BIGINT`).
fn count(r: &impl Columns, i: usize) -> Result<u64> {
    Ok(r.col::<i64>(i)?.max(0) as u64)
}

/// The columns of [`TOTALS`].
pub fn totals(r: &impl Columns) -> Result<Totals> {
    Ok(Totals {
        jobs: count(r, 0)?,
        policies: count(r, 1)?,
        games: count(r, 2)?,
        queued_jobs: count(r, 3)?,
        queued_trials: count(r, 4)?,
        policy_bytes: count(r, 5)?,
    })
}

/// A job's columns as `rules::JobColumns` reads them (`info, status, error, started_ms,
/// finished_ms`), from column `at` on.
pub fn job_columns(r: &impl Columns, at: usize) -> Result<JobColumns> {
    Ok(JobColumns {
        info: r.col(at)?,
        status: r.col(at + 1)?,
        error: r.col(at + 2)?,
        started_ms: r.col(at + 3)?,
        finished_ms: r.col(at + 4)?,
    })
}

/// A row of [`ITEMS`] (from column `at` on): a trial's state and its payoffs so far.
pub fn item(r: &impl Columns, at: usize) -> Result<(TrialState, Vec<f64>)> {
    let payoffs = match r.col::<Option<String>>(at + 4)? {
        Some(p) => serde_json::from_str(&p)?,
        None => Vec::new(),
    };
    let status = WorkStatus::from_column(&r.col::<String>(at + 1)?)?;
    let item = r.col::<i64>(at)? as usize;
    let state = rules::trial_state(item, status, r.col(at + 2)?, r.col(at + 3)?);
    Ok((state, payoffs))
}

/// A row of [`JOB_STATE`].
pub fn job_state(r: &impl Columns) -> Result<rules::JobState> {
    Ok(rules::JobState {
        status: rules::job_status(&r.col::<String>(0)?)?,
        cancel_requested: r.col::<i64>(1)? != 0,
    })
}

/// A row of [`ITEM_STATES`].
pub fn item_state(r: &impl Columns) -> Result<(WorkStatus, Option<String>)> {
    Ok((WorkStatus::from_column(&r.col::<String>(0)?)?, r.col(1)?))
}

/// A row of [`NEXT_QUEUED`] (the first columns of [`EXPIRED`]).
pub fn claimable(r: &impl Columns) -> Result<Claimable> {
    Ok(Claimable {
        job: r.col(0)?,
        item: r.col(1)?,
        trials: r.col(2)?,
        attempt: r.col(3)?,
    })
}

/// A row of [`EXPIRED`].
pub fn expired(r: &impl Columns) -> Result<Expired> {
    Ok(Expired {
        item: claimable(r)?,
        owner: r.col(4)?,
        cancel_requested: r.col::<i64>(5)? != 0,
    })
}

/// A row of [`NODES`].
pub fn node(r: &impl Columns) -> Result<NodeRow> {
    Ok(NodeRow {
        beat: NodeBeat {
            name: r.col(0)?,
            kind: r.col(1)?,
            url: r.col(2)?,
            incarnation: r.col(3)?,
            sessions: count(r, 6)?,
            running_trials: count(r, 7)?,
            draining: r.col::<i64>(9)? != 0,
        },
        started_ms: r.col(4)?,
        heartbeat_ms: r.col(5)?,
        age_ms: r.col(8)?,
    })
}

/// A row of [`SESSIONS`]: the session and whether its lease ran out.
pub fn session(r: &impl Columns) -> Result<(SessionRow, bool)> {
    let info: SessionInfo = serde_json::from_str(&r.col::<String>(0)?)?;
    Ok((
        SessionRow {
            info,
            url: r.col(1)?,
        },
        r.col(2)?,
    ))
}

/// A column of JSON, parsed.
pub fn json<T: serde::de::DeserializeOwned>(r: &impl Columns, i: usize) -> Result<T> {
    Ok(serde_json::from_str(&r.col::<String>(i)?)?)
}

/// What is stored, for `/health`: jobs, policies, games, jobs none of whose items has been
/// claimed yet, and trials waiting for a claim (the assemblies, which wait for their trials,
/// are not counted; the partial index of claimable items serves this count).
pub const TOTALS: &str = "SELECT (SELECT COUNT(*) FROM jobs), (SELECT COUNT(*) FROM policies), (SELECT COUNT(*) FROM games),
    (SELECT COUNT(*) FROM jobs WHERE status = 'queued'),
    (SELECT COUNT(*) FROM work WHERE status = 'queued' AND ready = 1 AND item < trials),
    (SELECT CAST(COALESCE(SUM(bytes), 0) AS BIGINT) FROM policies)";

/// A new policy's row: its body's JSON and that JSON's length in bytes, which the store's total
/// sums.
pub const INSERT_POLICY: &str =
    "INSERT INTO policies (id, created_ms, info, body, bytes) VALUES ($1, $2, $3, $4, $5)";

/// Every policy's info and stored bytes, oldest first.
pub const POLICY_SIZES: &str = "SELECT info, bytes FROM policies ORDER BY created_ms, id";

/// Every job's request.
pub const JOB_REQUESTS: &str = "SELECT request FROM jobs";

/// Jobs waiting for their first claim: in all, and queued by the address `$1`.
pub const QUEUED_JOBS: &str =
    "SELECT COUNT(*), COUNT(*) FILTER (WHERE address = $1) FROM jobs WHERE status = 'queued'";

/// A new job's row.
pub const INSERT_JOB: &str = "INSERT INTO jobs (id, status, created_ms, info, request, scenario, trials, address) VALUES ($1, $2, $3, $4, $5, $6, $7, $8)";

/// Whether nothing has ever been stored.
pub const STORED: &str = "SELECT (SELECT COUNT(*) FROM jobs) + (SELECT COUNT(*) FROM policies) + (SELECT COUNT(*) FROM games) + (SELECT COUNT(*) FROM meta)";

/// Deletes the oldest games past the newest that fit in `$1` bytes.
pub const PRUNE_BY_BYTES: &str = "DELETE FROM games WHERE id IN (SELECT id FROM (SELECT id, SUM(bytes) OVER (ORDER BY finished_ms DESC, id ROWS UNBOUNDED PRECEDING) AS total FROM games) t WHERE total > CAST($1 AS BIGINT))";

/// Jobs after the cursor `$1` (a job id; none: from the newest), newest first, at most `$2`;
/// the job's id last. SQLite reads `$1::text` as a column named `text`, so its copy drops the
/// cast (`sqlite::q`).
pub const JOBS_PAGE: &str = "SELECT info, status, error, started_ms, finished_ms, id FROM jobs
     WHERE $1::text IS NULL
        OR created_ms < (SELECT created_ms FROM jobs WHERE id = $1)
        OR (created_ms = (SELECT created_ms FROM jobs WHERE id = $1) AND id > $1)
     ORDER BY created_ms DESC, id LIMIT $2";

/// A job's row: its `rules::JobColumns`, then its request, scenario and address.
pub const JOB_ROW: &str = "SELECT info, status, error, started_ms, finished_ms, request, scenario, address FROM jobs WHERE id = $1";

/// A job's status, alone.
pub const JOB_STATUS: &str = "SELECT status FROM jobs WHERE id = $1";

/// A job's stored curve (none while it runs).
pub const JOB_CURVE: &str = "SELECT curve FROM jobs WHERE id = $1";

/// A plot `$2` of job `$1`.
pub const JOB_PLOT: &str = "SELECT png FROM job_plots WHERE job = $1 AND name = $2";

/// A job's state as `rules::settle_job` reads it.
pub const JOB_STATE: &str = "SELECT status, cancel_requested FROM jobs WHERE id = $1";

/// The states of a job's items as `rules::settle` reads them.
pub const ITEM_STATES: &str = "SELECT status, error FROM work WHERE job = $1";

/// A job that could not start at all fails, with the reason `$2`.
pub const FAIL_JOB: &str =
    "UPDATE jobs SET status = 'failed', error = $2, finished_ms = {now}, cancel_requested = 1
     WHERE id = $1 AND status IN ('queued', 'running')";

/// A job is asked to stop.
pub const REQUEST_CANCEL: &str = "UPDATE jobs SET cancel_requested = 1 WHERE id = $1";

/// A new job's items (`$2` trials, `$4` their status): items `0..$2` ready at once, the
/// assembly (`$2`) once every trial is done.
pub const INSERT_ITEMS: &str =
    "WITH RECURSIVE g(n) AS (SELECT CAST(0 AS BIGINT) UNION ALL SELECT n + 1 FROM g WHERE n < $2)
     INSERT INTO work (job, item, trials, created_ms, ready, status)
     SELECT $1, n, $2, $3, CASE WHEN n < $2 THEN 1 ELSE 0 END, $4 FROM g";

/// A policy's view and body.
pub const POLICY: &str = "SELECT info, body FROM policies WHERE id = $1";

/// Every policy's view, newest first.
pub const POLICIES: &str = "SELECT info FROM policies ORDER BY created_ms DESC, id";

/// Deletes a policy.
pub const DELETE_POLICY: &str = "DELETE FROM policies WHERE id = $1";

/// Deletes the owner of thing `$2` of kind `$1`.
pub const DELETE_OWNER: &str = "DELETE FROM owners WHERE kind = $1 AND id = $2";

/// The owner's hash of thing `$2` of kind `$1`.
pub const OWNER: &str = "SELECT token_hash FROM owners WHERE kind = $1 AND id = $2";

/// A finished game's row.
pub const INSERT_GAME: &str =
    "INSERT INTO games (id, finished_ms, info, record, bytes) VALUES ($1, $2, $3, $4, $5)";

/// A game's record.
pub const GAME: &str = "SELECT record FROM games WHERE id = $1";

/// The newest `$1` games' views, newest first.
pub const GAMES: &str = "SELECT info FROM games ORDER BY finished_ms DESC, id LIMIT $1";

/// Deletes the games finished before `$1`.
pub const PRUNE_BY_AGE: &str = "DELETE FROM games WHERE finished_ms < $1";

/// Deletes the games past the newest `$1`.
pub const PRUNE_BY_COUNT: &str = "DELETE FROM games WHERE id NOT IN (SELECT id FROM games ORDER BY finished_ms DESC, id LIMIT $1)";

/// The default guards.
pub const DEFAULT_GUARDS: &str = "SELECT value FROM meta WHERE key = 'default_guards'";

/// Sets the default guards to `$1`.
pub const SET_DEFAULT_GUARDS: &str = "INSERT INTO meta (key, value) VALUES ('default_guards', $1)
     ON CONFLICT (key) DO UPDATE SET value = excluded.value";

/// The once-per-cluster flag `$1`, taken by `$2` unless it was.
pub const ONCE: &str = "INSERT INTO meta (key, value) VALUES ($1, $2) ON CONFLICT (key) DO NOTHING";

/// A job's plot `$2`, replacing one of that name.
pub const INSERT_PLOT: &str = "INSERT INTO job_plots (job, name, png) VALUES ($1, $2, $3)
     ON CONFLICT (job, name) DO UPDATE SET png = excluded.png";

/// A holder's renewal, fenced: its lease runs `$5` more milliseconds, its progress is `$6`
/// when given; returns its job's stop request.
pub const RENEW: &str = concat!(
    "UPDATE work SET lease_until_ms = {now} + $5, progress = COALESCE($6, progress)
     WHERE ",
    fence!(),
    "
     RETURNING (SELECT cancel_requested FROM jobs WHERE id = $1)"
);

/// Every lease node `$1` holds runs out now.
pub const EXPIRE_NODE_WORK: &str =
    "UPDATE work SET lease_until_ms = 0 WHERE owner = $1 AND status = 'running'";

/// Every session node `$1` published is lost now.
pub const EXPIRE_NODE_SESSIONS: &str =
    "UPDATE live_sessions SET lease_until_ms = 0 WHERE node = $1";

/// A node's heartbeat, stamped with the store's clock; a new incarnation starts again.
pub const HEARTBEAT: &str = "INSERT INTO nodes (name, kind, url, incarnation, started_ms, heartbeat_ms, sessions, trials, draining)
     VALUES ($1, $2, $3, $4, {now}, {now}, $5, $6, $7)
     ON CONFLICT (name) DO UPDATE SET kind = excluded.kind, url = excluded.url,
         started_ms = CASE WHEN nodes.incarnation = excluded.incarnation THEN nodes.started_ms ELSE excluded.started_ms END,
         incarnation = excluded.incarnation, heartbeat_ms = excluded.heartbeat_ms,
         sessions = excluded.sessions, trials = excluded.trials, draining = excluded.draining";

/// Every node, with the milliseconds since its heartbeat.
pub const NODES: &str =
    "SELECT name, kind, url, incarnation, started_ms, heartbeat_ms, sessions, trials,
     {now} - heartbeat_ms, draining FROM nodes ORDER BY name";

/// A published session `$1` of node `$2`, under a lease until `$5` (a session adopted from
/// another node moves to this one).
pub const UPSERT_SESSION: &str =
    "INSERT INTO live_sessions (id, node, url, info, lease_until_ms) VALUES ($1, $2, $3, $4, $5)
     ON CONFLICT (id) DO UPDATE SET node = excluded.node, info = excluded.info, url = excluded.url,
         lease_until_ms = excluded.lease_until_ms";

/// Node `$1`'s sessions are leased until `$2`.
pub const RENEW_SESSIONS: &str = "UPDATE live_sessions SET lease_until_ms = $2 WHERE node = $1";

/// The published sessions (only `$1`, when given), with whether each lease ran out.
pub const SESSIONS: &str = "SELECT info, url, lease_until_ms < {now} FROM live_sessions
     WHERE $1::text IS NULL OR id = $1 ORDER BY id";

/// Deletes the sessions lost for longer than `$1` milliseconds.
pub const PRUNE_SESSIONS: &str = "DELETE FROM live_sessions WHERE lease_until_ms < {now} - $1";

/// A job's items as the live view reads them.
pub const ITEMS: &str =
    "SELECT item, status, owner, attempt, progress FROM work WHERE job = $1 ORDER BY item";

/// The oldest queued item that is ready (a trial, or an assembly whose trials are done).
pub const NEXT_QUEUED: &str =
    "SELECT job, item, trials, attempt FROM work WHERE status = 'queued' AND ready = 1
     ORDER BY created_ms, job, item";

/// Running items whose lease ran out (by `$1`), oldest lease first, with their job's stop
/// request.
pub const EXPIRED: &str = "SELECT w.job, w.item, w.trials, w.attempt, w.owner, j.cancel_requested
     FROM work w JOIN jobs j ON j.id = w.job
     WHERE w.status = 'running' AND w.lease_until_ms < $1 ORDER BY w.lease_until_ms LIMIT 16";

/// An item taken by a claim: `$3` its node, `$4` its attempt, `$5` its lease's end.
pub const TAKE: &str = "UPDATE work SET status = 'running', owner = $3, attempt = $4, lease_until_ms = $5, progress = NULL
     WHERE job = $1 AND item = $2";

/// The job of a claimed item starts (`$2`: now) unless it had.
pub const START_JOB: &str =
    "UPDATE jobs SET status = 'running', started_ms = COALESCE(started_ms, $2)
     WHERE id = $1 AND status = 'queued'";

/// The fence every write of a holder passes: its item (`$1`, `$2`), still running, under its
/// claim's attempt (`$3`) and node (`$4`). A claim of an expired lease increments the attempt,
/// so an earlier holder's writes match no row.
pub const FENCE: &str = fence!();

/// The fenced write of `t`, with `$5` the result (a trial's), the reason (a failure) or null.
pub fn fenced(t: Transition) -> String {
    let to = t.to().column();
    let set = match t {
        Transition::Finish => format!("status = '{to}', result = $5, error = NULL"),
        Transition::Cancel | Transition::Fail => format!("status = '{to}', error = $5"),
        Transition::Release => {
            debug_assert!(!t.counts_attempt());
            format!(
                "status = '{to}', owner = NULL, progress = NULL, attempt = attempt - 1, error = $5"
            )
        }
    };
    format!("UPDATE work SET {set}, lease_until_ms = NULL WHERE {FENCE}")
}

/// The last trial of `$1` done makes its assembly claimable.
pub const READY_ASSEMBLY: &str = "UPDATE work SET ready = 1 WHERE job = $1 AND item = trials AND status = 'queued' AND NOT EXISTS (
     SELECT 1 FROM work d WHERE d.job = $1 AND d.item < d.trials AND d.status <> 'done')";

/// The queued items of job `$1` are cancelled (it was asked to stop, or it ended).
pub const CANCEL_QUEUED: &str =
    "UPDATE work SET status = 'cancelled' WHERE job = $1 AND status = 'queued'";

/// An expired item `$2` of job `$1` moves to `to` (cancelled, or failed with the reason `$3`).
pub fn expire(to: WorkStatus) -> String {
    format!(
        "UPDATE work SET status = '{}', error = $3 WHERE job = $1 AND item = $2",
        to.column()
    )
}

/// A job that [`super::rules::settle`] ended: `$2` its status, `$3` why, `$4` when.
pub const END_JOB: &str =
    "UPDATE jobs SET status = $2, error = $3, finished_ms = $4, cancel_requested = 1 WHERE id = $1";

/// The stored results of job `$1`'s trials, in trial order.
pub const TRIAL_RESULTS: &str = "SELECT w.result FROM work w JOIN jobs j ON j.id = w.job
     WHERE w.job = $1 AND w.item < j.trials AND w.status = 'done' ORDER BY w.item";

/// The assembly's write of the job's final view: `$2` status, `$3` view, `$4` curve, `$5`
/// error, `$6` finished.
pub const FINISH_JOB: &str = "UPDATE jobs SET status = $2, info = $3, curve = $4, error = $5, finished_ms = $6 WHERE id = $1";
