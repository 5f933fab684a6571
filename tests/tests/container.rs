//! The image as an operator runs it, built and run by Debian's podman (docs/operations.md,
//! "The image"). The Dockerfile's build stage needs the `rust` image, which cannot be had here:
//! the test replaces that stage with the release binary tests/run built, stripped as the stage
//! strips it, and takes the runtime stage from the Dockerfile itself. The runtime stage's base
//! comes from `tests/infra/container-base` (mmdebstrap, from Debian's packages).
//!
//! One container serves on 127.0.0.1 with a named volume: /health, its uid, its HEALTHCHECK, a
//! game played over its WebSocket, a job trained in it, SIGTERM. A second container, run with the
//! Kubernetes node's securityContext (read-only root, tmpfs scratch, no capabilities), finds the
//! first one's data on the volume and writes more. A node and a worker container join the
//! throwaway PostgreSQL and are listed by a node on the host. Every container, volume and image
//! made here is removed when the test ends, however it ends.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use proto::api::{GameRecord, JobInfo, JobStatus, NodeInfo, PolicyInfo, SessionCreated};
use proto::ws::ServerMessage;
use serde_json::json;
use tokio_tungstenite::tungstenite::Message;
use yaml_rust2::YamlLoader;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// `podman` with the engine settings tests/run uses (`CONTAINERS_CONF`, by default
/// tests/infra/containers.conf).
fn podman(args: &[&str]) -> Output {
    let conf = std::env::var_os("CONTAINERS_CONF")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(ROOT).join("tests/infra/containers.conf"));
    Command::new("podman")
        .env("CONTAINERS_CONF", conf)
        .args(args)
        .output()
        .unwrap_or_else(|e| {
            panic!("podman cannot run ({e}): run tests/infra/container-base, which installs it")
        })
}

/// `podman args`, which must succeed; its stdout, trimmed.
fn podman_ok(args: &[&str]) -> String {
    let out = podman(args);
    assert!(
        out.status.success(),
        "podman {} failed ({}): {}",
        args.join(" "),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).trim().to_owned()
}

/// What this test made in podman's store, removed when it is dropped (a failed assertion
/// included): containers first, then the volume and the image they used.
struct Made {
    prefix: String,
    containers: Vec<String>,
    image: String,
    host_node: Option<std::process::Child>,
}

impl Made {
    fn new() -> Self {
        let unique = format!(
            "{}-{}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_millis()
        );
        Self {
            prefix: format!("territory-test-{unique}"),
            containers: Vec::new(),
            image: format!("localhost/territory-test:{unique}"),
            host_node: None,
        }
    }

    fn volume(&self) -> String {
        self.prefix.clone()
    }

    /// The name of container `what`, recorded for removal.
    fn container(&mut self, what: &str) -> String {
        let name = format!("{}-{what}", self.prefix);
        self.containers.push(name.clone());
        name
    }
}

impl Drop for Made {
    fn drop(&mut self) {
        if let Some(mut c) = self.host_node.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
        for c in &self.containers {
            if std::thread::panicking() {
                // What the container said, for the failure's report.
                let logs = podman(&["logs", "--tail", "30", c]);
                eprintln!(
                    "--- {c}\n{}{}",
                    String::from_utf8_lossy(&logs.stdout),
                    String::from_utf8_lossy(&logs.stderr)
                );
            }
            let _ = podman(&["rm", "--force", "--time", "0", c]);
        }
        let _ = podman(&["volume", "rm", "--force", &self.volume()]);
        let _ = podman(&["rmi", "--force", &self.image]);
    }
}

