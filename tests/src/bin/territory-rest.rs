//! REST read throughput of `territory serve`, loopback only: how many `GET`s a second a few
//! listings answer with C concurrent keep-alive connections, alone or while a training job
//! stores its trials' results (`--train`).
//!
//! Starts the server binary (`--binary`, default the `territory` beside this one) on
//! 127.0.0.1:0 with a fresh data directory, stores what the listings list (games of fast
//! machine-only sessions, the policies of a short job), then measures each path for S seconds:
//! requests answered per second, p50 and p99 latency, and refusals. `/api/scenarios` touches no
//! storage: it is the floor of the same run, what the HTTP stack alone answers.
//!
//! Usage: territory-rest [--binary PATH] [--connections C (32)] [--seconds S (10)] [--train]
//!        [--paths /api/games,/api/policies,/api/scenarios]

use std::path::PathBuf;
use std::process::Stdio;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde_json::{Value, json};
use tokio::io::AsyncBufReadExt;

struct Args {
    binary: PathBuf,
    connections: usize,
    seconds: f64,
    train: bool,
    paths: Vec<String>,
}

fn usage() -> ! {
    eprintln!(
        "usage: territory-rest [--binary PATH] [--connections C (32)] [--seconds S (10)] [--train] \
         [--paths /api/games,/api/policies,/api/scenarios]"
    );
    std::process::exit(2)
}

