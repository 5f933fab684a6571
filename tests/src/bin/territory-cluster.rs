//! Benchmarks of the cluster (docs/operations.md, "Several nodes"), on the PostgreSQL named by
//! `TERRITORY_TEST_DATABASE` (`tests/infra/pg-start` starts a throwaway one):
//!
//! - `claims`: work items claimed and finished per second with N concurrent claimers;
//! - `failover`: the time from a node's SIGKILL to its trial running on another node, over K
//!   kills;
//! - `scale`: one 10 x 500 job on 1, 2 and 3 worker processes.
//!
//! Usage: territory-cluster claims [CLAIMERS] | failover [KILLS] [LEASE_SECS] | scale [EPOCHS]

use std::process::{Child, Command};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use proto::api::{JobInfo, JobStatus, TrialStatus};
use territory::storage::Store;

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |k: usize, d: f64| args.get(k).and_then(|a| a.parse().ok()).unwrap_or(d);
    match args.first().map(String::as_str) {
        Some("claims") => claims(arg(1, 8.0) as usize).await,
        Some("failover") => failover(arg(1, 10.0) as usize, arg(2, 3.0)).await,
        Some("scale") => scale(arg(1, 500.0) as usize).await,
        _ => anyhow::bail!(
            "usage: territory-cluster claims [CLAIMERS] | failover [KILLS] [LEASE_SECS] | scale [EPOCHS]"
        ),
    }
}

/// Claims and finishes (two transactions per item) as fast as `claimers` tasks can.
async fn claims(claimers: usize) -> anyhow::Result<()> {
    let url = territory_tests::pg_database(&format!("bench-claims-{}", std::process::id())).await;
    let store: Arc<dyn Store> =
        territory::storage::open(Some(&url), std::path::Path::new("."), 0).await?;
    let jobs = 200;
    for k in 0..jobs {
        store
            .put_job(&territory_tests::job_row(&format!("j-{k}"), 50, 1), None)
            .await?;
    }
    let items = jobs * 50;
    let done = Arc::new(AtomicU64::new(0));
    let t0 = Instant::now();
    let tasks: Vec<_> = (0..claimers)
        .map(|c| {
            let (store, done) = (store.clone(), done.clone());
            tokio::spawn(async move {
                let node = format!("bench{c}");
                while let Some(claim) = store.claim(&node, Duration::from_secs(30)).await.unwrap() {
                    if claim.is_assembly() {
                        // Assemblies are claimable only once a job's trials are done; leave them.
                        store
                            .end_trial(&claim, &territory::storage::TrialEnd::Cancelled)
                            .await
                            .unwrap();
                        continue;
                    }
                    assert!(store.finish_trial(&claim, "{}").await.unwrap());
                    done.fetch_add(1, Ordering::Relaxed);
                }
            })
        })
        .collect();
    for t in tasks {
        t.await?;
    }
    let secs = t0.elapsed().as_secs_f64();
    let n = done.load(Ordering::Relaxed);
    assert_eq!(n, items as u64, "every item exactly once");
    println!(
        "claims: {claimers} claimers, {n} items claimed and finished in {secs:.2} s: {:.0} claims/s ({:.2} ms per claim+finish per claimer)",
        n as f64 / secs,
        secs * 1000.0 * claimers as f64 / n as f64
    );
    Ok(())
}

struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn node(database: &str, name: &str, data: &std::path::Path, extra: &[&str]) -> (Proc, String) {
    let mut args = vec!["--rest-rate", "0", "--database", database, "--node", name];
    args.extend(extra);
    let cmd = territory_tests::serve_command(&data.join(name), &args);
    let (child, base) = territory_tests::spawn_serving(cmd);
    (Proc(child), base)
}

fn worker(database: &str, name: &str) -> Proc {
    let child = Command::new(territory_tests::territory_bin())
        .args([
            "worker",
            "--database",
            database,
            "--node",
            name,
            "--threads",
            "1",
        ])
        .args(["--bind", "127.0.0.1:0"])
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("territory worker starts");
    Proc(child)
}

async fn job(base: &str, trials: usize, epochs: usize, seed: u64) -> JobInfo {
    territory_tests::post_ok(
        base,
        "/api/jobs",
        serde_json::json!({"scenario": "paper-two-guards", "trials": trials, "epochs": epochs, "seed": seed}),
    )
    .await
}