/// The Containerfile the test builds: the Dockerfile's runtime stage, verbatim, after a build
/// stage that holds the binary at the path the runtime stage copies it from.
fn containerfile() -> String {
    let dockerfile = std::fs::read_to_string(Path::new(ROOT).join("Dockerfile")).unwrap();
    let lines: Vec<&str> = dockerfile.lines().collect();
    let from = |l: &&str| l.trim_start().to_ascii_uppercase().starts_with("FROM ");
    let runtime = lines.iter().rposition(&from).expect("a FROM");
    let build = lines[..runtime]
        .iter()
        .rev()
        .find(|l| from(l))
        .expect("a build stage before the runtime stage");
    assert!(
        build.to_ascii_lowercase().ends_with(" as build"),
        "the Dockerfile's build stage is no longer `AS build`: {build}"
    );
    let stage = lines[runtime..].join("\n");
    let binary = "/src/target/release/territory";
    assert!(
        stage.contains(&format!("COPY --from=build {binary} ")),
        "the runtime stage no longer copies {binary} from the build stage: update this test"
    );
    format!(
        "# The Dockerfile's build stage, replaced by the release binary tests/run built.\n\
         FROM scratch AS build\nCOPY territory {binary}\n\n{stage}\n"
    )
}

/// Builds the image from [`containerfile`] in a context of the stripped binary and `web/`.
fn build_image(tag: &str) {
    let ctx = tempfile::tempdir().unwrap();
    let bin = territory_tests::territory_bin();
    let strip = Command::new("strip")
        .arg("-o")
        .arg(ctx.path().join("territory"))
        .arg(&bin)
        .status()
        .expect("strip (binutils) runs");
    assert!(strip.success(), "strip {}", bin.display());
    let cp = Command::new("cp")
        .arg("-r")
        .arg(Path::new(ROOT).join("web"))
        .arg(ctx.path().join("web"))
        .status()
        .unwrap();
    assert!(cp.success());
    let file = ctx.path().join("Containerfile");
    std::fs::write(&file, containerfile()).unwrap();
    let base = podman(&["image", "exists", "docker.io/library/debian:bookworm-slim"]);
    assert!(
        base.status.success(),
        "the runtime stage's base debian:bookworm-slim is not in podman's store: run \
         tests/infra/container-base (tests/run does)"
    );
    // The docker format keeps HEALTHCHECK (the OCI format drops it); nothing is pulled; no
    // layers are kept, so the build stage leaves no image behind.
    podman_ok(&[
        "build",
        "--quiet",
        "--layers=false",
        "--format",
        "docker",
        "--pull=never",
        "--tag",
        tag,
        "--file",
        file.to_str().unwrap(),
        ctx.path().to_str().unwrap(),
    ]);
}

/// What the Kubernetes manifest `file` runs in its first container: the pod's and the
/// container's securityContext as `podman run` options (user, read-only root, capabilities,
/// privilege escalation), its emptyDir mounts as tmpfs (emptyDirs are mode 0777) except those
/// in `keep`, and its args. Asserts the manifest runs as a non-root user.
fn k8s_run_options(file: &str, keep: &[&str]) -> (Vec<String>, Vec<String>) {
    let text = std::fs::read_to_string(Path::new(ROOT).join("deploy/k8s").join(file)).unwrap();
    let docs = YamlLoader::load_from_str(&text).unwrap();
    let pod = docs
        .iter()
        .map(|d| &d["spec"]["template"]["spec"])
        .find(|s| !s.is_badvalue())
        .unwrap_or_else(|| panic!("{file} has a pod template"));
    let c = &pod["containers"][0];
    let (psc, csc) = (&pod["securityContext"], &c["securityContext"]);
    assert_eq!(psc["runAsNonRoot"].as_bool(), Some(true), "{file}");
    let uid = psc["runAsUser"].as_i64().expect("runAsUser");
    let gid = psc["runAsGroup"].as_i64().unwrap_or(uid);
    let mut opts = vec!["--user".to_owned(), format!("{uid}:{gid}")];
    if csc["readOnlyRootFilesystem"].as_bool() == Some(true) {
        opts.push("--read-only".into());
    }
    if csc["allowPrivilegeEscalation"].as_bool() == Some(false) {
        opts.extend(["--security-opt".into(), "no-new-privileges".into()]);
    }
    for cap in csc["capabilities"]["drop"].as_vec().into_iter().flatten() {
        opts.extend(["--cap-drop".into(), cap.as_str().unwrap().to_owned()]);
    }
    let empty_dirs: Vec<&str> = pod["volumes"]
        .as_vec()
        .into_iter()
        .flatten()
        .filter(|v| !v["emptyDir"].is_badvalue())
        .filter_map(|v| v["name"].as_str())
        .collect();
    for m in c["volumeMounts"].as_vec().into_iter().flatten() {
        let path = m["mountPath"].as_str().unwrap();
        if empty_dirs.contains(&m["name"].as_str().unwrap()) && !keep.contains(&path) {
            opts.extend(["--tmpfs".into(), format!("{path}:rw,mode=0777")]);
        }
    }
    let args = c["args"]
        .as_vec()
        .into_iter()
        .flatten()
        .map(|a| a.as_str().unwrap().to_owned())
        .collect();
    (opts, args)
}

