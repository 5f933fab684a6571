//! Helpers for Territory's end-to-end tests: finding the built `territory` binary and running it
//! as a user would.

pub mod bot;
pub mod rolling;

use std::path::PathBuf;
use std::process::{Command, Output};

/// The `territory` binary: `$TERRITORY_BIN`, else the one built beside this test executable
/// (`target/<profile>/territory`). `tests/run` builds it before running the tests.
pub fn territory_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("TERRITORY_BIN") {
        return PathBuf::from(p);
    }
    // Test executables live in target/<profile>/deps, binaries of this crate in target/<profile>.
    let exe = std::env::current_exe().expect("the test executable has a path");
    let name = format!("territory{}", std::env::consts::EXE_SUFFIX);
    let dir = exe.parent().expect("an executable has a directory");
    let candidates = [Some(dir.join(&name)), dir.parent().map(|p| p.join(&name))];
    let bin = candidates
        .into_iter()
        .flatten()
        .find(|p| p.is_file())
        .unwrap_or_else(|| dir.join(&name));
    assert!(
        bin.exists(),
        "{} is missing: build it first (cargo build --release --locked, as tests/run does) or set TERRITORY_BIN",
        bin.display()
    );
    bin
}

/// The status and error code of a WebSocket upgrade the server refuses; panics if it accepts,
/// or if the refusal has no JSON error body with a message.
pub async fn ws_refusal<R>(request: R) -> (u16, String)
where
    R: tokio_tungstenite::tungstenite::client::IntoClientRequest + Unpin,
{
    let (status, code, _) = ws_refusal_retry(request).await;
    (status, code)
}

/// As [`ws_refusal`], with the refusal's `Retry-After` header.
pub async fn ws_refusal_retry<R>(request: R) -> (u16, String, Option<String>)
where
    R: tokio_tungstenite::tungstenite::client::IntoClientRequest + Unpin,
{
    match tokio_tungstenite::connect_async(request).await {
        Ok(_) => panic!("the upgrade was accepted"),
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
            let body: proto::api::ErrorBody =
                serde_json::from_slice(r.body().as_deref().unwrap_or_default())
                    .expect("a refusal has a JSON error body");
            assert!(!body.message.is_empty());
            let retry = r
                .headers()
                .get("retry-after")
                .and_then(|v| v.to_str().ok())
                .map(str::to_owned);
            (r.status().as_u16(), body.code.to_string(), retry)
        }
        Err(e) => panic!("not an HTTP refusal: {e}"),
    }
}

/// Runs `territory ARGS...` and returns its output.
pub fn territory(args: &[&str]) -> Output {
    Command::new(territory_bin())
        .args(args)
        .output()
        .expect("the territory binary runs")
}

