//! The store's contract, run against both engines: SQLite (a temporary data directory) and
//! PostgreSQL (a database of its own on the test server that `tests/run` starts). Claims, leases,
//! fencing, cancels, the assembly, sessions and the once-per-cluster flag behave the same on both.

use std::collections::HashSet;
use std::sync::Arc;
use std::time::Duration;

use proto::Role;
use proto::api::{JobCurve, JobStatus, PolicyInfo, SessionInfo, SessionStatus, TrialStatus};
use territory::storage::{
    CheckpointRow, Claim, NodeBeat, Renewal, Rows, SessionRow, Store, TrialEnd,
};

/// Both engines, each fresh.
async fn engines(name: &str) -> Vec<(Arc<dyn Store>, tempfile::TempDir)> {
    let dir = tempfile::tempdir().unwrap();
    let sqlite = territory::storage::open(None, dir.path(), 0).await.unwrap();
    let key = format!("{}:{name}", dir.path().display());
    let pg_url = territory_tests::pg_database(&key).await;
    let pg = territory::storage::open(Some(&pg_url), dir.path(), 0)
        .await
        .unwrap();
    let dir2 = tempfile::tempdir().unwrap();
    vec![(sqlite, dir), (pg, dir2)]
}

const LEASE: Duration = Duration::from_secs(30);

