//! Load benchmark for `territory serve`, loopback only, bounded in count and time.
//!
//! Starts the server binary as a child process on 127.0.0.1:0 with a fresh data directory,
//! opens N sessions with one WebSocket client each (the client holds the session's human slot),
//! and measures for D seconds: delivered state messages per second, the gap between consecutive
//! states per client (p50/p99/max), the time from an input to the first state that reflects it,
//! and the CPU and memory of the server and of this load generator (from /proc).
//!
//! Beside the clients a lone thread sleeps to 10 ms deadlines through the same window and
//! reports its own gaps: the machine's floor, what no server can beat on it (`--floor-only` runs
//! just that).
//!
//! With `--heavy H`, H of the hostile probe's sessions run beside them from another address
//! (127.0.0.2): 8 Apollonius guards against 8 Apollonius invaders at speed 100 that never end,
//! the most a client may ask for; the report then shows what the clients of a person's game
//! feel beside them, and `/health`'s latency (asked every 20 ms through the window).
//!
//! The sessions play a scenario that lasts: the paper's arena and territory, a time limit of an
//! hour, and guards (`--guards`) that never end the game within the run unless asked to:
//! `still` guards are `straight` guards of speed 1e-6; `apollonius`, `straight` or `facl` guards
//! move at the paper's speeds and the time limit is what keeps a game from ending early only if
//! they do not capture (a capture ends the game and its states stop: use these for short runs).

use std::path::PathBuf;
use std::process::Stdio;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio::io::AsyncBufReadExt;
use tokio_tungstenite::tungstenite::Message;

struct Args {
    sessions: usize,
    seconds: f64,
    guards: String,
    guard_count: usize,
    learning: bool,
    probes: usize,
    binary: PathBuf,
    time_limit: f64,
    train: bool,
    sample: f64,
    floor_only: bool,
    overlay: bool,
    /// 1: JSON states; 2: binary state frames (asked for with `hello`).
    protocol: u32,
    send_floor: bool,
    /// Heavy machine sessions from another address beside the clients' games.
    heavy: usize,
    /// The hidden writer half of `--send-floor`: N connections to accept.
    send_floor_writer: Option<usize>,
    /// The server's `--checkpoint-secs` (its default, 1, when not given; 0: none).
    checkpoint_secs: Option<f64>,
    /// `--rolling`: three nodes behind HAProxy, each stopped and started again in turn.
    rolling: bool,
    drain_secs: f64,
}

fn usage() -> ! {
    eprintln!(
        "usage: territory-load [--sessions N (1000)] [--seconds S (20)] [--guards still|straight|apollonius|facl (still)]\n\
         \x20                     [--guard-count G (2)] [--learning] [--probes P (100)] [--time-limit S (60)] [--train] [--sample S] [--binary PATH]\n\
         \x20                     [--overlay] [--protocol 1|2 (1)] [--checkpoint-secs S (the server's 1)]\n\
         \x20      territory-load --rolling [--sessions N] [--drain-secs S (2)] [--seconds S between restarts]\n\
         \x20      territory-load --floor-only [--seconds S]\n\
         \x20      territory-load --send-floor [--sessions N] [--seconds S]"
    );
    std::process::exit(2)
}