/// `podman run --detach` of the image with `opts` before it and `args` after it.
fn run(made: &Made, name: &str, opts: &[String], args: &[&str]) {
    let mut all: Vec<&str> = vec!["run", "--detach", "--name", name];
    all.extend(opts.iter().map(String::as_str));
    all.push(&made.image);
    all.extend(args);
    podman_ok(&all);
}

/// The address podman published the container's port 8080 at, as a base URL.
fn published(name: &str) -> String {
    let port = podman_ok(&["port", name, "8080/tcp"]);
    format!("http://{}", port.lines().next().unwrap())
}

/// Waits for `GET {base}/health` to answer 200, up to 20 s; the time it took.
async fn healthy(base: &str, since: Instant) -> Duration {
    let http = reqwest::Client::new();
    loop {
        if let Ok(r) = http.get(format!("{base}/health")).send().await
            && r.status() == 200
        {
            return since.elapsed();
        }
        assert!(
            since.elapsed() < Duration::from_secs(20),
            "{base}/health did not answer in 20 s"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

async fn get<T: serde::de::DeserializeOwned>(base: &str, path: &str) -> T {
    let r = reqwest::get(format!("{base}{path}")).await.unwrap();
    assert!(r.status().is_success(), "GET {base}{path}: {}", r.status());
    r.json().await.unwrap()
}

async fn connect(url: &str) -> Ws {
    tokio_tungstenite::connect_async(url)
        .await
        .expect("the WebSocket connects")
        .0
}

/// The next server message; `None` once the socket closed.
async fn next(ws: &mut Ws) -> Option<ServerMessage> {
    loop {
        match tokio::time::timeout(Duration::from_secs(30), ws.next())
            .await
            .expect("a message within 30 s")?
        {
            Ok(Message::Text(t)) => return Some(serde_json::from_str(t.as_str()).unwrap()),
            Ok(Message::Close(_)) | Err(_) => return None,
            Ok(_) => continue,
        }
    }
}

/// A bot plays the invader straight at the territory against Apollonius guards, over the
/// container's WebSocket; the stored game's id and the payoff.
async fn play_straight_in(base: &str) -> (String, f64) {
    let created: SessionCreated = territory_tests::post_ok(
        base,
        "/api/sessions",
        json!({"scenario": "paper-two-guards", "countdown": 0,
               "slots": [{"kind": "apollonius"}, {"kind": "apollonius"}, {"kind": "human"}]}),
    )
    .await;
    let token = &created.tokens[0];
    let ws_base = base.replacen("http", "ws", 1);
    let mut ws = connect(&format!(
        "{ws_base}{}?token={}",
        created.ws_path, token.token
    ))
    .await;
    let ended = loop {
        match next(&mut ws).await.expect("the game runs to its end") {
            ServerMessage::State(st) => {
                let me = st.players[token.slot];
                let heading = (8.0 - me.y).atan2(22.0 - me.x);
                let input = json!({"type": "input", "heading": heading}).to_string();
                ws.send(Message::Text(input.into())).await.unwrap();
            }
            ServerMessage::Ended(e) => break e,
            _ => {}
        }
    };
    // As in the in-process test (tests/server.rs): straight at the territory against optimal
    // guards is captured at 5.674; the bot steers from states up to a tick old, so allow 0.3.
    assert_eq!(ended.outcome, proto::Outcome::Captured, "{ended:?}");
    assert!((ended.payoff - 5.674).abs() < 0.3, "{ended:?}");
    (ended.game.expect("the game is stored"), ended.payoff)
}

/// The close code the server sends on `ws`, within 15 s.
async fn close_code(ws: &mut Ws) -> Option<u16> {
    loop {
        match tokio::time::timeout(Duration::from_secs(15), ws.next())
            .await
            .ok()?
        {
            Some(Ok(Message::Close(Some(f)))) => return Some(u16::from(f.code)),
            Some(Ok(Message::Close(None))) | None | Some(Err(_)) => return None,
            Some(Ok(_)) => continue,
        }
    }
}

async fn train(base: &str, epochs: usize) -> JobInfo {
    let job: JobInfo = territory_tests::post_ok(
        base,
        "/api/jobs",
        json!({"scenario": "paper-two-guards", "trials": 1, "epochs": epochs, "seed": 1}),
    )
    .await;
    job
}

async fn succeeded(base: &str, job: &JobInfo) -> JobInfo {
    territory_tests::wait_for_job(base, &job.id, 120, |j| j.status == JobStatus::Succeeded).await
}

/// The policies a job stored: one per player of its one trial.
async fn policies_of(base: &str, job: &JobInfo) -> Vec<PolicyInfo> {
    let all: Vec<PolicyInfo> = get(base, "/api/policies").await;
    all.into_iter()
        .filter(|p| p.job.as_deref() == Some(job.id.as_str()))
        .collect()
}

/// The line `podman logs` shows that starts with `prefix`, within 20 s.
fn log_line(name: &str, prefix: &str) -> String {
    let start = Instant::now();
    loop {
        let out = podman(&["logs", name]);
        let text = String::from_utf8_lossy(&out.stdout);
        if let Some(l) = text.lines().find(|l| l.starts_with(prefix)) {
            return l.to_owned();
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "{name} printed no line `{prefix}…` in 20 s"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_image_serves_plays_trains_stops_cleanly_keeps_its_data_and_joins_a_cluster() {
    let mut made = Made::new();
    let t = Instant::now();
    build_image(&made.image);
    let size = |image: &str| -> f64 {
        podman_ok(&["image", "inspect", "--format", "{{.Size}}", image])
            .parse::<f64>()
            .unwrap()
            / 1e6
    };
    let added = size(&made.image) - size("docker.io/library/debian:bookworm-slim");
    eprintln!(
        "image built in {:.1?}; it adds {added:.1} MB to its base",
        t.elapsed()
    );
    let user = podman_ok(&[
        "image",
        "inspect",
        "--format",
        "{{.Config.User}}",
        &made.image,
    ]);
    assert_eq!(user, "10001:10001");

    // One container as `docker run -p 8080:8080 -v territory-data:/data territory` runs it, on
    // loopback and a port podman picks; no default guards to train, so the job below runs at
    // once.
    let a = made.container("a");
    let volume = made.volume();
    let start = Instant::now();
    run(
        &made,
        &a,
        &[
            "--publish".into(),
            "127.0.0.1::8080".into(),
            "--volume".into(),
            format!("{volume}:/data"),
        ],
        // A drain shorter than podman stop's 10 s: the game watched below is still on when it
        // ends, and is handed over.
        &["serve", "--no-bootstrap", "--drain-secs", "2"],
    );
    let base = published(&a);
    let up = healthy(&base, start).await;
    eprintln!("/health answered {up:.2?} after podman run");
    // The process is the image's unprivileged user, not root.
    let status = podman_ok(&["exec", &a, "cat", "/proc/1/status"]);
    for field in ["Uid:", "Gid:"] {
        let line = status.lines().find(|l| l.starts_with(field)).unwrap();
        let ids: Vec<&str> = line.split_whitespace().skip(1).collect();
        assert_eq!(ids, ["10001"; 4], "{line}");
    }
    // The image's HEALTHCHECK (`territory healthcheck`) passes.
    podman_ok(&["healthcheck", "run", &a]);
    assert_eq!(
        podman_ok(&["inspect", "--format", "{{.State.Health.Status}}", &a]),
        "healthy"
    );

    // A job trains while a bot plays a game over the container's WebSocket.
    let job = train(&base, 20).await;
    let (game, payoff) = play_straight_in(&base).await;
    let job = succeeded(&base, &job).await;
    let policies = policies_of(&base, &job).await;
    assert_eq!(policies.len(), 3, "a policy per player: {policies:?}");

    // SIGTERM (podman stop) drains for 2 s, hands the game in progress over (the client is
    // told `moved` and closed with 1012) and exits 0, well before podman's 10 s would turn it
    // into SIGKILL.
    let watched: SessionCreated = territory_tests::post_ok(
        &base,
        "/api/sessions",
        json!({"scenario": "paper-two-guards",
               "slots": [{"kind": "apollonius"}, {"kind": "apollonius"}, {"kind": "straight"}]}),
    )
    .await;
    let mut ws = connect(&format!(
        "{}{}",
        base.replacen("http", "ws", 1),
        watched.ws_path
    ))
    .await;
    assert!(matches!(
        next(&mut ws).await,
        Some(ServerMessage::Welcome(_))
    ));
    let stopping = Instant::now();
    let stop = {
        let a = a.clone();
        tokio::task::spawn_blocking(move || podman_ok(&["stop", "--time", "10", &a]))
    };
    assert_eq!(close_code(&mut ws).await, Some(1012));
    stop.await.unwrap();
    let stopped = stopping.elapsed();
    assert_eq!(
        podman_ok(&["inspect", "--format", "{{.State.ExitCode}}", &a]),
        "0"
    );
    assert!(
        stopped < Duration::from_secs(9),
        "stopped after {stopped:?}"
    );
    eprintln!("podman stop: exit 0 after {stopped:.2?}");

    // A new container on the same volume, as the Kubernetes node runs (read-only root, tmpfs
    // scratch, no capabilities, uid 10001), keeps the first one's job, policies and game.
    let (mut opts, _) = k8s_run_options("node.yaml", &["/data"]);
    assert!(opts.contains(&"--read-only".to_owned()), "{opts:?}");
    opts.extend([
        "--publish".into(),
        "127.0.0.1::8080".into(),
        "--volume".into(),
        format!("{volume}:/data"),
    ]);
    let b = made.container("b");
    let start = Instant::now();
    run(&made, &b, &opts, &["serve", "--no-bootstrap"]);
    let base = published(&b);
    healthy(&base, start).await;
    assert_eq!(
        podman_ok(&["inspect", "--format", "{{.HostConfig.ReadonlyRootfs}}", &b]),
        "true"
    );
    let kept: JobInfo = get(&base, &format!("/api/jobs/{}", job.id)).await;
    assert_eq!(kept.status, JobStatus::Succeeded);
    let mut kept_policies = policies_of(&base, &job).await;
    kept_policies.sort_by(|x, y| x.id.cmp(&y.id));
    let mut policies = policies;
    policies.sort_by(|x, y| x.id.cmp(&y.id));
    assert_eq!(
        kept_policies.iter().map(|p| &p.id).collect::<Vec<_>>(),
        policies.iter().map(|p| &p.id).collect::<Vec<_>>()
    );
    let record: GameRecord = get(&base, &format!("/api/games/{game}")).await;
    assert!((record.info.payoff - payoff).abs() < 1e-9);
    // It writes too: the database is on the volume, nothing else needs the root.
    let more = train(&base, 5).await;
    succeeded(&base, &more).await;
    assert_eq!(policies_of(&base, &more).await.len(), 3);
    podman_ok(&["stop", "--time", "10", &b]);
    assert_eq!(
        podman_ok(&["inspect", "--format", "{{.State.ExitCode}}", &b]),
        "0"
    );

    // A node and a worker container on the throwaway PostgreSQL, as the Kubernetes manifests
    // run them (emptyDir /data as tmpfs), on the host's network to reach it on 127.0.0.1 and
    // each bound to a free port of loopback; a node on the host lists both.
    let database = territory_tests::pg_database(&made.prefix).await;
    let env = |node: &str| {
        [
            "--network",
            "host",
            "--env",
            &format!("TERRITORY_DATABASE={database}"),
            "--env",
            &format!("TERRITORY_NODE={node}"),
            "--env",
            "TERRITORY_BIND=127.0.0.1:0",
        ]
        .map(str::to_owned)
    };
    let (mut opts, args) = k8s_run_options("node.yaml", &[]);
    assert_eq!(args, ["serve"]);
    opts.extend(env("ctr-node"));
    let c = made.container("node");
    run(&made, &c, &opts, &["serve", "--no-bootstrap"]);
    let line = log_line(&c, "territory listening on ");
    let node_url = line
        .trim_start_matches("territory listening on ")
        .to_owned();
    healthy(&node_url, Instant::now()).await;
    let (mut opts, args) = k8s_run_options("worker.yaml", &[]);
    opts.extend(env("ctr-worker"));
    let w = made.container("worker");
    run(
        &made,
        &w,
        &opts,
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
    );
    let line = log_line(&w, "territory worker ctr-worker listening on ");
    let worker_url = line.rsplit(' ').next().unwrap().to_owned();
    healthy(&worker_url, Instant::now()).await;
    let host = tempfile::tempdir().unwrap();
    let cmd = territory_tests::serve_command(
        host.path(),
        &["--node", "host-node", "--database", &database],
    );
    let (child, host_url) = territory_tests::spawn_serving(cmd);
    made.host_node = Some(child);
    let deadline = Instant::now() + Duration::from_secs(20);
    let nodes = loop {
        let nodes: Vec<NodeInfo> = get(&host_url, "/api/nodes").await;
        let alive = |name: &str| nodes.iter().any(|n| n.name == name && n.alive);
        if alive("ctr-node") && alive("ctr-worker") && alive("host-node") {
            break nodes;
        }
        assert!(Instant::now() < deadline, "not all listed alive: {nodes:?}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    let of = |name: &str| nodes.iter().find(|n| n.name == name).unwrap();
    assert_eq!(of("ctr-node").kind.as_str(), "node");
    assert_eq!(of("ctr-node").url.as_deref(), Some(node_url.as_str()));
    assert_eq!(of("ctr-worker").kind.as_str(), "worker");
    for name in [&c, &w] {
        podman_ok(&["stop", "--time", "10", name]);
        assert_eq!(
            podman_ok(&["inspect", "--format", "{{.State.ExitCode}}", name]),
            "0",
            "{name}"
        );
    }

    // Nothing made here is left in podman's store.
    let (containers, image) = (made.containers.clone(), made.image.clone());
    drop(made);
    for c in &containers {
        assert!(!podman(&["container", "exists", c]).status.success(), "{c}");
    }
    assert!(!podman(&["volume", "exists", &volume]).status.success());
    assert!(!podman(&["image", "exists", &image]).status.success());
    let dangling = podman_ok(&["images", "--quiet", "--filter", "dangling=true"]);
    assert!(dangling.is_empty(), "images left dangling: {dangling}");
}