fn parse_args() -> Args {
    let mut a = Args {
        binary: PathBuf::new(),
        connections: 32,
        seconds: 10.0,
        train: false,
        paths: ["/api/games", "/api/policies", "/api/scenarios"]
            .map(str::to_owned)
            .to_vec(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut v = || it.next().unwrap_or_else(|| usage());
        match flag.as_str() {
            "--binary" => a.binary = PathBuf::from(v()),
            "--connections" => a.connections = v().parse().unwrap_or_else(|_| usage()),
            "--seconds" => a.seconds = v().parse().unwrap_or_else(|_| usage()),
            "--train" => a.train = true,
            "--paths" => a.paths = v().split(',').map(str::to_owned).collect(),
            _ => usage(),
        }
    }
    if a.binary.as_os_str().is_empty() {
        a.binary = territory_tests::territory_bin();
    }
    // Bounded: a benchmark is no way to buy unbounded load, even on loopback.
    if !(1..=256).contains(&a.connections) || !(0.5..=600.0).contains(&a.seconds) {
        usage()
    }
    a
}

#[tokio::main]
async fn main() -> Result<()> {
    let args = parse_args();
    let data = tempfile::tempdir()?;
    let mut child = tokio::process::Command::new(&args.binary)
        .args(["serve", "--bind", "127.0.0.1:0", "--no-bootstrap"])
        .args([
            "--rest-rate",
            "0",
            "--job-threads",
            "1",
            "--policies-per-hour",
            "100000",
        ])
        .arg("--data")
        .arg(data.path())
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .with_context(|| format!("starting {}", args.binary.display()))?;
    let mut lines = tokio::io::BufReader::new(child.stdout.take().context("stdout")?).lines();
    let line = lines.next_line().await?.context("no ready line")?;
    let base = line
        .strip_prefix("territory listening on ")
        .context("the ready line")?
        .to_owned();
    let http = reqwest::Client::new();
    seed(&http, &base).await?;
    let games: Vec<Value> = get_json(&http, &format!("{base}/api/games")).await?;
    let policies: Vec<Value> = get_json(&http, &format!("{base}/api/policies")).await?;
    println!(
        "territory-rest: {} ({}), {} connections, {} s per path; {} games and {} policies listed{}",
        args.binary.display(),
        base,
        args.connections,
        args.seconds,
        games.len(),
        policies.len(),
        if args.train {
            ", while a 64 x 300 job stores its trials"
        } else {
            ""
        }
    );
    let mut training = None;
    if args.train {
        // One trial after another on the one job thread, each stored as it ends (about three a
        // second), for longer than the measurement.
        let r = http
            .post(format!("{base}/api/jobs"))
            .json(&json!({"scenario": "paper-two-guards", "trials": 64, "epochs": 300, "seed": 7}))
            .send()
            .await?;
        if r.status() != 201 {
            bail!("the training job was refused: {}", r.text().await?);
        }
        let job: Value = r.json().await?;
        training = job["id"].as_str().map(str::to_owned);
    }
    for path in &args.paths {
        let r = measure(&base, path, args.connections, args.seconds).await;
        println!(
            "  GET {path:<16} {:>9.0} req/s   p50 {:>7.3} ms   p99 {:>7.3} ms   not 200: {}",
            r.per_second, r.p50_ms, r.p99_ms, r.refused
        );
    }
    if let Some(id) = training {
        let j: Value = get_json(&http, &format!("{base}/api/jobs/{id}")).await?;
        let done = j["trial_states"].as_array().map_or(0, |t| {
            t.iter().filter(|t| t["status"] == "succeeded").count()
        });
        println!("  trials the job stored meanwhile: {done}");
    }
    let _ = child.kill().await;
    Ok(())
}

/// What the listings list: 50 finished games (fast machine-only sessions, one game each) and
/// the 12 policies of a 4-trial job.
async fn seed(http: &reqwest::Client, base: &str) -> Result<()> {
    let bots = json!([{"kind": "apollonius"}, {"kind": "apollonius"}, {"kind": "straight"}]);
    for _ in 0..50 {
        let r = http
            .post(format!("{base}/api/sessions"))
            .json(&json!({"scenario": "paper-two-guards", "speed": 50.0, "slots": bots}))
            .send()
            .await?;
        if r.status() != 201 {
            bail!("a session was refused: {}", r.text().await?);
        }
    }
    let job: Value = http
        .post(format!("{base}/api/jobs"))
        .json(&json!({"scenario": "paper-two-guards", "trials": 4, "epochs": 20, "seed": 1}))
        .send()
        .await?
        .json()
        .await?;
    let id = job["id"].as_str().context("a job id")?;
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let j: Value = get_json(http, &format!("{base}/api/jobs/{id}")).await?;
        let h: Value = get_json(http, &format!("{base}/health")).await?;
        if j["status"] == "succeeded" && h["stored"]["games"].as_u64() >= Some(50) {
            return Ok(());
        }
        if Instant::now() > deadline {
            bail!("seeding did not finish: job {}, health {h}", j["status"]);
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// `GET url`, its JSON body.
async fn get_json<T: serde::de::DeserializeOwned>(http: &reqwest::Client, url: &str) -> Result<T> {
    Ok(http.get(url).send().await?.json().await?)
}

struct Measured {
    per_second: f64,
    p50_ms: f64,
    p99_ms: f64,
    refused: u64,
}

/// `connections` clients, each on one keep-alive connection of its own, `GET path` as fast as
/// the answers come for `seconds`.
async fn measure(base: &str, path: &str, connections: usize, seconds: f64) -> Measured {
    let stop = Arc::new(AtomicBool::new(false));
    let refused = Arc::new(AtomicU64::new(0));
    let url = format!("{base}{path}");
    let tasks: Vec<_> = (0..connections)
        .map(|_| {
            let (stop, refused, url) = (stop.clone(), refused.clone(), url.clone());
            tokio::spawn(async move {
                let client = reqwest::Client::builder()
                    .pool_max_idle_per_host(1)
                    .build()
                    .expect("a client");
                let mut latencies = Vec::new();
                while !stop.load(Ordering::Relaxed) {
                    let t = Instant::now();
                    match client.get(&url).send().await {
                        Ok(r) if r.status() == 200 => {
                            let _ = r.bytes().await;
                            latencies.push(t.elapsed());
                        }
                        _ => {
                            refused.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
                latencies
            })
        })
        .collect();
    let t0 = Instant::now();
    tokio::time::sleep(Duration::from_secs_f64(seconds)).await;
    stop.store(true, Ordering::Relaxed);
    let mut all = Vec::new();
    for t in tasks {
        all.extend(t.await.unwrap_or_default());
    }
    let took = t0.elapsed().as_secs_f64();
    all.sort();
    let at = |q: f64| {
        all.get(((all.len() as f64 * q) as usize).min(all.len().saturating_sub(1)))
            .map_or(f64::NAN, |d| d.as_secs_f64() * 1e3)
    };
    Measured {
        per_second: all.len() as f64 / took,
        p50_ms: at(0.5),
        p99_ms: at(0.99),
        refused: refused.load(Ordering::Relaxed),
    }
}