fn policy(job: &str, trial: usize) -> (PolicyInfo, proto::PlayerPolicy) {
    (
        PolicyInfo {
            id: format!("p-{job}-{trial}"),
            role: Role::Guard,
            slot: 0,
            scenario: "paper-two-guards".into(),
            job: Some(job.into()),
            trial: Some(trial),
            payoff: None,
            source: proto::api::PolicySource::Job,
            parent: None,
            claimed: false,
            rules: 1,
            created_ms: 1,
            level: None,
        },
        proto::PlayerPolicy {
            slot: 0,
            role: Role::Guard,
            inputs: vec![],
            frame: None,
            teacher: None,
            actor: vec![0.0],
            critic: vec![0.0],
        },
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn eight_claimers_take_each_trial_once_and_the_assembly_waits_for_all() {
    for (store, _dir) in engines("claims").await {
        let engine = store.engine();
        store
            .put_job(&territory_tests::job_row("j-1", 6, 2), None)
            .await
            .unwrap();
        // Eight claimers at once: six trials, each claimed by exactly one.
        let claims: Vec<Option<Claim>> = futures_util::future::join_all((0..8).map(|k| {
            let store = store.clone();
            async move { store.claim(&format!("n{k}"), LEASE).await.unwrap() }
        }))
        .await;
        let got: Vec<Claim> = claims.into_iter().flatten().collect();
        let items: HashSet<usize> = got.iter().map(|c| c.item).collect();
        assert_eq!(items, (0..6).collect(), "{engine}: {got:?}");
        // The assembly is not claimable while trials are unfinished.
        assert!(
            store.claim("late", LEASE).await.unwrap().is_none(),
            "{engine}"
        );
        let j = store.job("j-1").await.unwrap().unwrap().info;
        assert_eq!(j.status, JobStatus::Running, "{engine}");
        assert!(
            j.trial_states
                .iter()
                .all(|t| t.status == TrialStatus::Running && t.attempts == 1)
        );
        // Progress written with a renewal shows in the job's view and curve.
        assert_eq!(
            store
                .renew(&got[0], LEASE, Some(&[1.0, 2.0]))
                .await
                .unwrap(),
            Renewal::Held { cancel: false }
        );
        let j = store.job("j-1").await.unwrap().unwrap().info;
        assert_eq!(j.progress.epochs_done, 2, "{engine}");
        let curve = store.job_curve("j-1").await.unwrap().unwrap();
        assert_eq!(curve.mean, vec![1.0, 2.0], "{engine}");
        // Every trial finishes at once: the last finisher, whichever it is, readies the assembly.
        let finished = futures_util::future::join_all(got.iter().map(|c| {
            let store = store.clone();
            async move {
                store
                    .finish_trial(c, &format!("{{\"t\":{}}}", c.item))
                    .await
                    .unwrap()
            }
        }))
        .await;
        assert!(finished.iter().all(|f| *f), "{engine}");
        let a = store.claim("assembler", LEASE).await.unwrap().unwrap();
        assert!(a.is_assembly(), "{engine}: {a:?}");
        assert_eq!(
            store.trial_results("j-1").await.unwrap(),
            (0..6).map(|t| format!("{{\"t\":{t}}}")).collect::<Vec<_>>()
        );
        let mut info = store.job("j-1").await.unwrap().unwrap().info;
        info.status = JobStatus::Succeeded;
        info.finished_ms = Some(5);
        let policies: Vec<_> = (0..6).map(|t| policy("j-1", t)).collect();
        let curve = JobCurve::new(vec![1.0], vec![0.0], Some(5.0));
        assert!(
            store
                .finish_job(&a, &info, &curve, &[("payoff.png", vec![1, 2])], &policies)
                .await
                .unwrap()
        );
        let j = store.job("j-1").await.unwrap().unwrap().info;
        assert_eq!(j.status, JobStatus::Succeeded, "{engine}");
        assert_eq!(store.policies().await.unwrap().len(), 6, "{engine}");
        assert_eq!(store.job_curve("j-1").await.unwrap(), Some(curve));
        assert_eq!(
            store.job_plot("j-1", "payoff.png").await.unwrap(),
            Some(vec![1, 2])
        );
        assert!(store.claim("idle", LEASE).await.unwrap().is_none());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_expired_lease_is_claimed_again_and_the_old_holder_is_fenced_off() {
    for (store, _dir) in engines("fence").await {
        let engine = store.engine();
        store
            .put_job(&territory_tests::job_row("j-2", 1, 2), None)
            .await
            .unwrap();
        let short = Duration::from_millis(150);
        let old = store.claim("a", short).await.unwrap().unwrap();
        // Within the lease nobody else gets it.
        assert!(store.claim("b", short).await.unwrap().is_none(), "{engine}");
        tokio::time::sleep(Duration::from_millis(300)).await;
        let new = store.claim("b", LEASE).await.unwrap().unwrap();
        assert_eq!((new.item, new.attempt), (0, 2), "{engine}");
        // The presumed-dead holder comes back: it can neither renew nor write.
        assert_eq!(
            store.renew(&old, LEASE, Some(&[9.0])).await.unwrap(),
            Renewal::Lost,
            "{engine}"
        );
        assert!(!store.finish_trial(&old, "{\"old\":1}").await.unwrap());
        assert!(
            !store
                .end_trial(&old, &TrialEnd::Failed("x".into()))
                .await
                .unwrap()
        );
        assert!(store.finish_trial(&new, "{\"new\":1}").await.unwrap());
        assert_eq!(store.trial_results("j-2").await.unwrap(), ["{\"new\":1}"]);
        let t = &store.job("j-2").await.unwrap().unwrap().info.trial_states[0];
        assert_eq!(
            (t.status, t.attempts, t.node.as_deref()),
            (TrialStatus::Succeeded, 2, Some("b"))
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_trial_whose_node_dies_three_times_fails_its_job_with_the_reason() {
    for (store, _dir) in engines("attempts").await {
        let engine = store.engine();
        store
            .put_job(&territory_tests::job_row("j-3", 2, 2), None)
            .await
            .unwrap();
        let short = Duration::from_millis(50);
        for attempt in 1..=3 {
            // Trial 1 keeps a long lease from its one claim; trial 0 dies each time.
            let c = store
                .claim(&format!("dying{attempt}"), short)
                .await
                .unwrap()
                .unwrap();
            assert_eq!((c.item, c.attempt), (0, attempt), "{engine}");
            if attempt == 1 {
                let other = store.claim("steady", LEASE).await.unwrap().unwrap();
                assert_eq!(other.item, 1);
            }
            tokio::time::sleep(Duration::from_millis(120)).await;
        }
        assert!(
            store.claim("next", LEASE).await.unwrap().is_none(),
            "{engine}"
        );
        let j = store.job("j-3").await.unwrap().unwrap().info;
        assert_eq!(j.status, JobStatus::Failed, "{engine}");
        let e = j.error.unwrap();
        assert!(
            e.contains("trial 0 lost its node 3 times (last: dying3)"),
            "{engine}: {e}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancel_reaches_running_trials_through_their_renewal() {
    for (store, _dir) in engines("cancel").await {
        let engine = store.engine();
        // A queued job is cancelled at once.
        store
            .put_job(&territory_tests::job_row("j-q", 2, 2), None)
            .await
            .unwrap();
        let j = store.cancel_job("j-q").await.unwrap().unwrap();
        assert_eq!(j.status, JobStatus::Cancelled, "{engine}");
        assert!(matches!(
            store.cancel_job("j-q").await,
            Err(territory::storage::StorageError::Final(..))
        ));
        assert!(store.cancel_job("j-none").await.unwrap().is_none());
        // A running one: its holder hears it when it renews, stops, and the job is cancelled.
        store
            .put_job(&territory_tests::job_row("j-r", 2, 2), None)
            .await
            .unwrap();
        let c = store.claim("a", LEASE).await.unwrap().unwrap();
        let j = store.cancel_job("j-r").await.unwrap().unwrap();
        assert_eq!(j.status, JobStatus::Running, "{engine}");
        assert_eq!(
            store.renew(&c, LEASE, None).await.unwrap(),
            Renewal::Held { cancel: true }
        );
        assert!(store.claim("b", LEASE).await.unwrap().is_none(), "{engine}");
        assert!(store.end_trial(&c, &TrialEnd::Cancelled).await.unwrap());
        let j = store.job("j-r").await.unwrap().unwrap().info;
        assert_eq!(j.status, JobStatus::Cancelled, "{engine}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_released_trial_goes_back_uncounted_and_a_restarted_node_frees_its_leases() {
    for (store, _dir) in engines("release").await {
        let engine = store.engine();
        store
            .put_job(&territory_tests::job_row("j-4", 2, 2), None)
            .await
            .unwrap();
        let c = store.claim("a", LEASE).await.unwrap().unwrap();
        assert!(store.end_trial(&c, &TrialEnd::Released).await.unwrap());
        let again = store.claim("b", LEASE).await.unwrap().unwrap();
        assert_eq!((again.item, again.attempt), (0, 1), "{engine}");
        // Node b starts again under its name: its lease is free at once, and fenced.
        assert_eq!(store.expire_node("b").await.unwrap(), 1, "{engine}");
        let third = store.claim("b", LEASE).await.unwrap().unwrap();
        assert_eq!((third.item, third.attempt), (0, 2), "{engine}");
        assert_eq!(
            store.renew(&again, LEASE, None).await.unwrap(),
            Renewal::Lost
        );
        // A failed trial fails the job, and stops the rest at their renewal.
        let other = store.claim("c", LEASE).await.unwrap().unwrap();
        assert!(
            store
                .end_trial(&third, &TrialEnd::Failed("boom".into()))
                .await
                .unwrap()
        );
        let j = store.job("j-4").await.unwrap().unwrap().info;
        assert_eq!(
            (j.status, j.error.as_deref()),
            (JobStatus::Failed, Some("boom"))
        );
        assert_eq!(
            store.renew(&other, LEASE, None).await.unwrap(),
            Renewal::Held { cancel: true }
        );
    }
}

fn session(id: &str, node: &str) -> SessionRow {
    SessionRow {
        info: SessionInfo {
            id: id.into(),
            scenario: "paper-two-guards".into(),
            status: SessionStatus::Running,
            tick: 1,
            time: 0.01,
            speed: 1.0,
            slots: vec![],
            spectators: 0,
            games: 0,
            created_ms: 1,
            node: node.into(),
            ws_url: String::new(),
            cpu_us_per_tick: 0.0,
            pace: 1.0,
            start: Default::default(),
            start_seed: None,
            starts: vec![],
        },
        url: format!("http://{node}.example"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sessions_are_listed_until_their_lease_lapses_then_lost() {
    for (store, _dir) in engines("sessions").await {
        let engine = store.engine();
        let rows = [session("s-1.a", "a"), session("s-2.a", "a")];
        let ids: Vec<String> = rows.iter().map(|r| r.info.id.clone()).collect();
        store
            .publish_sessions("a", &rows, &ids, Duration::from_millis(200))
            .await
            .unwrap();
        store
            .publish_sessions("b", &[session("s-3.b", "b")], &["s-3.b".into()], LEASE)
            .await
            .unwrap();
        let all = store.sessions().await.unwrap();
        assert_eq!(all.len(), 3, "{engine}");
        assert!(all.iter().all(|(_, lost)| !lost));
        // Node a ends one session and renews the other (nothing changed: no row rewritten).
        store
            .publish_sessions("a", &[], &ids[..1], Duration::from_millis(200))
            .await
            .unwrap();
        assert!(store.session("s-2.a").await.unwrap().is_none(), "{engine}");
        // Node a dies: its session turns lost once the lease lapses; b's does not.
        tokio::time::sleep(Duration::from_millis(350)).await;
        let (row, lost) = store.session("s-1.a").await.unwrap().unwrap();
        assert!(lost, "{engine}");
        assert_eq!(row.url, "http://a.example");
        assert!(!store.session("s-3.b").await.unwrap().unwrap().1);
        assert_eq!(
            store
                .prune_sessions(Duration::from_millis(1))
                .await
                .unwrap(),
            1
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn once_is_once_and_nodes_beat() {
    for (store, _dir) in engines("nodes").await {
        let engine = store.engine();
        let winners: Vec<bool> = futures_util::future::join_all((0..4).map(|k| {
            let store = store.clone();
            async move { store.once("bootstrap", &format!("n{k}")).await.unwrap() }
        }))
        .await;
        assert_eq!(winners.iter().filter(|w| **w).count(), 1, "{engine}");
        let beat = NodeBeat {
            name: "n1".into(),
            kind: "node".into(),
            url: Some("http://n1".into()),
            incarnation: "i1".into(),
            sessions: 3,
            running_trials: 1,
            draining: false,
        };
        store.heartbeat(&beat).await.unwrap();
        store.heartbeat(&beat).await.unwrap();
        let nodes = store.nodes().await.unwrap();
        assert_eq!(nodes.len(), 1, "{engine}");
        assert_eq!(nodes[0].beat, beat);
        assert!(nodes[0].age_ms < 5_000, "{engine}: {:?}", nodes[0]);
    }
}

fn checkpoint(id: &str, node: &str, epoch: i64, first: u64, frames: &[u8]) -> CheckpointRow {
    CheckpointRow {
        id: id.into(),
        node: node.into(),
        epoch,
        tick: 100 + first,
        handed: false,
        body: format!("{{\"by\":\"{node}\",\"first\":{first}}}"),
        first,
        frames: frames.to_vec(),
    }
}

fn beat(name: &str) -> NodeBeat {
    NodeBeat {
        name: name.into(),
        kind: "node".into(),
        url: Some(format!("http://{name}")),
        incarnation: "i1".into(),
        sessions: 1,
        running_trials: 0,
        draining: false,
    }
}

/// A session's checkpoints: the holder writes and appends its frames; a hand-off releases it;
/// another node adopts it under the next epoch, with its frames whole; the old holder's writes
/// are fenced off from then on; a crashed node's checkpoints are orphans once its heartbeat is
/// old; an ended session's checkpoint goes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn checkpoints_are_fenced_released_and_adopted_once() {
    for (store, _dir) in engines("checkpoints").await {
        let engine = store.engine();
        store.heartbeat(&beat("a")).await.unwrap();
        store.heartbeat(&beat("b")).await.unwrap();
        let held = store
            .put_checkpoints(&[
                checkpoint("s-1", "a", 0, 0, &[1, 2]),
                checkpoint("s-2", "a", 0, 0, &[9]),
            ])
            .await
            .unwrap();
        assert_eq!(held, [true, true], "{engine}");
        // The holder appends; another node's write under the same epoch is fenced.
        let held = store
            .put_checkpoints(&[
                checkpoint("s-1", "a", 0, 2, &[3]),
                checkpoint("s-1", "b", 0, 0, &[7]),
            ])
            .await
            .unwrap();
        assert_eq!(held, [true, false], "{engine}");
        // Alive holders: no orphan.
        assert!(store.orphans(LEASE).await.unwrap().is_empty(), "{engine}");
        assert_eq!(store.orphan("s-1", LEASE).await.unwrap(), None, "{engine}");
        // A hand-off releases s-1: it is an orphan at once, released by a.
        let mut handed = checkpoint("s-1", "a", 0, 3, &[4]);
        handed.handed = true;
        assert_eq!(store.put_checkpoints(&[handed]).await.unwrap(), [true]);
        let orphans = store.orphans(LEASE).await.unwrap();
        assert_eq!(orphans.len(), 1, "{engine}: {orphans:?}");
        let o = &orphans[0];
        // Asked for by id (a client come to the adopter before its next look), the same row.
        let by_id = store.orphan("s-1", LEASE).await.unwrap();
        // (Read a moment later: older by as much.)
        let by_id = by_id.map(|b| territory::storage::Orphan {
            age_ms: o.age_ms,
            ..b
        });
        assert_eq!(by_id.as_ref(), Some(o), "{engine}");
        assert_eq!(store.orphan("s-9", LEASE).await.unwrap(), None, "{engine}");
        assert_eq!(
            (o.id.as_str(), o.handed, o.released_by.as_deref(), o.tick),
            ("s-1", true, Some("a"), 103),
            "{engine}"
        );
        // Two nodes race for it: one adopts, with the frames in order and the next epoch.
        let (x, y) = tokio::join!(store.adopt(o, "b"), store.adopt(o, "c"));
        let won: Vec<_> = [x.unwrap(), y.unwrap()].into_iter().flatten().collect();
        assert_eq!(won.len(), 1, "{engine}: adopted once");
        assert_eq!(won[0].epoch, 1, "{engine}");
        assert_eq!(won[0].frames, [1, 2, 3, 4], "{engine}");
        assert!(
            won[0].body.contains("\"first\":3"),
            "{engine}: {}",
            won[0].body
        );
        // The old holder is fenced off; the adopter writes under its epoch.
        assert_eq!(
            store
                .put_checkpoints(&[checkpoint("s-1", "a", 0, 4, &[5])])
                .await
                .unwrap(),
            [false],
            "{engine}"
        );
        let new_holder = store.orphans(LEASE).await.unwrap();
        assert!(new_holder.iter().all(|o| o.id != "s-1"), "{engine}");
        // A node that stops beating leaves orphans once its heartbeat is older than the lease.
        tokio::time::sleep(Duration::from_millis(300)).await;
        let lost = store.orphans(Duration::from_millis(200)).await.unwrap();
        assert!(
            lost.iter()
                .any(|o| o.id == "s-2" && o.released_by.is_none()),
            "{engine}: {lost:?}"
        );
        // A restart under a's name releases what a held.
        assert_eq!(store.release_node("a").await.unwrap(), 1, "{engine}");
        // An ended session's checkpoint goes, with its frames; a stale epoch drops nothing.
        store.drop_checkpoint("s-2", "", 0).await.unwrap();
        store.drop_checkpoint("s-1", "a", 0).await.unwrap();
        let left: Vec<String> = store
            .orphans(Duration::ZERO)
            .await
            .unwrap()
            .into_iter()
            .map(|o| o.id)
            .collect();
        assert_eq!(left, ["s-1"], "{engine}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_batch_of_games_fails_row_by_row() {
    for (store, _dir) in engines("games").await {
        let engine = store.engine();
        let game = |id: &str, t: i64| proto::api::GameRecord {
            info: proto::api::GameInfo {
                id: id.into(),
                session: "s".into(),
                scenario: "paper-two-guards".into(),
                players: vec![],
                outcome: proto::Outcome::Captured,
                payoff: 1.0,
                optimal_payoff: 2.0,
                time: 1.0,
                steps: 1,
                finished_ms: t,
            },
            scenario: territory::game::builtin("paper-two-guards").unwrap(),
            trajectory: proto::api::TrajectoryData {
                dt: 0.01,
                frames: vec![],
                rewinds: vec![],
            },
        };
        let first = store.put_games(vec![Arc::new(game("g-1", 1))]).await;
        assert!(first[0].is_ok(), "{engine}: {first:?}");
        let out = store
            .put_games(vec![
                Arc::new(game("g-2", 2)),
                Arc::new(game("g-1", 3)),
                Arc::new(game("g-3", 4)),
            ])
            .await;
        let ok: Vec<bool> = out.iter().map(Result::is_ok).collect();
        assert_eq!(ok, [true, false, true], "{engine}: {out:?}");
        assert_eq!(store.games(10).await.unwrap().len(), 3, "{engine}");
        assert_eq!(store.totals().await.unwrap().games, 3);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cancel_while_the_last_trial_finishes_ends_the_job() {
    for (store, _dir) in engines("cancel-finish").await {
        let engine = store.engine();
        store
            .put_job(&territory_tests::job_row("j-c", 1, 2), None)
            .await
            .unwrap();
        let c = store.claim("a", LEASE).await.unwrap().unwrap();
        // Cancelled while its one trial runs (its assembly, queued, is cancelled at once)...
        let j = store.cancel_job("j-c").await.unwrap().unwrap();
        assert_eq!(j.status, JobStatus::Running, "{engine}");
        // ... and the trial finishes before it heard: the job ends, it does not hang.
        assert!(store.finish_trial(&c, "{}").await.unwrap());
        let j = store.job("j-c").await.unwrap().unwrap().info;
        assert_eq!(j.status, JobStatus::Cancelled, "{engine}");
        assert!(store.claim("b", LEASE).await.unwrap().is_none(), "{engine}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn totals_count_the_jobs_and_trials_waiting_for_a_claim() {
    for (store, _dir) in engines("totals").await {
        let engine = store.engine();
        let waiting = |t: territory::storage::Totals| (t.queued_jobs, t.queued_trials);
        store
            .put_job(&territory_tests::job_row("j-t", 3, 2), None)
            .await
            .unwrap();
        store
            .put_job(&territory_tests::job_row("j-u", 1, 2), None)
            .await
            .unwrap();
        assert_eq!(waiting(store.totals().await.unwrap()), (2, 4), "{engine}");
        // The first claim starts the older job: it runs, two of its trials still wait.
        let c = store.claim("a", LEASE).await.unwrap().unwrap();
        assert_eq!(c.job, "j-t");
        assert_eq!(waiting(store.totals().await.unwrap()), (1, 3), "{engine}");
        // A released trial waits again.
        assert!(store.end_trial(&c, &TrialEnd::Released).await.unwrap());
        assert_eq!(waiting(store.totals().await.unwrap()), (1, 4), "{engine}");
        // The trials done, the assembly waits for a claim, but it is no trial.
        let mut claims = Vec::new();
        while let Some(c) = store.claim("a", LEASE).await.unwrap() {
            claims.push(c);
        }
        assert_eq!(claims.len(), 4, "{engine}");
        for c in &claims {
            assert!(store.finish_trial(c, "{}").await.unwrap());
        }
        assert_eq!(waiting(store.totals().await.unwrap()), (0, 0), "{engine}");
        assert!(
            store
                .claim("b", LEASE)
                .await
                .unwrap()
                .unwrap()
                .is_assembly()
        );
    }
}

/// SQLite's readers do not wait for its writer: with the writer held inside an open write
/// transaction (as by a long batch of games), listings and a job's view are answered, and a
/// write waits its turn. Nothing here is timed: the hold is released only after the reads
/// returned, so a read that waited for the writer would never return (the timeout only turns
/// that hang into a failure), and the write is checked unfinished while the hold is held.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_policy_s_bytes_are_its_stored_json_and_the_totals_sum_them() {
    for (store, _dir) in engines("policy-bytes").await {
        let engine = store.engine();
        let (a, b) = (policy("j-1", 0), policy("j-1", 1));
        store.put_policies(&[a.clone(), b.clone()]).await.unwrap();
        let json = |p: &proto::PlayerPolicy| serde_json::to_string(p).unwrap().len() as u64;
        let sizes = store.policy_sizes().await.unwrap();
        let ids: Vec<&str> = sizes.iter().map(|(p, _)| p.id.as_str()).collect();
        assert_eq!(
            ids,
            [a.0.id.as_str(), b.0.id.as_str()],
            "{engine}: oldest first"
        );
        assert!(
            sizes.iter().all(|(_, n)| *n == json(&a.1)),
            "{engine}: {sizes:?}"
        );
        assert_eq!(
            store.totals().await.unwrap().policy_bytes,
            json(&a.1) + json(&b.1),
            "{engine}"
        );
        assert!(store.delete_policy(&a.0.id).await.unwrap());
        assert_eq!(
            store.totals().await.unwrap().policy_bytes,
            json(&b.1),
            "{engine}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_queue_admits_each_address_its_share_however_many_ask_at_once() {
    use territory::storage::{QueueLimits, QueueOver, StorageError};
    let limits = QueueLimits {
        total: 6,
        per_address: 4,
    };
    for (store, _dir) in engines("queue").await {
        let engine = store.engine();
        let row = |id: String, address: Option<&str>| {
            let mut r = territory_tests::job_row(&id, 1, 1);
            r.address = address.map(str::to_owned);
            r
        };
        // Twelve jobs of one address asked for at once: its four, and no more.
        let burst = (0..12).map(|k| {
            let store = store.clone();
            let r = row(format!("j-a{k}"), Some("127.0.0.2"));
            async move { store.put_job(&r, Some(limits)).await }
        });
        let results = futures_util::future::join_all(burst).await;
        let stored = results.iter().filter(|r| r.is_ok()).count();
        assert_eq!(stored, 4, "{engine}: {results:?}");
        for r in results.iter().filter_map(|r| r.as_ref().err()) {
            assert!(
                matches!(r, StorageError::Queue(QueueOver::Share(4))),
                "{engine}: {r}"
            );
        }
        // Another address queues up to the total; then everyone is refused, the server too.
        for k in 0..2 {
            store
                .put_job(&row(format!("j-b{k}"), Some("127.0.0.3")), Some(limits))
                .await
                .unwrap();
        }
        for address in [Some("127.0.0.3"), None] {
            let e = store
                .put_job(&row(format!("j-c{address:?}"), address), Some(limits))
                .await
                .unwrap_err();
            assert!(
                matches!(e, StorageError::Queue(QueueOver::Full(6))),
                "{engine}: {e}"
            );
        }
        // Who queued it is kept with the job.
        let kept = store.job("j-b0").await.unwrap().unwrap();
        assert_eq!(kept.address.as_deref(), Some("127.0.0.3"), "{engine}");
        assert_eq!(store.totals().await.unwrap().queued_jobs, 6, "{engine}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sqlite_answers_reads_while_its_writer_is_busy() {
    let dir = tempfile::tempdir().unwrap();
    let store = territory::storage::SqliteStore::open(dir.path())
        .await
        .unwrap();
    store
        .put_job(&territory_tests::job_row("j-1", 2, 2), None)
        .await
        .unwrap();
    store.put_policies(&[policy("j-1", 0)]).await.unwrap();
    let hold = store.hold_writer().await.unwrap();
    let write = tokio::spawn({
        let store = store.clone();
        async move {
            store
                .put_job(&territory_tests::job_row("j-2", 1, 2), None)
                .await
        }
    });
    let reads = async {
        let job = store.job("j-1").await.unwrap();
        let policies = store.policies().await.unwrap();
        let games = store.games(10).await.unwrap();
        let jobs = store.jobs().await.unwrap();
        let totals = store.totals().await.unwrap();
        (job, policies, games, jobs, totals)
    };
    // Several readers at once, too.
    let ((job, policies, games, jobs, totals), others) = tokio::time::timeout(
        Duration::from_secs(60),
        futures_util::future::join(
            reads,
            futures_util::future::join_all((0..8).map(|_| store.job("j-1"))),
        ),
    )
    .await
    .expect("reads are answered while the writer is held");
    assert_eq!(job.unwrap().info.trial_states.len(), 2);
    assert_eq!(policies.len(), 1);
    assert!(games.is_empty());
    // The reads saw the last commit, not the write waiting for the writer.
    assert_eq!(jobs.len(), 1);
    assert_eq!(totals.jobs, 1);
    assert!(others.into_iter().all(|j| j.unwrap().is_some()));
    assert!(
        !write.is_finished(),
        "a write waits while the writer is held"
    );
    drop(hold);
    write.await.unwrap().unwrap();
    assert!(store.job("j-2").await.unwrap().is_some());
}
