//! Several nodes on one PostgreSQL, with HAProxy (deploy/haproxy.cfg, unchanged) in front: sessions
//! land on several nodes and stream from wherever `ws_url` says; an upgrade on the wrong node is
//! told where to go; a 10-trial job runs on every node; a node killed with SIGKILL loses its
//! trials to the others within the lease, and its sessions turn `lost`; behind the proxy, each
//! client has its own budgets (the nodes read the client from the proxy's PROXY protocol
//! header). Every process is started here and stopped by its PID.

use std::collections::{HashMap, HashSet};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use proto::api::{
    JobInfo, JobStatus, PolicyInfo, SessionCreated, SessionInfo, SessionStatus, TrialStatus,
};
use serde_json::json;
use tokio_tungstenite::tungstenite::Message;

/// Seconds a trial's lease lasts in this cluster (short, so a death shows quickly).
const LEASE_SECS: f64 = 2.0;
/// How often an idle runner polls for work, in ms.
const POLL_MS: u64 = 100;

/// The nodes trust the proxy's address and no other: HAProxy connects from 127.0.0.1 with a
/// PROXY protocol header (deploy/haproxy.cfg's send-proxy-v2).
const PROXY_ADDRESS: &str = "127.0.0.1/32";

struct Node {
    name: String,
    child: Child,
    /// Where the node listens (`host:port`), for the proxy: a plain request from the test
    /// itself, also on 127.0.0.1, would come from a trusted proxy without a header.
    addr: String,
    /// The node through the proxy's pinned path, `{proxy}/n/{name}`.
    base: String,
}

/// Processes killed by PID when the test ends, however it ends.
struct Cluster {
    nodes: Vec<Node>,
    proxy: Option<Child>,
    proxy_url: String,
    database: String,
    data: tempfile::TempDir,
    /// Flags every node gets besides the cluster's own.
    extra: Vec<String>,
}