fn parse_args() -> Args {
    let mut a = Args {
        sessions: 1000,
        seconds: 20.0,
        guards: "still".into(),
        guard_count: 2,
        learning: false,
        probes: 100,
        binary: PathBuf::new(),
        time_limit: 60.0,
        train: false,
        sample: f64::INFINITY,
        floor_only: false,
        overlay: false,
        protocol: 1,
        send_floor: false,
        heavy: 0,
        send_floor_writer: None,
        checkpoint_secs: None,
        rolling: false,
        drain_secs: 2.0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut v = || it.next().unwrap_or_else(|| usage());
        match k.as_str() {
            "--sessions" => a.sessions = v().parse().unwrap_or_else(|_| usage()),
            "--seconds" => a.seconds = v().parse().unwrap_or_else(|_| usage()),
            "--guards" => a.guards = v(),
            "--guard-count" => a.guard_count = v().parse().unwrap_or_else(|_| usage()),
            "--learning" => a.learning = true,
            "--probes" => a.probes = v().parse().unwrap_or_else(|_| usage()),
            "--binary" => a.binary = v().into(),
            "--time-limit" => a.time_limit = v().parse().unwrap_or_else(|_| usage()),
            "--train" => a.train = true,
            "--sample" => a.sample = v().parse().unwrap_or_else(|_| usage()),
            "--floor-only" => a.floor_only = true,
            "--overlay" => a.overlay = true,
            "--protocol" => a.protocol = v().parse().unwrap_or_else(|_| usage()),
            "--send-floor" => a.send_floor = true,
            "--heavy" => a.heavy = v().parse().unwrap_or_else(|_| usage()),
            "--rolling" => a.rolling = true,
            "--drain-secs" => a.drain_secs = v().parse().unwrap_or_else(|_| usage()),
            "--checkpoint-secs" => {
                a.checkpoint_secs = Some(v().parse().unwrap_or_else(|_| usage()))
            }
            "--send-floor-writer" => {
                a.send_floor_writer = Some(v().parse().unwrap_or_else(|_| usage()))
            }
            _ => usage(),
        }
    }
    if a.binary.as_os_str().is_empty() {
        a.binary = territory_tests::territory_bin();
    }
    if a.sessions == 0
        || a.sessions > 5000
        || !(1.0..=3600.0).contains(&a.seconds)
        || !(1..=8).contains(&a.guard_count)
        || !(1..=2).contains(&a.protocol)
        || a.heavy > 64
    {
        eprintln!("bounds: 1 to 5000 sessions, 1 to 3600 seconds, 1 to 8 guards, protocol 1 or 2");
        std::process::exit(2);
    }
    a
}

/// utime + stime of a process, in seconds.
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let after = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|s| s.parse::<f64>().ok()).unwrap_or(0.0);
    // Fields 14 and 15 of /proc/PID/stat, counted after the ")" as 12 and 13 (0-based 11, 12).
    (ticks(11) + ticks(12)) / 100.0
}

fn rss_mib(pid: u32) -> f64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|kb| kb.parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

fn fds(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd")).map_or(0, |d| d.count())
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// The machine's floor: a thread that does nothing but sleep to deadlines 10 ms apart, until
/// `stop`; returns its gaps in ms (what a server's 100 Hz tick gets at best here).
fn timer_floor(stop: Arc<AtomicBool>) -> std::thread::JoinHandle<Vec<f64>> {
    std::thread::spawn(move || {
        let tick = Duration::from_millis(10);
        let mut gaps = Vec::new();
        let mut last = Instant::now();
        let mut next = last;
        while !stop.load(Ordering::Relaxed) {
            next += tick;
            let now = Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            } else {
                // Behind by more than a tick: start again from now, as a tokio interval does.
                next = now;
            }
            let now = Instant::now();
            gaps.push(now.duration_since(last).as_secs_f64() * 1e3);
            last = now;
        }
        gaps.sort_by(f64::total_cmp);
        gaps
    })
}

fn print_floor(gaps: &[f64]) {
    println!(
        "  machine floor (a lone thread sleeping to 10 ms deadlines): gap p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms over {} gaps",
        percentile(gaps, 0.5),
        percentile(gaps, 0.99),
        gaps.last().copied().unwrap_or(f64::NAN),
        gaps.len()
    );
}

#[derive(Default)]
struct ClientStats {
    games: u64,
    gaps_ms: Vec<f64>,
    latencies_ms: Vec<f64>,
    states: u64,
    /// Bytes of the states counted, as the WebSocket payload.
    state_bytes: u64,
}

