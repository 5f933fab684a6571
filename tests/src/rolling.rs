//! `territory-load --rolling`: live games through a rolling restart. Three nodes on the
//! PostgreSQL `TERRITORY_TEST_DATABASE` names, behind HAProxy with the project's
//! `deploy/haproxy.cfg`, host N games, each played by a bot that follows its game wherever it
//! goes (`moved`, or after a crash the session's new `ws_url`). Every node in turn is stopped
//! (SIGTERM: it drains and hands its games over) and started again under the same name. Prints
//! the games lost, each client's longest wait between two states, the states delivered and
//! what the checkpoints cost.

use std::process::{Child, Command};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use futures_util::SinkExt;
use proto::api::{Health, SessionCreated};
use proto::ws::ServerMessage;
use serde_json::json;
use tokio_tungstenite::tungstenite::Message;

use crate::bot::{next_or_close, try_join};

/// What the rolling restart is run with.
#[derive(Debug, Clone)]
pub struct Rolling {
    pub sessions: usize,
    /// Each node's `--drain-secs`.
    pub drain_secs: f64,
    /// Seconds between a node back up and the next one stopped.
    pub settle_secs: f64,
}

/// One client's game as it saw it.
#[derive(Debug, Default)]
struct Client {
    states: u64,
    /// The longest wall-clock wait between two states across a move (the last state on one
    /// node, the first on the next).
    longest_gap: Duration,
    /// The longest between two states on one connection: what the machine's load alone costs.
    longest_still: Duration,
    moves: u64,
    lost: bool,
}

struct Node {
    name: String,
    child: Child,
    addr: String,
}