impl Drop for Cluster {
    fn drop(&mut self) {
        for n in &mut self.nodes {
            let _ = n.child.kill();
            let _ = n.child.wait();
        }
        if let Some(p) = &mut self.proxy {
            let _ = p.kill();
            let _ = p.wait();
        }
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

impl Cluster {
    fn start_node(&self, name: &str) -> Node {
        let public = format!("{}/n/{name}", self.proxy_url);
        let (lease, poll) = (LEASE_SECS.to_string(), POLL_MS.to_string());
        let mut cmd = territory_tests::serve_command(
            &self.data.path().join(name),
            &[
                "--rest-rate",
                "0",
                "--database",
                &self.database,
                "--node",
                name,
                "--public-url",
                &public,
                "--job-threads",
                "1",
                "--lease-secs",
                &lease,
                "--session-lease-secs",
                "2",
                "--claim-poll-ms",
                &poll,
                "--trusted-proxy",
                PROXY_ADDRESS,
            ],
        );
        cmd.args(&self.extra);
        let (child, direct) = territory_tests::spawn_serving(cmd);
        Node {
            name: name.into(),
            child,
            addr: direct.trim_start_matches("http://").to_owned(),
            base: public,
        }
    }

    async fn start(n: usize, extra: &[&str]) -> Self {
        let data = tempfile::tempdir().unwrap();
        let database =
            territory_tests::pg_database(&format!("cluster:{}", data.path().display())).await;
        let mut c = Cluster {
            nodes: vec![],
            proxy: None,
            proxy_url: format!("http://127.0.0.1:{}", free_port()),
            database,
            data,
            extra: extra.iter().map(|s| s.to_string()).collect(),
        };
        for k in 1..=n {
            let node = c.start_node(&format!("node{k}"));
            c.nodes.push(node);
        }
        c
    }

    /// HAProxy with the project's own config, the nodes' addresses in its environment.
    async fn start_proxy(&mut self) {
        let bind = self.proxy_url.trim_start_matches("http://").to_owned();
        let mut cmd = Command::new(haproxy());
        cmd.args([
            "-db",
            "-f",
            concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/haproxy.cfg"),
        ])
        .env("PROXY_BIND", &bind)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
        // The config names three servers; a smaller cluster fills them with its nodes again.
        for k in 0..3 {
            let n = &self.nodes[k % self.nodes.len()];
            cmd.env(format!("NODE{}_ADDR", k + 1), &n.addr);
        }
        self.proxy = Some(cmd.spawn().expect("haproxy starts (tests/run installs it)"));
        // Up once every node passes its health check through it.
        let deadline = Instant::now() + Duration::from_secs(15);
        let http = reqwest::Client::new();
        loop {
            let mut up = 0;
            for n in &self.nodes {
                let url = format!("{}/n/{}/health", self.proxy_url, n.name);
                if let Ok(r) = http.get(&url).send().await
                    && r.status() == 200
                {
                    up += 1;
                }
            }
            if up == self.nodes.len() {
                return;
            }
            assert!(Instant::now() < deadline, "haproxy did not come up");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    fn node(&self, name: &str) -> &Node {
        self.nodes.iter().find(|n| n.name == name).unwrap()
    }
}

fn haproxy() -> String {
    ["/usr/sbin/haproxy", "/usr/local/sbin/haproxy"]
        .into_iter()
        .find(|p| std::path::Path::new(p).exists())
        .unwrap_or("haproxy")
        .to_owned()
}

async fn get<T: serde::de::DeserializeOwned>(url: &str) -> T {
    let r = reqwest::get(url).await.unwrap();
    assert_eq!(r.status(), 200, "{url}");
    r.json().await.unwrap()
}

/// States received on `ws_url` in one second.
async fn states_in_a_second(ws_url: &str) -> usize {
    let (mut ws, _) = tokio_tungstenite::connect_async(ws_url).await.unwrap();
    let end = Instant::now() + Duration::from_secs(1);
    let mut states = 0;
    while let Ok(Some(Ok(m))) = tokio::time::timeout_at(end.into(), ws.next()).await {
        if let Message::Text(t) = m
            && t.as_str().starts_with("{\"type\":\"state\"")
        {
            states += 1;
        }
    }
    states
}

/// The two three-node tests run one after the other: each starts a cluster of its own, and
/// their timing bounds (100 states a second, a lease's reclaim) are for one cluster on the
/// machine at a time.
static ONE_CLUSTER: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// Six sessions with a human slot and one machine-only session, created through the proxy.
async fn seven_sessions(proxy: &str) -> Vec<SessionCreated> {
    let mut created: Vec<SessionCreated> = vec![];
    for _ in 0..6 {
        created.push(
            territory_tests::post_ok(
                proxy,
                "/api/sessions",
                json!({"scenario": "paper-two-guards", "slots": [{"kind": "apollonius"}, {"kind": "apollonius"}, {"kind": "human"}]}),
            )
            .await,
        );
    }
    created.push(
        territory_tests::post_ok(
            proxy,
            "/api/sessions",
            json!({"scenario": "paper-two-guards", "slots": [{"kind": "apollonius"}, {"kind": "apollonius"}, {"kind": "straight"}]}),
        )
        .await,
    );
    created
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sessions_land_on_several_nodes_and_stream_where_their_ws_url_says() {
    let _one = ONE_CLUSTER.lock().await;
    let mut c = Cluster::start(3, &[]).await;
    c.start_proxy().await;
    let proxy = c.proxy_url.clone();

    // Sessions created through the proxy land on several nodes; each streams its 100 Hz to a
    // client that connects where ws_url says (through the proxy, to the owner).
    let created = seven_sessions(&proxy).await;
    let owners: HashSet<&str> = created.iter().map(|s| s.session.node.as_str()).collect();
    assert!(owners.len() >= 2, "sessions on {owners:?}");
    for s in &created {
        let prefix = format!(
            "ws://{}/n/{}/api/sessions/",
            proxy.trim_start_matches("http://"),
            s.session.node
        );
        assert!(s.ws_url.starts_with(&prefix), "{} vs {prefix}", s.ws_url);
        // The id names no node: a session keeps it wherever it goes on.
        assert!(!s.session.id.contains('.'), "{}", s.session.id);
    }
    // A human slot's session waits for its player; watch one that runs: the machine-only one.
    let n = states_in_a_second(&created[6].ws_url).await;
    // 100 Hz for one second; a connection's first state and the machine's scheduling give or
    // take a few.
    assert!(
        (85..=110).contains(&n),
        "{n} states in a second through the proxy"
    );

    // Any node lists every node's sessions, each with its owner and ws_url.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let listed: Vec<SessionInfo> = get(&format!("{}/api/sessions", c.nodes[0].base)).await;
    for s in &created {
        let l = listed
            .iter()
            .find(|l| l.id == s.session.id)
            .unwrap_or_else(|| panic!("{} not listed", s.session.id));
        assert_eq!(
            (l.node.as_str(), l.ws_url.as_str()),
            (s.session.node.as_str(), s.ws_url.as_str())
        );
    }
    // An upgrade on a node that does not own the session: 421 with the owner's URL.
    let s = &created[0];
    let other = c.nodes.iter().find(|n| n.name != s.session.node).unwrap();
    let url = format!("{}{}", other.base.replacen("http", "ws", 1), s.ws_path);
    match tokio_tungstenite::connect_async(url).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
            assert_eq!(r.status().as_u16(), 421);
            let body: proto::api::ErrorBody =
                serde_json::from_slice(r.body().as_deref().unwrap()).unwrap();
            assert_eq!(body.code, "wrong_node");
            assert_eq!(
                body.owner_url.as_deref(),
                Some(format!("{proxy}/n/{}", s.session.node).as_str())
            );
        }
        other => panic!("{other:?}"),
    }
    // GET of another node's session from any node says where it lives.
    let one: SessionInfo = get(&format!("{}/api/sessions/{}", other.base, s.session.id)).await;
    assert_eq!(one.ws_url, s.ws_url);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_node_loses_its_trials_within_the_lease_and_its_sessions_go_on_elsewhere() {
    let _one = ONE_CLUSTER.lock().await;
    let mut c = Cluster::start(3, &[]).await;
    c.start_proxy().await;
    let proxy = c.proxy_url.clone();
    let created = seven_sessions(&proxy).await;
    // Published within a beat: the kill below must find them in the store.
    tokio::time::sleep(Duration::from_millis(1500)).await;

    // A 10-trial job is claimed by every node; one node is killed mid-job.
    let job: JobInfo = territory_tests::post_ok(
        &proxy,
        "/api/jobs",
        json!({"scenario": "paper-two-guards", "trials": 10, "epochs": 150, "seed": 11}),
    )
    .await;
    let jurl = format!("{}/api/jobs/{}", c.nodes[0].base, job.id);
    let victim = "node2";
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut ran_on: HashSet<String> = HashSet::new();
    // Wait for the victim to hold a trial, then kill it.
    let held: Vec<usize> = loop {
        let j: JobInfo = get(&jurl).await;
        for t in &j.trial_states {
            if let Some(n) = &t.node {
                ran_on.insert(n.clone());
            }
        }
        let held: Vec<usize> = j
            .trial_states
            .iter()
            .filter(|t| t.status == TrialStatus::Running && t.node.as_deref() == Some(victim))
            .map(|t| t.trial)
            .collect();
        if !held.is_empty() && j.progress.epochs_done > 0 {
            break held;
        }
        assert!(
            Instant::now() < deadline,
            "{victim} never held a trial: {j:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    let victim_sessions: Vec<String> = created
        .iter()
        .filter(|s| s.session.node == victim)
        .map(|s| s.session.id.clone())
        .collect();
    let pos = c.nodes.iter().position(|n| n.name == victim).unwrap();
    let mut dead = c.nodes.remove(pos);
    dead.child.kill().unwrap(); // SIGKILL
    dead.child.wait().unwrap();
    let killed = Instant::now();
    // Its trials run elsewhere within the lease plus a poll (and a renewal's slack).
    let mut reclaimed: HashMap<usize, Duration> = HashMap::new();
    let final_job = loop {
        let j: JobInfo = get(&jurl).await;
        for t in &j.trial_states {
            if let Some(n) = &t.node {
                ran_on.insert(n.clone());
            }
            if held.contains(&t.trial)
                && t.attempts == 2
                && t.node.as_deref() != Some(victim)
                && !reclaimed.contains_key(&t.trial)
            {
                reclaimed.insert(t.trial, killed.elapsed());
            }
        }
        if j.status.is_final() {
            break j;
        }
        assert!(
            Instant::now() < killed + Duration::from_secs(60),
            "job still {:?}",
            j.status
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert_eq!(
        final_job.status,
        JobStatus::Succeeded,
        "{:?}",
        final_job.error
    );
    let bound = Duration::from_secs_f64(LEASE_SECS)
        + Duration::from_millis(POLL_MS)
        + Duration::from_secs(1);
    for t in &held {
        let after = reclaimed
            .get(t)
            .unwrap_or_else(|| panic!("trial {t} was not claimed again"));
        assert!(
            *after <= bound,
            "trial {t} claimed again {after:?} after the kill (bound {bound:?})"
        );
    }
    assert!(ran_on.len() >= 3, "trials ran on {ran_on:?}");
    eprintln!(
        "held by {victim} at the kill: {held:?}; claimed again after {reclaimed:?}; trials ran on {ran_on:?}"
    );
    // Exactly one policy set per trial: three learners per trial, ten trials.
    let policies: Vec<PolicyInfo> = get(&format!("{}/api/policies", c.nodes[0].base)).await;
    let mine: Vec<&PolicyInfo> = policies
        .iter()
        .filter(|p| p.job.as_deref() == Some(job.id.as_str()))
        .collect();
    assert_eq!(mine.len(), 30);
    let mut per_trial: HashMap<usize, usize> = HashMap::new();
    for p in &mine {
        *per_trial.entry(p.trial.unwrap()).or_default() += 1;
    }
    assert_eq!(per_trial.len(), 10);
    assert!(per_trial.values().all(|&n| n == 3), "{per_trial:?}");
    // The same seed gives the same numbers whichever node ran which trial: the same job on one
    // node alone (below) gives the same per-trial finals.
    let finals = final_job.summary.as_ref().unwrap().trial_finals.clone();

    // The dead node's sessions go on on the survivors, from their last checkpoints: each is
    // listed on a live node, not lost (the lease of 2 s, a checkpoint of 1 s and the adoption's
    // beat have long passed while the job ran), and its socket opens there.
    assert!(!victim_sessions.is_empty(), "{victim} owned no session");
    let listed: Vec<SessionInfo> = get(&format!("{}/api/sessions", c.nodes[0].base)).await;
    for id in &victim_sessions {
        let l = listed
            .iter()
            .find(|l| &l.id == id)
            .unwrap_or_else(|| panic!("{id} vanished"));
        assert_ne!(l.status, SessionStatus::Lost, "{id}");
        assert_ne!(l.node, victim, "{id} went on on a survivor");
        let mut ws = tokio_tungstenite::connect_async(&l.ws_url)
            .await
            .unwrap_or_else(|e| panic!("{id} at {}: {e}", l.ws_url))
            .0;
        let welcome = ws.next().await.unwrap().unwrap();
        assert!(
            welcome.to_text().unwrap().contains("\"welcome\""),
            "{welcome:?}"
        );
    }
    // The metrics of a node that claimed, ticked and checkpointed.
    let text = reqwest::get(format!("{}/metrics", c.nodes[0].base))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    for name in [
        "territory_claims_total",
        "territory_ticks_total",
        "territory_sessions",
        "territory_jobs{status=\"succeeded\"}",
        "territory_trials{status=\"succeeded\"}",
        "territory_store_seconds_bucket{op=\"claim\"",
        "territory_store_seconds_bucket{op=\"checkpoints\"",
    ] {
        assert!(text.contains(name), "/metrics lacks {name}:\n{text}");
    }
    let nodes: Vec<proto::api::NodeInfo> = get(&format!("{}/api/nodes", c.nodes[0].base)).await;
    let n2 = nodes.iter().find(|n| n.name == victim).unwrap();
    assert!(!n2.alive);
    assert!(nodes.iter().filter(|n| n.alive).count() >= 2);

    // Trials of the same seed again, on node1 alone with the others stopped: each trial's
    // stream depends on the seed and its index only, so the numbers are the same.
    for n in c.nodes.iter_mut().filter(|n| n.name != "node1") {
        let _ = n.child.kill();
        let _ = n.child.wait();
    }
    let again: JobInfo = territory_tests::post_ok(
        &c.node("node1").base,
        "/api/jobs",
        json!({"scenario": "paper-two-guards", "trials": 3, "epochs": 150, "seed": 11}),
    )
    .await;
    let done = territory_tests::wait_for_job(&c.node("node1").base, &again.id, 60, |j| {
        j.status == JobStatus::Succeeded
    })
    .await;
    assert_eq!(
        done.summary.unwrap().trial_finals,
        finals[..3],
        "same seed, same numbers"
    );
}

/// A reqwest client whose connections come from the loopback address `from`.
fn client_from(from: &str) -> reqwest::Client {
    reqwest::Client::builder()
        .local_address(from.parse::<std::net::IpAddr>().unwrap())
        .build()
        .unwrap()
}

/// Opens `ws_url` (`ws://host:port/...`) from the loopback address `from`; the HTTP status of
/// the upgrade's answer (101 when admitted), and the socket while it is open.
async fn ws_from(
    from: &str,
    ws_url: &str,
) -> (
    u16,
    Option<tokio_tungstenite::WebSocketStream<tokio::net::TcpStream>>,
) {
    let authority = ws_url["ws://".len()..].split('/').next().unwrap();
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket.bind(format!("{from}:0").parse().unwrap()).unwrap();
    let tcp = socket.connect(authority.parse().unwrap()).await.unwrap();
    match tokio_tungstenite::client_async(ws_url, tcp).await {
        Ok((ws, r)) => (r.status().as_u16(), Some(ws)),
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => (r.status().as_u16(), None),
        Err(e) => panic!("{e}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn behind_the_proxy_each_client_has_its_own_budgets() {
    let _one = ONE_CLUSTER.lock().await;
    // One node (the proxy's three server lines all name it), so that every session of a
    // client counts on the one node: two sessions and one WebSocket per client.
    let mut c = Cluster::start(
        1,
        &[
            "--max-sessions-per-address",
            "2",
            "--max-connections-per-address",
            "1",
        ],
    )
    .await;
    c.start_proxy().await;
    let proxy = c.proxy_url.clone();
    let session = json!({"scenario": "paper-two-guards", "slots": [{"kind": "apollonius"}, {"kind": "apollonius"}, {"kind": "human"}]});
    let create = |from: &'static str| {
        let (url, body) = (format!("{proxy}/api/sessions"), session.clone());
        async move {
            let r = client_from(from)
                .post(url)
                .json(&body)
                .send()
                .await
                .unwrap();
            let status = r.status().as_u16();
            (status, r.json::<serde_json::Value>().await.unwrap())
        }
    };
    // Client A, on 127.0.0.2, fills its cap of sessions and is refused the next one...
    let (status, a1) = create("127.0.0.2").await;
    assert_eq!(status, 201, "{a1}");
    assert_eq!(create("127.0.0.2").await.0, 201);
    let (status, refused) = create("127.0.0.2").await;
    assert_eq!(
        (status, refused["code"].as_str()),
        (429, Some("too_many_sessions_from_address")),
        "{refused}"
    );
    // ... and client B, on 127.0.0.3, through the same proxy, still gets its first.
    let (status, b1) = create("127.0.0.3").await;
    assert_eq!(status, 201, "{b1}");

    // The same for WebSockets: A holds its one, a second is refused, B's first is admitted.
    let a_ws = a1["ws_url"].as_str().unwrap();
    let (status, _a_open) = ws_from("127.0.0.2", a_ws).await;
    assert_eq!(status, 101);
    assert_eq!(ws_from("127.0.0.2", a_ws).await.0, 429);
    let (status, _b_open) = ws_from("127.0.0.3", a_ws).await;
    assert_eq!(status, 101);

    // Straight to the node from the proxy's own address without a header: closed unanswered.
    let direct = format!("http://{}/health", c.nodes[0].addr);
    assert!(reqwest::get(&direct).await.is_err(), "{direct} answered");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn workers_train_for_the_nodes_and_the_first_start_guards_are_trained_once() {
    let data = tempfile::tempdir().unwrap();
    let database =
        territory_tests::pg_database(&format!("workers:{}", data.path().display())).await;
    // Two nodes that run no trials, both asked to train the default guards on a first start
    // (instead of serving the shipped ladder), and one worker that runs them all.
    let mut procs = vec![];
    let mut bases = vec![];
    for name in ["api1", "api2"] {
        let mut cmd = Command::new(territory_tests::territory_bin());
        cmd.args([
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--rest-rate",
            "0",
            "--job-threads",
            "0",
            "--train-default-guards",
        ])
        .args([
            "--database",
            &database,
            "--node",
            name,
            "--claim-poll-ms",
            "100",
        ])
        .arg("--data")
        .arg(data.path().join(name))
        .env("RUST_LOG", "warn");
        let (child, base) = territory_tests::spawn_serving(cmd);
        procs.push(child);
        bases.push(base);
    }
    let mut cmd = Command::new(territory_tests::territory_bin());
    cmd.args([
        "worker",
        "--database",
        &database,
        "--node",
        "w1",
        "--threads",
        "2",
    ])
    .args(["--bind", "127.0.0.1:0", "--claim-poll-ms", "100"])
    .env("RUST_LOG", "warn")
    .stdout(std::process::Stdio::piped())
    .stderr(std::process::Stdio::null());
    let mut worker = cmd.spawn().unwrap();
    let line = {
        use std::io::BufRead;
        let mut line = String::new();
        std::io::BufReader::new(worker.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        line
    };
    let worker_base = line.trim().rsplit_once(' ').unwrap().1.to_owned();
    procs.push(worker);
    struct Kill(Vec<Child>);
    impl Drop for Kill {
        fn drop(&mut self) {
            for c in &mut self.0 {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
    let _procs = Kill(procs);
    let health: serde_json::Value = get(&format!("{worker_base}/health")).await;
    assert_eq!(
        (health["kind"].as_str(), health["node"].as_str()),
        (Some("worker"), Some("w1"))
    );
    // The default guards appear on both nodes, trained by one job.
    let deadline = Instant::now() + Duration::from_secs(90);
    loop {
        let d: proto::api::DefaultGuards = get(&format!("{}/api/policies/default", bases[1])).await;
        if d.policies.len() == 2 {
            break;
        }
        assert!(Instant::now() < deadline, "no default guards after 90 s");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let jobs: Vec<JobInfo> = get(&format!("{}/api/jobs", bases[0])).await;
    assert_eq!(jobs.len(), 1, "one bootstrap job for the cluster: {jobs:?}");
    assert!(
        jobs[0]
            .trial_states
            .iter()
            .all(|t| t.node.as_deref() == Some("w1")),
        "{:?}",
        jobs[0].trial_states
    );
    let nodes: Vec<proto::api::NodeInfo> = get(&format!("{}/api/nodes", bases[0])).await;
    let kinds: Vec<(&str, &str)> = nodes
        .iter()
        .map(|n| (n.name.as_str(), n.kind.as_str()))
        .collect();
    assert_eq!(
        kinds,
        [("api1", "node"), ("api2", "node"), ("w1", "worker")]
    );
    assert!(nodes.iter().all(|n| n.alive));
    let text = reqwest::get(format!("{worker_base}/metrics"))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(text.contains("territory_claims_total"), "{text}");
}

/// The paper's scenario with a capture radius too small for guards running straight at the
/// invader to catch it: a bot circling far from the territory keeps the game going as long as
/// the test needs, then ends it by heading in.
fn endless_game() -> serde_json::Value {
    let mut spec = territory::game::builtin("paper-two-guards").unwrap();
    spec.capture_radius = 0.05;
    json!({"scenario": spec, "countdown": 0,
           "slots": [{"kind": "straight"}, {"kind": "straight"}, {"kind": "human"}]})
}

/// Circles (10, 20) at radius 6, far from the territory at (22, 8).
fn circling(me: &proto::ws::PlayerState) -> f64 {
    let (dx, dy) = (me.x - 10.0, me.y - 20.0);
    let r = dx.hypot(dy).max(1e-9);
    // Along the circle, and back toward it in proportion to the distance off it.
    let tangent = dy.atan2(dx) + std::f64::consts::FRAC_PI_2;
    tangent + ((r - 6.0) / 3.0).clamp(-1.0, 1.0)
}

/// Where session `id` lives now, asked of `base`, once it is on a node other than `not` (and
/// not lost).
async fn where_now(base: &str, id: &str, not: &str, within: Duration) -> SessionInfo {
    let deadline = Instant::now() + within;
    loop {
        if let Ok(r) = reqwest::get(format!("{base}/api/sessions/{id}")).await
            && r.status() == 200
        {
            let i: SessionInfo = r.json().await.unwrap();
            if i.node != not && i.status != SessionStatus::Lost {
                return i;
            }
        }
        assert!(Instant::now() < deadline, "{id} did not leave {not}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_game_outlives_a_stopped_node_and_then_a_killed_one() {
    use territory_tests::bot::{consecutive, join, play, signal, to_territory};
    let _one = ONE_CLUSTER.lock().await;
    let mut c = Cluster::start(3, &["--checkpoint-secs", "0.5", "--drain-secs", "1"]).await;
    c.start_proxy().await;
    let proxy = c.proxy_url.clone();
    let created: SessionCreated =
        territory_tests::post_ok(&proxy, "/api/sessions", endless_game()).await;
    let id = created.session.id.clone();
    let slot = created.tokens[0].slot;
    let (mut ws, _) = join(
        &created.ws_url,
        &created.tokens[0].token,
        Duration::from_secs(5),
    )
    .await;
    let before = play(&mut ws, slot, circling, |s| s.ticks.len() >= 100).await;

    // SIGTERM of its node, through the proxy: the bot is told `moved` (to another node, through
    // the proxy) and closed with 1012; there the game goes on from the same tick.
    let first = created.session.node.clone();
    signal(c.node(&first).child.id(), "-TERM");
    let stopping = play(&mut ws, slot, circling, |_| false).await;
    assert_eq!(stopping.close, Some(1012), "{stopping:?}");
    let (ws_url, token) = stopping.moved.clone().expect("told moved");
    assert!(
        ws_url.starts_with(&proxy.replacen("http", "ws", 1)),
        "{ws_url}"
    );
    assert!(
        !ws_url.contains(&format!("/n/{first}/")),
        "{ws_url} is elsewhere"
    );
    let mut ticks = before.ticks.clone();
    ticks.extend(&stopping.ticks);
    assert!(consecutive(&ticks), "no gap before the hand-off");
    let last = *ticks.last().unwrap();
    let (mut ws, token) = join(&ws_url, &token.unwrap(), Duration::from_secs(10)).await;
    let on = play(&mut ws, slot, circling, |s| s.ticks.len() >= 150).await;
    let resumed = on.resumed.expect("told resumed");
    assert_eq!((resumed.tick, resumed.rewound), (last, false));
    assert_eq!(on.ticks[0], last);
    assert!(
        consecutive(&on.ticks),
        "no tick skipped or repeated across the hand-off"
    );
    let second = where_now(&proxy, &id, &first, Duration::from_secs(5))
        .await
        .node;

    // kill -9 of the node it went on on: a survivor adopts its last checkpoint once the lease
    // (2 s) ran out, within the lease, a checkpoint and a second.
    signal(c.node(&second).child.id(), "-KILL");
    let killed = Instant::now();
    let before_kill = *on.ticks.last().unwrap();
    let third = where_now(&proxy, &id, &second, Duration::from_secs(10)).await;
    assert_ne!(third.node, first);
    let (mut ws, _) = join(&third.ws_url, &token, Duration::from_secs(5)).await;
    let after = play(&mut ws, slot, circling, |s| s.ticks.len() >= 20).await;
    let resumed_after = killed.elapsed();
    let resumed = after.resumed.expect("told resumed");
    assert!(resumed.rewound);
    assert!(
        resumed.tick <= before_kill && before_kill - resumed.tick <= 50 + 2,
        "resumed at {} after {before_kill}",
        resumed.tick
    );
    let bound = Duration::from_secs_f64(2.0 + 0.5 + 1.0);
    eprintln!(
        "handed over at tick {last}; killed at {before_kill}, resumed at {} on {} after {resumed_after:?}",
        resumed.tick, third.node
    );
    assert!(
        resumed_after <= bound,
        "resumed {resumed_after:?} after the kill (bound {bound:?})"
    );

    // The bot heads in: the game ends there and is stored once, whole, the rewind marked.
    let end = play(&mut ws, slot, to_territory, |_| false).await;
    let ended = end.ended.expect("the game ends");
    let games: Vec<proto::api::GameInfo> = get(&format!("{proxy}/api/games")).await;
    let mine: Vec<_> = games.iter().filter(|g| g.session == id).collect();
    assert_eq!(mine.len(), 1, "{mine:?}");
    assert_eq!(Some(mine[0].id.clone()), ended.game);
    let record: proto::api::GameRecord = get(&format!("{proxy}/api/games/{}", mine[0].id)).await;
    assert_eq!(record.trajectory.rewinds, vec![resumed.tick]);
    assert_eq!(record.trajectory.frames.len() as u64, record.info.steps + 1);
}