fn scenario(args: &Args) -> Value {
    let mut players = Vec::new();
    for k in 0..args.guard_count {
        let a = std::f64::consts::TAU * k as f64 / args.guard_count as f64;
        let (x, y) = (15.0 + 9.0 * a.cos(), 14.0 + 9.0 * a.sin());
        let speed = if args.guards == "still" { 1e-6 } else { 1.0 };
        players.push(
            json!({"role": "guard", "speed": speed, "start": {"x": x, "y": y, "heading": 0.0},
            "training_region": {"x": [x - 2.0, x + 2.0], "y": [y - 2.0, y + 2.0]}}),
        );
    }
    // The invader starts at the top edge heading along it: the load generator's inputs turn it
    // in place against the wall (the paper's arena rule keeps it there), so it never arrives.
    players.push(json!({"role": "invader", "speed": 1.3, "start": {"x": 15.0, "y": 30.0, "heading": std::f64::consts::FRAC_PI_2},
        "training_region": {"x": [10.0, 20.0], "y": [25.0, 30.0]}}));
    json!({"name": "load", "time_limit": args.time_limit, "players": players})
}

async fn start_server(
    args: &Args,
    data: &std::path::Path,
) -> Result<(tokio::process::Child, String)> {
    let mut child = tokio::process::Command::new(&args.binary)
        .args([
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--no-bootstrap",
            "--max-sessions",
            &(args.sessions + args.heavy + 16).to_string(),
            // Every client comes from 127.0.0.1.
            "--max-sessions-per-address",
            &(args.sessions.max(args.heavy) + 16).to_string(),
            "--max-connections-per-address",
            &(args.sessions + 16).to_string(),
            "--max-http-connections-per-address",
            &(args.sessions + 64).to_string(),
            "--max-http-connections",
            &(args.sessions + 1024).to_string(),
            // A thousand sessions of learners hold more than one address's default share.
            "--session-memory-per-address-mb",
            "16384",
            // The generator creates every session from one address in a burst.
            "--rest-rate",
            "0",
        ])
        .args(
            args.checkpoint_secs
                .map(|c| vec!["--checkpoint-secs".to_owned(), c.to_string()])
                .unwrap_or_default(),
        )
        .arg("--data")
        .arg(data)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .kill_on_drop(true)
        .spawn()
        .with_context(|| format!("starting {}", args.binary.display()))?;
    let mut lines = tokio::io::BufReader::new(child.stdout.take().context("stdout")?).lines();
    let line = tokio::time::timeout(Duration::from_secs(20), lines.next_line())
        .await
        .context("server start timed out")??
        .context("server exited")?;
    let base = line
        .strip_prefix("territory listening on ")
        .context("unexpected first line")?
        .to_owned();
    Ok((child, base))
}

async fn guard_slots(args: &Args, http: &reqwest::Client, base: &str) -> Result<Vec<Value>> {
    Ok(match args.guards.as_str() {
        "still" | "straight" => vec![json!({"kind": "straight"}); args.guard_count],
        "apollonius" => vec![json!({"kind": "apollonius"}); args.guard_count],
        "facl" => {
            // Train a guard for this scenario's layout (3 inputs, like any guard) and use it in
            // every guard slot.
            let job: Value = http
                .post(format!("{base}/api/jobs"))
                .json(
                    &json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 50, "seed": 3}),
                )
                .send()
                .await?
                .json()
                .await?;
            let id = job["id"].as_str().context("job id")?.to_owned();
            loop {
                let j: Value = http
                    .get(format!("{base}/api/jobs/{id}"))
                    .send()
                    .await?
                    .json()
                    .await?;
                match j["status"].as_str() {
                    Some("succeeded") => break,
                    Some("queued" | "running") => {
                        tokio::time::sleep(Duration::from_millis(100)).await
                    }
                    other => bail!("training the guard failed: {other:?}"),
                }
            }
            let policies: Vec<Value> = http
                .get(format!("{base}/api/policies"))
                .send()
                .await?
                .json()
                .await?;
            let guard = policies
                .iter()
                .find(|p| p["job"] == id.as_str() && p["role"] == "guard")
                .context("a guard policy")?;
            vec![
                json!({"kind": "facl", "policy": guard["id"], "learn": args.learning});
                args.guard_count
            ]
        }
        other => bail!("unknown --guards {other}"),
    })
}