async fn get_job(base: &str, id: &str) -> JobInfo {
    reqwest::get(format!("{base}/api/jobs/{id}"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

/// Kills the node holding a trial, `kills` times, and times until another node runs it.
async fn failover(kills: usize, lease: f64) -> anyhow::Result<()> {
    let data = tempfile::tempdir()?;
    let url =
        territory_tests::pg_database(&format!("bench-failover-{}", data.path().display())).await;
    let lease_arg = lease.to_string();
    let extra = [
        "--job-threads",
        "1",
        "--lease-secs",
        lease_arg.as_str(),
        "--claim-poll-ms",
        "500",
    ];
    let (_keeper, base) = node(&url, "keeper", data.path(), &extra);
    let mut times = Vec::new();
    for k in 0..kills {
        let (victim, _) = node(&url, "victim", data.path(), &extra);
        // Two long trials: the keeper takes one, the victim the other.
        let j = job(&base, 2, 10_000, k as u64).await;
        let deadline = Instant::now() + Duration::from_secs(30);
        let trial =
            loop {
                let info = get_job(&base, &j.id).await;
                if let Some(t) = info.trial_states.iter().find(|t| {
                    t.node.as_deref() == Some("victim") && t.status == TrialStatus::Running
                }) {
                    break t.trial;
                }
                anyhow::ensure!(Instant::now() < deadline, "the victim never held a trial");
                tokio::time::sleep(Duration::from_millis(20)).await;
            };
        // The keeper is busy with the other trial; a standby node, idle and polling, is the one
        // that takes the victim's trial over.
        let (_standby, _) = node(&url, &format!("standby{k}"), data.path(), &extra);
        // Kill at a different point of the renewal cycle each time.
        tokio::time::sleep(Duration::from_millis(500 + 137 * k as u64 % 1000)).await;
        drop(victim); // SIGKILL
        let killed = Instant::now();
        loop {
            let info = get_job(&base, &j.id).await;
            let t = &info.trial_states[trial];
            if t.attempts == 2 && t.status == TrialStatus::Running {
                break;
            }
            anyhow::ensure!(
                killed.elapsed() < Duration::from_secs(120),
                "not claimed again"
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let took = killed.elapsed();
        println!(
            "kill {k}: trial {trial} running again after {:.2} s",
            took.as_secs_f64()
        );
        times.push(took.as_secs_f64());
        let _ = territory_tests::post_as(
            &base,
            &format!("/api/jobs/{}/cancel", j.id),
            serde_json::json!({}),
            j.owner_token.as_deref().unwrap_or_default(),
        )
        .await;
    }
    times.sort_by(f64::total_cmp);
    println!(
        "failover: lease {lease} s, poll 0.5 s, {kills} kills: median {:.2} s, max {:.2} s, min {:.2} s",
        times[times.len() / 2],
        times[times.len() - 1],
        times[0]
    );
    Ok(())
}

/// One 10-trial job of `epochs` epochs on 1, 2 and 3 worker processes (one thread each).
async fn scale(epochs: usize) -> anyhow::Result<()> {
    for workers in 1..=3 {
        let data = tempfile::tempdir()?;
        let url =
            territory_tests::pg_database(&format!("bench-scale-{}", data.path().display())).await;
        // A node that serves the API and runs no trials itself.
        let (_api, base) = node(&url, "api", data.path(), &["--job-threads", "0"]);
        let _workers: Vec<Proc> = (0..workers)
            .map(|w| worker(&url, &format!("w{w}")))
            .collect();
        let t0 = Instant::now();
        let j = job(&base, 10, epochs, 1).await;
        let done =
            territory_tests::wait_for_job(&base, &j.id, 1800, |j| j.status == JobStatus::Succeeded)
                .await;
        let secs = t0.elapsed().as_secs_f64();
        let s = done.summary.unwrap();
        println!(
            "scale: 10 x {epochs} on {workers} worker(s): {secs:.1} s wall, {:.2} M steps/s, final payoff {:.3} +- {:.3}",
            s.total_steps as f64 / secs / 1e6,
            s.final_mean_payoff,
            s.final_stderr
        );
    }
    Ok(())
}