/// A benchmark that fails leaves no server behind.
impl Drop for Node {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// HAProxy, stopped with the benchmark.
struct Proxy(Child);

impl Drop for Proxy {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `n` distinct free ports (each probe held until all are chosen, so none comes twice).
fn free_ports(n: usize) -> Vec<u16> {
    let probes: Vec<std::net::TcpListener> = (0..n)
        .filter_map(|_| std::net::TcpListener::bind("127.0.0.1:0").ok())
        .collect();
    probes
        .iter()
        .filter_map(|l| l.local_addr().ok())
        .map(|a| a.port())
        .collect()
}

/// Node `name` on `port` (the same port when it is started again: the proxy's address for it).
fn start_node(
    r: &Rolling,
    name: &str,
    port: u16,
    db: &str,
    proxy: &str,
    data: &std::path::Path,
) -> Node {
    let n = (r.sessions + 64).to_string();
    let drain = r.drain_secs.to_string();
    let public = format!("{proxy}/n/{name}");
    let bind = format!("127.0.0.1:{port}");
    // As `serve_command`, on a port of its own.
    let mut cmd = Command::new(crate::territory_bin());
    cmd.args(["serve", "--bind", &bind, "--no-bootstrap", "--data"])
        .arg(data.join(name))
        .env(
            "RUST_LOG",
            std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into()),
        )
        .args([
            "--database",
            db,
            "--node",
            name,
            "--public-url",
            &public,
            "--trusted-proxy",
            "127.0.0.1/32",
            "--rest-rate",
            "0",
            "--job-threads",
            "0",
            "--max-sessions",
            &n,
            "--max-sessions-per-address",
            &n,
            "--max-connections-per-address",
            &n,
            "--max-http-connections-per-address",
            &n,
            "--drain-secs",
            &drain,
            "--session-lease-secs",
            "2",
        ]);
    let (child, direct) = crate::spawn_serving(cmd);
    Node {
        name: name.into(),
        child,
        addr: direct.trim_start_matches("http://").to_owned(),
    }
}

fn haproxy(proxy: &str, nodes: &[Node]) -> Result<Proxy> {
    let mut cmd = Command::new("haproxy");
    cmd.args([
        "-db",
        "-f",
        concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/haproxy.cfg"),
    ])
    .env("PROXY_BIND", proxy.trim_start_matches("http://"))
    .stdout(std::process::Stdio::null())
    .stderr(std::process::Stdio::null());
    for (k, n) in nodes.iter().enumerate() {
        cmd.env(format!("NODE{}_ADDR", k + 1), &n.addr);
    }
    cmd.spawn()
        .map(Proxy)
        .context("haproxy starts (apt-get install haproxy)")
}

/// Waits until `url` answers 200.
async fn up(url: &str, within: Duration) -> Result<()> {
    let deadline = Instant::now() + within;
    while Instant::now() < deadline {
        if let Ok(r) = reqwest::get(url).await
            && r.status() == 200
        {
            return Ok(());
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    bail!("{url} did not answer 200 within {within:?}")
}

/// The endless game of the hand-off tests: guards running straight cannot catch a bot circling
/// far from the territory with a capture radius this small.
fn endless_game() -> Result<serde_json::Value> {
    let mut spec = territory::game::builtin("paper-two-guards").context("the paper's scenario")?;
    spec.capture_radius = 0.05;
    spec.time_limit = 900.0;
    Ok(json!({"scenario": spec, "countdown": 0,
              "slots": [{"kind": "straight"}, {"kind": "straight"}, {"kind": "human"}]}))
}

fn circling(me: &proto::ws::PlayerState) -> f64 {
    let (dx, dy) = (me.x - 10.0, me.y - 20.0);
    let r = dx.hypot(dy).max(1e-9);
    dy.atan2(dx) + std::f64::consts::FRAC_PI_2 + ((r - 6.0) / 3.0).clamp(-1.0, 1.0)
}

/// Plays one game until `stop`, following it across moves.
async fn client(proxy: String, created: SessionCreated, stop: Arc<AtomicBool>) -> Client {
    let mut c = Client::default();
    let id = created.session.id.clone();
    let slot = created.tokens[0].slot;
    let (mut url, mut token) = (created.ws_url.clone(), created.tokens[0].token.clone());
    let mut last: Option<Instant> = None;
    while !stop.load(Ordering::Relaxed) {
        // Where the game goes on: where `moved` said, else (a node that crashed) where the
        // store says once a node adopted it; asked again until it opens, for at most 30 s.
        let deadline = Instant::now() + Duration::from_secs(30);
        let (mut ws, next) = loop {
            if let Some(joined) = try_join(&url, &token, Duration::from_secs(1)).await {
                break joined;
            }
            if Instant::now() > deadline {
                c.lost = true;
                return c;
            }
            if let Some(now) = where_now(&proxy, &id).await {
                url = now;
            }
        };
        token = next;
        let mut first = true;
        while !stop.load(Ordering::Relaxed) {
            match next_or_close(&mut ws).await {
                Ok(ServerMessage::State(st)) => {
                    let now = Instant::now();
                    if let Some(t) = last {
                        let gap = if first {
                            &mut c.longest_gap
                        } else {
                            &mut c.longest_still
                        };
                        *gap = (*gap).max(now - t);
                    }
                    first = false;
                    last = Some(now);
                    c.states += 1;
                    let input = json!({"type": "input", "heading": circling(&st.players[slot])});
                    let _ = ws.send(Message::Text(input.to_string().into())).await;
                }
                Ok(ServerMessage::Moved(m)) => {
                    url = m.ws_url;
                    token = m.reconnect.unwrap_or(token);
                    c.moves += 1;
                }
                Ok(ServerMessage::Ended(_)) => {
                    c.lost = true;
                    return c;
                }
                Ok(_) => {}
                Err(_) => break,
            }
        }
    }
    c
}

/// The session's `ws_url` as the store has it, unless it is lost.
async fn where_now(proxy: &str, id: &str) -> Option<String> {
    let r = reqwest::get(format!("{proxy}/api/sessions/{id}"))
        .await
        .ok()?;
    let i = r.json::<proto::api::SessionInfo>().await.ok()?;
    (i.status != proto::api::SessionStatus::Lost).then_some(i.ws_url)
}

/// The checkpoint totals of every node (their sum) and the CPU seconds of their processes.
async fn totals(proxy: &str, nodes: &[Node]) -> (u64, u64, f64) {
    let (mut n, mut bytes, mut cpu) = (0, 0, 0.0);
    for node in nodes {
        if let Ok(r) = reqwest::get(format!("{proxy}/n/{}/health", node.name)).await
            && let Ok(h) = r.json::<Health>().await
        {
            n += h.checkpoints.written;
            bytes += h.checkpoints.bytes;
        }
        cpu += cpu_seconds(node.child.id());
    }
    (n, bytes, cpu)
}

fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let after = stat.rsplit_once(')').map_or("", |(_, a)| a);
    let f: Vec<f64> = after
        .split_whitespace()
        .map(|x| x.parse().unwrap_or(0.0))
        .collect();
    (f.get(11).unwrap_or(&0.0) + f.get(12).unwrap_or(&0.0)) / 100.0
}

pub async fn run(r: Rolling) -> Result<()> {
    let db = crate::pg_database(&format!("rolling-{}", std::process::id())).await;
    let data = tempfile::tempdir()?;
    let mut ports = free_ports(4);
    let proxy = format!("http://127.0.0.1:{}", ports.pop().context("free ports")?);
    let mut nodes: Vec<Node> = (0..3)
        .map(|k| {
            start_node(
                &r,
                &format!("node{}", k + 1),
                ports[k],
                &db,
                &proxy,
                data.path(),
            )
        })
        .collect();
    let ha = haproxy(&proxy, &nodes)?;
    for n in &nodes {
        up(
            &format!("{proxy}/n/{}/health", n.name),
            Duration::from_secs(15),
        )
        .await?;
    }
    let http = reqwest::Client::new();
    let body = endless_game()?;
    let stop = Arc::new(AtomicBool::new(false));
    let mut tasks = Vec::with_capacity(r.sessions);
    for _ in 0..r.sessions {
        let resp = http
            .post(format!("{proxy}/api/sessions"))
            .json(&body)
            .send()
            .await?;
        if resp.status() != 201 {
            bail!("a session was refused: {}", resp.text().await?);
        }
        let created: SessionCreated = resp.json().await?;
        tasks.push(tokio::spawn(client(proxy.clone(), created, stop.clone())));
    }
    println!(
        "territory-load --rolling: {} games on 3 nodes behind HAProxy; drain {} s",
        r.sessions, r.drain_secs
    );
    let t0 = Instant::now();
    tokio::time::sleep(Duration::from_secs_f64(r.settle_secs)).await;
    // What each node process wrote and spent, read just before it stops and at the end.
    let (mut ck_n, mut ck_bytes, mut cpu) = (0u64, 0u64, 0.0f64);
    for k in 0..nodes.len() {
        let (n, b, c) = totals(&proxy, &nodes[k..=k]).await;
        (ck_n, ck_bytes, cpu) = (ck_n + n, ck_bytes + b, cpu + c);
        let name = nodes[k].name.clone();
        let stopping = Instant::now();
        crate::bot::signal(nodes[k].child.id(), "-TERM");
        // Waiting for a process, and starting one, block: off the runtime the clients run on.
        let mut old = nodes.remove(k);
        let old = tokio::task::spawn_blocking(move || {
            let _ = old.child.wait();
            old
        })
        .await?;
        println!(
            "  {name} stopped after {:.1?} (drain and hand-off)",
            stopping.elapsed()
        );
        drop(old);
        let (r2, name2, port, db2, proxy2) =
            (r.clone(), name.clone(), ports[k], db.clone(), proxy.clone());
        let dir = data.path().to_owned();
        let node =
            tokio::task::spawn_blocking(move || start_node(&r2, &name2, port, &db2, &proxy2, &dir))
                .await?;
        nodes.insert(k, node);
        up(&format!("{proxy}/n/{name}/health"), Duration::from_secs(20)).await?;
        tokio::time::sleep(Duration::from_secs_f64(r.settle_secs)).await;
    }
    let (n, b, c) = totals(&proxy, &nodes).await;
    let wall = t0.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    let mut clients = Vec::with_capacity(tasks.len());
    for t in tasks {
        clients.push(t.await?);
    }
    report(&clients, wall, ck_n + n, ck_bytes + b, cpu + c);
    drop((nodes, ha));
    Ok(())
}

fn report(clients: &[Client], wall: f64, checkpoints: u64, bytes: u64, cpu: f64) {
    let lost = clients.iter().filter(|c| c.lost).count();
    let states: u64 = clients.iter().map(|c| c.states).sum();
    let moves: u64 = clients.iter().map(|c| c.moves).sum();
    let quantiles = |of: fn(&Client) -> Duration| {
        let mut ms: Vec<f64> = clients.iter().map(|c| of(c).as_secs_f64() * 1e3).collect();
        ms.sort_by(f64::total_cmp);
        let at = |q: f64| {
            ms.get(((ms.len() as f64 - 1.0) * q).round() as usize)
                .copied()
                .unwrap_or(f64::NAN)
        };
        format!(
            "p50 {:.0} ms, p99 {:.0} ms, max {:.0} ms",
            at(0.5),
            at(0.99),
            at(1.0)
        )
    };
    println!("  games lost: {lost} of {}", clients.len());
    println!(
        "  moves followed: {moves}; states delivered: {states} ({:.0}/s)",
        states as f64 / wall
    );
    println!(
        "  each client's longest wait between two states across a hand-off: {}",
        quantiles(|c| c.longest_gap)
    );
    println!(
        "  and on one connection (the machine's load, the floor): {}",
        quantiles(|c| c.longest_still)
    );
    println!(
        "  checkpoints: {:.0}/s, {:.1} KB/s; the nodes' CPU, from their starts, {:.0} s in all",
        checkpoints as f64 / wall,
        bytes as f64 / wall / 1e3,
        cpu
    );
}