fn main() -> Result<()> {
    let args = parse_args();
    if let Some(n) = args.send_floor_writer {
        // The writer half of the send floor: as many threads as the server's runtime.
        return tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()?
            .block_on(send_floor_writer(n));
    }
    if args.rolling {
        // The clients and the harness stopping and starting nodes (which blocks, in
        // `spawn_blocking`) run side by side.
        return tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()?
            .block_on(territory_tests::rolling::run(
                territory_tests::rolling::Rolling {
                    sessions: args.sessions,
                    drain_secs: args.drain_secs,
                    settle_secs: args.seconds,
                },
            ));
    }
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?
        .block_on(run(args))
}

async fn run(args: Args) -> Result<()> {
    if args.send_floor {
        return send_floor(&args).await;
    }
    if args.floor_only {
        println!("territory-load: the machine's floor, {:.0} s", args.seconds);
        let stop = Arc::new(AtomicBool::new(false));
        let floor = timer_floor(stop.clone());
        tokio::time::sleep(Duration::from_secs_f64(args.seconds)).await;
        stop.store(true, Ordering::SeqCst);
        print_floor(&floor.join().expect("the floor thread ends"));
        return Ok(());
    }
    let data = tempfile::tempdir()?;
    let (mut child, base) = start_server(&args, data.path()).await?;
    let pid = child.id().context("server pid")?;
    let http = reqwest::Client::new();
    let mut slots = guard_slots(&args, &http, &base).await?;
    slots.push(json!({"kind": "human"}));
    let body = json!({"scenario": scenario(&args), "slots": slots, "countdown": 0.0});
    let ws_base = base.replacen("http://", "ws://", 1);

    println!(
        "territory-load: {} sessions ({} {} guards{}{}), one WebSocket client each, protocol {}, {:.0} s, server pid {pid}",
        args.sessions,
        args.guard_count,
        args.guards,
        if args.learning { ", learning" } else { "" },
        if args.overlay { ", overlay" } else { "" },
        args.protocol,
        args.seconds
    );
    let measuring = Arc::new(AtomicBool::new(false));
    let stop = Arc::new(AtomicBool::new(false));
    let connected = Arc::new(AtomicU64::new(0));
    let mut tasks = Vec::with_capacity(args.sessions);
    let setup_start = Instant::now();
    for k in 0..args.sessions {
        let created: Value = http
            .post(format!("{base}/api/sessions"))
            .json(&body)
            .send()
            .await?
            .json()
            .await?;
        let url = format!(
            "{ws_base}{}?token={}",
            created["ws_path"].as_str().context("ws_path")?,
            created["tokens"][0]["token"].as_str().context("token")?
        );
        // tungstenite zero-fills its read buffer on every read (128 KiB by default); states are
        // under 1 KiB, so a small buffer saves most of this generator's CPU.
        let config = tokio_tungstenite::tungstenite::protocol::WebSocketConfig::default()
            .read_buffer_size(8 * 1024);
        let (ws, _) = tokio_tungstenite::connect_async_with_config(url, Some(config), false)
            .await
            .context("websocket")?;
        connected.fetch_add(1, Ordering::Relaxed);
        let mut ws = ws;
        if args.protocol == 2 {
            ws.send(Message::Text(
                json!({"type": "hello", "protocol": 2}).to_string().into(),
            ))
            .await?;
        }
        if args.overlay {
            // A human who asked for the Apollonius overlay: every state carries it.
            ws.send(Message::Text(
                json!({"type": "overlay", "enabled": true})
                    .to_string()
                    .into(),
            ))
            .await?;
        }
        let probe = k < args.probes;
        let (measuring, stop) = (measuring.clone(), stop.clone());
        tasks.push(tokio::spawn(client(ws, probe, measuring, stop)));
    }
    println!(
        "  setup: {} sessions connected in {:.1} s",
        connected.load(Ordering::Relaxed),
        setup_start.elapsed().as_secs_f64()
    );
    if args.heavy > 0 {
        let hostile = reqwest::Client::builder()
            .local_address(std::net::IpAddr::from([127, 0, 0, 2]))
            .build()?;
        for _ in 0..args.heavy {
            let r = hostile
                .post(format!("{base}/api/sessions"))
                .json(&heavy_session())
                .send()
                .await?;
            if r.status() != 201 {
                bail!("a heavy session was refused: {}", r.text().await?);
            }
        }
        println!("  {} heavy machine sessions from 127.0.0.2", args.heavy);
    }
    // Let every session settle, then measure.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let checkpoints0 = checkpoints(&http, &base).await?;
    let (cpu0, self0, t0) = (
        cpu_seconds(pid),
        cpu_seconds(std::process::id()),
        Instant::now(),
    );
    let (rss0, fd0) = (rss_mib(pid), fds(pid));
    measuring.store(true, Ordering::SeqCst);
    let floor_stop = Arc::new(AtomicBool::new(false));
    let floor = timer_floor(floor_stop.clone());
    let health = tokio::spawn(health_latency(
        http.clone(),
        format!("{base}/health"),
        Duration::from_secs_f64(args.seconds),
    ));
    if args.train {
        // A training job runs through the measurement, on the server's job threads.
        let r = http
            .post(format!("{base}/api/jobs"))
            .json(
                &json!({"scenario": "paper-two-guards", "trials": 10, "epochs": 20000, "seed": 9}),
            )
            .send()
            .await?;
        println!("  training job queued: {}", r.status());
    }
    // Memory and open files every `sample` seconds (a soak shows whether they grow).
    let end = t0 + Duration::from_secs_f64(args.seconds);
    while Instant::now() < end {
        let left = end.saturating_duration_since(Instant::now());
        tokio::time::sleep(left.min(Duration::from_secs_f64(args.sample.min(3600.0)))).await;
        if args.sample < args.seconds {
            println!(
                "  t = {:5.0} s: server RSS {:.1} MiB, open files {}, CPU so far {:.0}%",
                t0.elapsed().as_secs_f64(),
                rss_mib(pid),
                fds(pid),
                (cpu_seconds(pid) - cpu0) / t0.elapsed().as_secs_f64() * 100.0
            );
        }
    }
    measuring.store(false, Ordering::SeqCst);
    floor_stop.store(true, Ordering::SeqCst);
    let wall = t0.elapsed().as_secs_f64();
    let (cpu1, self1) = (cpu_seconds(pid), cpu_seconds(std::process::id()));
    let (rss1, fd1) = (rss_mib(pid), fds(pid));
    let checkpoints1 = checkpoints(&http, &base).await?;
    stop.store(true, Ordering::SeqCst);
    // Stopping the server closes every stream, which ends the clients.
    let _ = child.start_kill();
    let _ = child.wait().await;
    let mut all_gaps = Vec::new();
    let mut all_lat = Vec::new();
    let mut worst_p99: f64 = 0.0;
    let mut states = 0u64;
    let mut state_bytes = 0u64;
    let mut games = 0u64;
    for t in tasks {
        let s = t.await?;
        states += s.states;
        state_bytes += s.state_bytes;
        games += s.games;
        let mut g = s.gaps_ms.clone();
        g.sort_by(f64::total_cmp);
        if !g.is_empty() {
            worst_p99 = worst_p99.max(percentile(&g, 0.99));
        }
        all_gaps.extend(s.gaps_ms);
        all_lat.extend(s.latencies_ms);
    }
    all_gaps.sort_by(f64::total_cmp);
    all_lat.sort_by(f64::total_cmp);
    let server_cpu = (cpu1 - cpu0) / wall * 100.0;
    let self_cpu = (self1 - self0) / wall * 100.0;
    println!(
        "  delivered: {states} states in {wall:.1} s = {:.0} states/s (target {} x 100 = {}); {games} games ended, were stored and rematched",
        states as f64 / wall,
        args.sessions,
        args.sessions * 100
    );
    println!(
        "  state size: {:.0} bytes per state ({}), {:.1} MB/s",
        state_bytes as f64 / states.max(1) as f64,
        if args.protocol == 2 {
            "binary frames"
        } else {
            "JSON"
        },
        state_bytes as f64 / wall / 1e6
    );
    println!(
        "  gap between states per client: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms (worst client's p99 {:.2} ms) over {} gaps",
        percentile(&all_gaps, 0.5),
        percentile(&all_gaps, 0.99),
        all_gaps.last().copied().unwrap_or(f64::NAN),
        worst_p99,
        all_gaps.len()
    );
    print_floor(&floor.join().expect("the floor thread ends"));
    let mut health = health.await?;
    health.sort_by(f64::total_cmp);
    println!(
        "  /health every 20 ms: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms over {} calls",
        percentile(&health, 0.5),
        percentile(&health, 0.99),
        health.last().copied().unwrap_or(f64::NAN),
        health.len()
    );
    println!(
        "  input to first state reflecting it: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms over {} probes",
        percentile(&all_lat, 0.5),
        percentile(&all_lat, 0.99),
        all_lat.last().copied().unwrap_or(f64::NAN),
        all_lat.len()
    );
    println!(
        "  CPU: server {server_cpu:.0}% ({:.1} us per session-tick), load generator {self_cpu:.0}% ({:.1} us per state received), of {} cores",
        (cpu1 - cpu0) * 1e6 / (args.sessions as f64 * 100.0 * wall),
        (self1 - self0) * 1e6 / (states.max(1) as f64),
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    println!(
        "  server memory: RSS {rss0:.0} -> {rss1:.0} MiB ({:.0} KiB per session), open files {fd0} -> {fd1}",
        rss1 * 1024.0 / args.sessions as f64
    );
    let (n, bytes, skipped, encode_us) = (
        checkpoints1.written - checkpoints0.written,
        checkpoints1.bytes - checkpoints0.bytes,
        checkpoints1.skipped - checkpoints0.skipped,
        checkpoints1.encode_us - checkpoints0.encode_us,
    );
    println!(
        "  checkpoints: {:.0} a second, {:.1} KB/s ({:.0} bytes each), {skipped} skipped; serializing them {:.2}% of one core",
        n as f64 / wall,
        bytes as f64 / wall / 1e3,
        bytes as f64 / n.max(1) as f64,
        encode_us as f64 / 1e6 / wall * 100.0
    );
    Ok(())
}

/// The server's checkpoint totals, from `/health`.
async fn checkpoints(http: &reqwest::Client, base: &str) -> Result<proto::api::CheckpointTotals> {
    let h: proto::api::Health = http
        .get(format!("{base}/health"))
        .send()
        .await?
        .json()
        .await?;
    Ok(h.checkpoints)
}

/// Milliseconds of each `GET url`, one every 20 ms for `d`.
async fn health_latency(http: reqwest::Client, url: String, d: Duration) -> Vec<f64> {
    let end = Instant::now() + d;
    let mut took = Vec::new();
    while Instant::now() < end {
        let t0 = Instant::now();
        if let Ok(r) = http.get(&url).send().await
            && r.bytes().await.is_ok()
        {
            took.push(t0.elapsed().as_secs_f64() * 1000.0);
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    took
}

/// The hostile probe's session: 8 Apollonius guards and 8 Apollonius invaders of speed 0.01,
/// speed 100, a time limit of 1000 s and no capture radius: a game that never ends.
fn heavy_session() -> Value {
    let mut guards = Vec::new();
    for k in 0..8 {
        guards.push(json!({"role": "guard", "speed": 1.0,
            "start": {"x": 2.0 + 3.0 * k as f64, "y": 3.0, "heading": 0.0},
            "training_region": {"x": [0.0, 10.0], "y": [0.0, 10.0]}}));
        guards.push(json!({"role": "invader", "speed": 0.01,
            "start": {"x": 2.0 + 3.0 * k as f64, "y": 27.0, "heading": 0.0},
            "training_region": {"x": [0.0, 10.0], "y": [20.0, 30.0]}}));
    }
    let scenario =
        json!({"name": "heavy", "time_limit": 1000.0, "capture_radius": 0.0, "players": guards});
    json!({"scenario": scenario, "speed": 100.0, "slots": vec![json!({"kind": "apollonius"}); 16]})
}

/// One client: reads every message, records gaps while measuring; a probe client also turns its
/// invader every 250 ms and times the first state whose heading moves the new way.
async fn client(
    ws: tokio_tungstenite::WebSocketStream<
        tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>,
    >,
    probe: bool,
    measuring: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
) -> ClientStats {
    let (mut tx, mut rx) = ws.split();
    let mut stats = ClientStats::default();
    let mut last: Option<Instant> = None;
    let mut last_heading: Option<f64> = None;
    let mut pending: Option<(Instant, f64)> = None;
    let mut sign = 1.0;
    let mut next_probe = Instant::now() + Duration::from_millis(300);
    // No timer per message (it would cost a timer-wheel entry 100 times a second per client):
    // the run ends when the server is stopped and the stream closes.
    while !stop.load(Ordering::Relaxed) {
        let msg = match rx.next().await {
            Some(Ok(m)) => m,
            _ => break,
        };
        let now = Instant::now();
        let (text, size) = match &msg {
            Message::Text(t) => (Some(t.as_str()), t.len()),
            Message::Binary(b) => (None, b.len()),
            _ => continue,
        };
        // Cheap type check: only states matter here (binary frames are states); a game that
        // ended is started again.
        if let Some(t) = text
            && !t.starts_with("{\"type\":\"state\"")
        {
            if t.starts_with("{\"type\":\"ended\"") {
                stats.games += 1;
                let _ = tx
                    .send(Message::Text(json!({"type": "rematch"}).to_string().into()))
                    .await;
            }
            continue;
        }
        let on = measuring.load(Ordering::Relaxed);
        if on {
            stats.states += 1;
            stats.state_bytes += size as u64;
            if let Some(l) = last {
                stats
                    .gaps_ms
                    .push(now.duration_since(l).as_secs_f64() * 1e3);
            }
        }
        last = Some(now);
        if !probe {
            continue;
        }
        let heading = match (text, &msg) {
            (Some(t), _) => match serde_json::from_str::<Value>(t) {
                Ok(v) => v["players"]
                    .as_array()
                    .and_then(|p| p.last())
                    .and_then(|p| p["heading"].as_f64())
                    .unwrap_or(0.0),
                Err(_) => continue,
            },
            (None, Message::Binary(b)) => match proto::frame::decode(b) {
                Ok(st) => st.players.last().map_or(0.0, |p| p.heading),
                Err(_) => continue,
            },
            _ => continue,
        };
        if let (Some((sent, s)), Some(prev)) = (pending, last_heading) {
            let d = heading - prev;
            if d * s > 1e-9 {
                if on {
                    stats
                        .latencies_ms
                        .push(now.duration_since(sent).as_secs_f64() * 1e3);
                }
                pending = None;
            }
        }
        last_heading = Some(heading);
        if pending.is_none() && now >= next_probe {
            sign = -sign;
            let u = heading + sign * 0.5;
            if tx
                .send(Message::Text(
                    json!({"type": "input", "heading": u}).to_string().into(),
                ))
                .await
                .is_err()
            {
                break;
            }
            pending = Some((Instant::now(), sign));
            next_probe = now + Duration::from_millis(250);
        }
    }
    let _ = tx.close().await;
    stats
}

/// A state's size on the wire for the send floor: a 3-player JSON state is about 330 bytes.
const FLOOR_FRAME: usize = 330;

/// The machine's floor for the server's part of a state: a process with the server's runtime
/// that only writes one `FLOOR_FRAME`-byte chunk to each of N loopback sockets every 10 ms
/// (two loops, as the server's two shards), while this process reads them. Its CPU per write is
/// what the kernel and the runtime cost for one state, with no game, encoding or WebSocket.
async fn send_floor(args: &Args) -> Result<()> {
    use tokio::io::AsyncReadExt;
    let me = std::env::current_exe()?;
    let mut child = tokio::process::Command::new(me)
        .args(["--send-floor-writer", &args.sessions.to_string()])
        .stdout(Stdio::piped())
        .kill_on_drop(true)
        .spawn()?;
    let pid = child.id().context("writer pid")?;
    let mut lines = tokio::io::BufReader::new(child.stdout.take().context("stdout")?).lines();
    let addr = lines.next_line().await?.context("the writer's address")?;
    let received = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let mut readers = Vec::new();
    for _ in 0..args.sessions {
        let mut sock = tokio::net::TcpStream::connect(addr.trim()).await?;
        let (received, stop) = (received.clone(), stop.clone());
        readers.push(tokio::spawn(async move {
            let mut buf = vec![0u8; 8192];
            while !stop.load(Ordering::Relaxed) {
                match sock.read(&mut buf).await {
                    Ok(0) | Err(_) => break,
                    Ok(n) => {
                        received.fetch_add(n as u64, Ordering::Relaxed);
                    }
                }
            }
        }));
    }
    tokio::time::sleep(Duration::from_secs(2)).await;
    let (cpu0, self0, b0, t0) = (
        cpu_seconds(pid),
        cpu_seconds(std::process::id()),
        received.load(Ordering::Relaxed),
        Instant::now(),
    );
    tokio::time::sleep(Duration::from_secs_f64(args.seconds)).await;
    let wall = t0.elapsed().as_secs_f64();
    let (cpu1, self1, b1) = (
        cpu_seconds(pid),
        cpu_seconds(std::process::id()),
        received.load(Ordering::Relaxed),
    );
    stop.store(true, Ordering::SeqCst);
    let _ = child.start_kill();
    let writes = (b1 - b0) as f64 / FLOOR_FRAME as f64;
    println!(
        "territory-load --send-floor: {} loopback sockets, one {FLOOR_FRAME}-byte write each every 10 ms, {wall:.0} s",
        args.sessions
    );
    println!(
        "  {:.0} writes/s (target {}); writer CPU {:.0}% = {:.2} us per write; reader CPU {:.2} us per write",
        writes / wall,
        args.sessions * 100,
        (cpu1 - cpu0) / wall * 100.0,
        (cpu1 - cpu0) * 1e6 / writes.max(1.0),
        (self1 - self0) * 1e6 / writes.max(1.0)
    );
    Ok(())
}

async fn send_floor_writer(n: usize) -> Result<()> {
    use tokio::io::AsyncWriteExt;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    println!("{}", listener.local_addr()?);
    let mut socks = Vec::with_capacity(n);
    for _ in 0..n {
        let (s, _) = listener.accept().await?;
        s.set_nodelay(true)?;
        socks.push(s);
    }
    let frame = Arc::new(vec![b'x'; FLOOR_FRAME]);
    let half = n.div_ceil(2);
    let mut loops = Vec::new();
    let mut rest = socks;
    while !rest.is_empty() {
        let tail = rest.split_off(half.min(rest.len()));
        let mut mine = std::mem::replace(&mut rest, tail);
        let frame = frame.clone();
        loops.push(tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(10));
            loop {
                tick.tick().await;
                for s in &mut mine {
                    if s.write_all(&frame).await.is_err() {
                        return;
                    }
                }
            }
        }));
    }
    for l in loops {
        let _ = l.await;
    }
    Ok(())
}