/// Runs `territory ARGS...`, asserts it succeeded, and returns its stdout.
pub fn territory_ok(args: &[&str]) -> String {
    let out = territory(args);
    assert!(
        out.status.success(),
        "territory {args:?} failed ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

/// A server started in this process on `127.0.0.1:0`, as mini-redis's tests do.
pub struct TestServer {
    pub addr: std::net::SocketAddr,
    pub server: territory::serve::Server,
}

impl TestServer {
    /// Starts a server on `data` with the default guards' bootstrap off (tests that need
    /// policies train their own), tuned for tests: sessions idle out after 60 s.
    pub async fn start(data: &std::path::Path) -> Self {
        Self::start_with(data, |_| {}).await
    }

    /// As [`TestServer::start`], after `tune` has adjusted the configuration.
    pub async fn start_with(
        data: &std::path::Path,
        tune: impl FnOnce(&mut territory::serve::ServerConfig),
    ) -> Self {
        let mut cfg = territory::serve::ServerConfig::new(data.to_owned());
        if on_postgres() {
            cfg.database = Some(pg_database(&data.display().to_string()).await);
        }
        cfg.bootstrap = false;
        cfg.jobs.threads = 1;
        cfg.sessions.idle_timeout = std::time::Duration::from_secs(60);
        // Every test client comes from 127.0.0.1, as many clients: the per-address budgets
        // are each tested on their own (tests/budgets.rs, tests/ownership.rs).
        cfg.sessions.max_sessions_per_address = usize::MAX;
        cfg.sessions.memory.per_address = u64::MAX;
        cfg.jobs.queue_per_address = usize::MAX;
        cfg.sessions.machine_steps_per_second = u64::MAX;
        cfg.sessions.machine_steps_per_second_per_address = u64::MAX;
        // Machine sessions at the normal priority: at the lowest, the machine-only games of a
        // test wait for whatever else the machine runs (other tests, a build), and a test that
        // waits for them to end would be at its mercy. tests/heavy.rs runs them as served.
        cfg.sessions.machine_nice = 0;
        cfg.http.max_event_streams_per_address = usize::MAX;
        tune(&mut cfg);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind 127.0.0.1:0");
        let server = territory::serve::Server::start(cfg, listener, std::future::pending())
            .await
            .expect("server starts");
        Self {
            addr: server.addr,
            server,
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    pub fn ws_url(&self, path: &str) -> String {
        format!("ws://{}{path}", self.addr)
    }

    /// Stops the server as SIGTERM would, and waits for it.
    pub async fn stop(self) {
        self.server.stop().await;
    }
}

/// Polls `GET {base}/api/jobs/{id}` until `done` holds for the job, and returns it; panics after
/// `secs` seconds, or when the job reaches a final status that `done` does not accept.
pub async fn wait_for_job(
    base: &str,
    id: &str,
    secs: u64,
    done: impl Fn(&proto::api::JobInfo) -> bool,
) -> proto::api::JobInfo {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(secs);
    let http = reqwest::Client::new();
    loop {
        let j: proto::api::JobInfo = http
            .get(format!("{base}/api/jobs/{id}"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        if done(&j) {
            return j;
        }
        assert!(
            !j.status.is_final(),
            "job {id} ended {:?} ({:?})",
            j.status,
            j.error
        );
        assert!(
            std::time::Instant::now() < deadline,
            "job {id} still {:?} after {secs} s",
            j.status
        );
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
}

impl TestServer {
    /// `POST path` with a JSON body.
    pub async fn post(&self, path: &str, body: serde_json::Value) -> reqwest::Response {
        post_to(&self.url(""), path, body).await
    }
}

/// `POST {base}{path}` with a JSON body.
pub async fn post_to(base: &str, path: &str, body: serde_json::Value) -> reqwest::Response {
    reqwest::Client::new()
        .post(format!("{base}{path}"))
        .json(&body)
        .send()
        .await
        .expect("the server answers")
}

/// A client whose requests come from `ip` (an address of 127.0.0.0/8, all of which are this
/// machine's): another client as the server's per-address budgets see it.
pub fn client_from(ip: [u8; 4]) -> reqwest::Client {
    reqwest::Client::builder()
        .local_address(std::net::IpAddr::from(ip))
        .build()
        .expect("a client bound to a loopback address")
}

/// `GET /api/sessions/{id}` of `s`.
pub async fn session_info(s: &TestServer, id: &str) -> proto::api::SessionInfo {
    reqwest::get(s.url(&format!("/api/sessions/{id}")))
        .await
        .expect("the server answers")
        .json()
        .await
        .expect("a SessionInfo")
}

/// The status, JSON error body and `Retry-After` of an error answer; panics unless the body is
/// JSON.
pub async fn error_of(r: reqwest::Response) -> (u16, proto::api::ErrorBody, Option<String>) {
    let status = r.status().as_u16();
    let retry = r
        .headers()
        .get("retry-after")
        .and_then(|v| v.to_str().ok())
        .map(str::to_owned);
    let ct = r
        .headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_owned();
    assert!(ct.starts_with("application/json"), "an error as {ct}");
    (status, r.json().await.expect("a JSON error"), retry)
}

/// `POST {base}{path}` with a JSON body and `Authorization: Bearer token`.
pub async fn post_as(
    base: &str,
    path: &str,
    body: serde_json::Value,
    token: &str,
) -> reqwest::Response {
    reqwest::Client::new()
        .post(format!("{base}{path}"))
        .bearer_auth(token)
        .json(&body)
        .send()
        .await
        .expect("the server answers")
}

/// `DELETE {base}{path}` with `Authorization: Bearer token`.
pub async fn delete_as(base: &str, path: &str, token: &str) -> reqwest::Response {
    reqwest::Client::new()
        .delete(format!("{base}{path}"))
        .bearer_auth(token)
        .send()
        .await
        .expect("the server answers")
}

impl TestServer {
    /// `POST path` with a JSON body as the holder of `token`.
    pub async fn post_as(
        &self,
        path: &str,
        body: serde_json::Value,
        token: &str,
    ) -> reqwest::Response {
        post_as(&self.url(""), path, body, token).await
    }

    /// `DELETE path` as the holder of `token`.
    pub async fn delete_as(&self, path: &str, token: &str) -> reqwest::Response {
        delete_as(&self.url(""), path, token).await
    }
}

/// `POST {base}{path}` with a JSON body, asserting success, and reads the answer as a `T`.
pub async fn post_ok<T: serde::de::DeserializeOwned>(
    base: &str,
    path: &str,
    body: serde_json::Value,
) -> T {
    let r = post_to(base, path, body).await;
    assert!(r.status().is_success(), "POST {path}: {}", r.status());
    r.json().await.expect("a JSON answer")
}

/// `territory serve` as the tests run it in a process of its own: on a free port of loopback,
/// without the default guards, logging warnings only, its data under `data`; `extra` adds or
/// overrides flags. Start it with [`spawn_serving`].
pub fn serve_command(data: &std::path::Path, extra: &[&str]) -> Command {
    let mut cmd = Command::new(territory_bin());
    cmd.args(["serve", "--bind", "127.0.0.1:0", "--no-bootstrap"])
        .args(extra)
        .arg("--data")
        .arg(data)
        .env("RUST_LOG", "warn");
    cmd
}

/// Spawns a `territory` command that serves (stdout piped) and waits for its ready line; returns
/// the child and the base URL it printed.
pub fn spawn_serving(mut cmd: Command) -> (std::process::Child, String) {
    use std::io::{BufRead, BufReader};
    // TERRITORY_TEST_LOGS=1 shows the servers' logs (with RUST_LOG), for a test being debugged.
    let logs = if std::env::var_os("TERRITORY_TEST_LOGS").is_some() {
        std::process::Stdio::inherit()
    } else {
        std::process::Stdio::null()
    };
    let mut child = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(logs)
        .spawn()
        .expect("territory starts");
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("piped stdout"))
        .read_line(&mut line)
        .expect("a ready line");
    let base = line
        .trim()
        .strip_prefix("territory listening on ")
        .expect("the ready line")
        .to_owned();
    (child, base)
}

/// The test PostgreSQL's URL (`TERRITORY_TEST_DATABASE`, which `tests/run` sets to a throwaway
/// server it starts, or to one of the developer's). A test that needs PostgreSQL fails without
/// it: none is skipped.
pub fn test_database_url() -> String {
    std::env::var("TERRITORY_TEST_DATABASE").unwrap_or_else(|_| {
        panic!(
            "TERRITORY_TEST_DATABASE is not set: run tests/run (it starts a throwaway PostgreSQL), \
             or start one with `tests/infra/pg-start STATE` and export its URL"
        )
    })
}

/// Whether the REST and WebSocket tests run on PostgreSQL (`TERRITORY_TEST_ENGINE=postgres`)
/// instead of SQLite.
pub fn on_postgres() -> bool {
    std::env::var("TERRITORY_TEST_ENGINE").is_ok_and(|e| e == "postgres")
}

/// A database of its own for `key` (a test's data directory, say) on the test PostgreSQL,
/// created on first use: the same key finds the same database again, as a data directory does.
pub async fn pg_database(key: &str) -> String {
    use std::hash::{Hash, Hasher};
    let admin = test_database_url();
    let mut h = std::collections::hash_map::DefaultHasher::new();
    key.hash(&mut h);
    let name = format!("t_{:016x}", h.finish());
    let (client, conn) = tokio_postgres::connect(&admin, tokio_postgres::NoTls)
        .await
        .unwrap_or_else(|e| panic!("cannot reach the test PostgreSQL at {admin}: {e}"));
    let task = tokio::spawn(conn);
    let exists = client
        .query_opt("SELECT 1 FROM pg_database WHERE datname = $1", &[&name])
        .await
        .expect("querying pg_database")
        .is_some();
    if !exists {
        // Two tests racing for one key: the loser's "already exists" is fine.
        let _ = client
            .batch_execute(&format!("CREATE DATABASE {name}"))
            .await;
    }
    drop(client);
    let _ = task.await;
    let (base, _) = admin.rsplit_once('/').expect("a URL with a database name");
    format!("{base}/{name}")
}

/// Trains a short `paper-two-guards` job (seed 4) on `s` to success and returns the policies it
/// stored, one per (trial, slot): `of(trial, slot)` picks one.
pub async fn trained_policies(
    s: &TestServer,
    trials: usize,
    epochs: usize,
) -> impl Fn(usize, usize) -> proto::api::PolicyInfo {
    let base = s.url("");
    let job: proto::api::JobInfo = post_ok(
        &base,
        "/api/jobs",
        serde_json::json!({"scenario": "paper-two-guards", "trials": trials, "epochs": epochs, "seed": 4}),
    )
    .await;
    let done = wait_for_job(&base, &job.id, 60, |j| j.status.is_final()).await;
    assert_eq!(done.status, proto::api::JobStatus::Succeeded);
    let policies: Vec<proto::api::PolicyInfo> = reqwest::get(s.url("/api/policies"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    move |trial, slot| {
        policies
            .iter()
            .find(|p| {
                p.job.as_deref() == Some(job.id.as_str())
                    && p.trial == Some(trial)
                    && p.slot == slot
            })
            .cloned()
            .expect("the job stored this trial's policy for this slot")
    }
}

/// A queued job row of `paper-two-guards`, seed 3, as the store keeps it, for the store's own
/// tests and benchmarks (which talk to the store without a server).
pub fn job_row(id: &str, trials: usize, epochs: usize) -> territory::storage::JobRow {
    use proto::api::{CreateJob, JobInfo, JobProgress, JobStatus, ScenarioRef};
    territory::storage::JobRow {
        info: JobInfo {
            id: id.into(),
            label: None,
            status: JobStatus::Queued,
            scenario: "paper-two-guards".into(),
            trials,
            epochs,
            seed: 3,
            overrides: vec![],
            progress: JobProgress {
                epochs_done: 0,
                epochs_total: trials * epochs,
                mean_payoff: None,
            },
            error: None,
            created_ms: 1,
            started_ms: None,
            finished_ms: None,
            summary: None,
            policies: vec![],
            trial_states: vec![],
            owner_token: None,
            by_server: false,
        },
        request: CreateJob {
            scenario: ScenarioRef::Name("paper-two-guards".into()),
            trials,
            epochs,
            seed: 3,
            overrides: vec![],
            guards: None,
            invader: None,
            slots: None,
            label: None,
            plan: Default::default(),
        },
        scenario: territory::game::builtin("paper-two-guards").expect("a built-in scenario"),
        address: None,
    }
}
