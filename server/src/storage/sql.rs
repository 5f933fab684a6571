//! The statements both engines run as they are, in PostgreSQL's `$N` placeholders; SQLite
//! reads each through `sqlite::q`, which writes them `?N` (numbered, so the order in which
//! placeholders appear does not matter on either engine).

use super::rules::{Transition, WorkStatus};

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
pub const PRUNE_BY_BYTES: &str = "DELETE FROM games WHERE id IN (SELECT id FROM (SELECT id, SUM(bytes) OVER (ORDER BY finished_ms DESC, id ROWS UNBOUNDED PRECEDING) AS total FROM games) t WHERE total > $1)";

/// A job's columns as `rules::JobColumns` reads them, in that order.
pub const JOB_COLUMNS: &str = "info, status, error, started_ms, finished_ms";

/// Jobs after the cursor `$1` (a job id; none: from the newest), newest first, at most `$2`;
/// the job's id last. SQLite reads `$1::text` as a column named `text`, so its copy drops the
/// cast (`sqlite::q`).
pub const JOBS_PAGE: &str = "SELECT info, status, error, started_ms, finished_ms, id FROM jobs
     WHERE $1::text IS NULL
        OR created_ms < (SELECT created_ms FROM jobs WHERE id = $1)
        OR (created_ms = (SELECT created_ms FROM jobs WHERE id = $1) AND id > $1)
     ORDER BY created_ms DESC, id LIMIT $2";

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
pub const FENCE: &str =
    "job = $1 AND item = $2 AND attempt = $3 AND owner = $4 AND status = 'running'";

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
