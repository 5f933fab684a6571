//! Hostile and broken clients, faults: each behaviour of docs/protocol.md's error table and the
//! server's limits, proven against a server on 127.0.0.1:0.

use std::process::Command;
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use proto::api::{JobInfo, JobStatus, SessionCreated};
use serde_json::{Value, json};
use territory_tests::TestServer;
use tokio_tungstenite::tungstenite::Message;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn machine_session(s: &TestServer) -> SessionCreated {
    let r = s.post("/api/sessions", json!({"scenario": "paper-two-guards", "slots": [{"kind": "straight"}, {"kind": "straight"}, {"kind": "straight"}]})).await;
    assert_eq!(r.status(), 201);
    r.json().await.unwrap()
}

async fn human_session(s: &TestServer) -> SessionCreated {
    let r = s
        .post(
            "/api/sessions",
            json!({"scenario": "paper-two-guards", "countdown": 0.0}),
        )
        .await;
    r.json().await.unwrap()
}

/// Reads until the server closes; the close code and how long it took.
async fn close_code(ws: &mut Ws) -> Option<u16> {
    loop {
        match tokio::time::timeout(Duration::from_secs(5), ws.next())
            .await
            .ok()?
        {
            Some(Ok(Message::Close(Some(f)))) => return Some(u16::from(f.code)),
            Some(Ok(Message::Close(None))) | None | Some(Err(_)) => return None,
            Some(Ok(_)) => continue,
        }
    }
}

/// States a spectator receives in `d`.
async fn states_in(ws: &mut Ws, d: Duration) -> usize {
    let end = Instant::now() + d;
    let mut n = 0;
    while let Some(left) = end.checked_duration_since(Instant::now()) {
        if let Ok(Some(Ok(Message::Text(t)))) = tokio::time::timeout(left, ws.next()).await
            && t.as_str().starts_with("{\"type\":\"state\"")
        {
            n += 1;
        }
    }
    n
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_oversized_frame_closes_that_connection_only_within_a_second() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let other = machine_session(&s).await;
    let mut watcher = tokio_tungstenite::connect_async(s.ws_url(&other.ws_path))
        .await
        .unwrap()
        .0;
    let created = human_session(&s).await;
    let (mut ws, _) = tokio_tungstenite::connect_async(s.ws_url(&format!(
        "{}?token={}",
        created.ws_path, created.tokens[0].token
    )))
    .await
    .unwrap();
    let big = format!(
        "{{\"type\":\"input\",\"heading\":1.0,\"pad\":\"{}\"}}",
        "x".repeat(5000)
    );
    let start = Instant::now();
    ws.send(Message::Text(big.into())).await.unwrap();
    let code = close_code(&mut ws).await;
    assert!(
        start.elapsed() < Duration::from_secs(1),
        "closed after {:?}",
        start.elapsed()
    );
    assert_eq!(code, Some(1009));
    // The other session kept ticking: a spectator there still gets ~100 states a second.
    let n = states_in(&mut watcher, Duration::from_secs(1)).await;
    assert!(
        n >= 90,
        "{n} states in a second after the other connection was closed"
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn more_than_120_messages_a_second_closes_with_1008() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let created = human_session(&s).await;
    let (mut ws, _) = tokio_tungstenite::connect_async(s.ws_url(&format!(
        "{}?token={}",
        created.ws_path, created.tokens[0].token
    )))
    .await
    .unwrap();
    // 120 in a burst are within the bucket; 200 at once are not.
    for k in 0..200 {
        if ws
            .send(Message::Text(
                json!({"type": "input", "heading": k as f64 * 0.01})
                    .to_string()
                    .into(),
            ))
            .await
            .is_err()
        {
            break;
        }
    }
    let mut rate_limited = false;
    let code = loop {
        match tokio::time::timeout(Duration::from_secs(5), ws.next())
            .await
            .expect("closed within 5 s")
        {
            Some(Ok(Message::Text(t))) => rate_limited |= t.as_str().contains("rate_limited"),
            Some(Ok(Message::Close(f))) => break f.map(|f| u16::from(f.code)),
            Some(Ok(_)) => {}
            _ => break None,
        }
    };
    assert_eq!(code, Some(1008));
    assert!(rate_limited, "the client is told why");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn websocket_origins_outside_the_allow_list_get_403() {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| {
        c.http.allowed_origins = vec!["http://friends.example".into()]
    })
    .await;
    let created = machine_session(&s).await;
    let request = |origin: &str| {
        let mut req = s.ws_url(&created.ws_path).into_client_request().unwrap();
        req.headers_mut().insert("origin", origin.parse().unwrap());
        req
    };
    let connect = |origin: &str| tokio_tungstenite::connect_async(request(origin));
    let (status, code) = territory_tests::ws_refusal(request("http://evil.example")).await;
    assert_eq!(status, 403, "{code}");
    assert!(connect("http://friends.example").await.is_ok());
    // The server's own pages (same host) are always allowed, and so is a client without Origin.
    assert!(connect(&format!("http://{}", s.addr)).await.is_ok());
    assert!(
        tokio_tungstenite::connect_async(s.ws_url(&created.ws_path))
            .await
            .is_ok()
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_job_queue_answers_429() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| c.jobs.queue = 1).await;
    let long = json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 20000});
    let first: JobInfo = s
        .post("/api/jobs", long.clone())
        .await
        .json()
        .await
        .unwrap();
    // Wait until the first runs, so the second occupies the one queue place.
    let base = s.url("");
    territory_tests::wait_for_job(&base, &first.id, 20, |j| j.status == JobStatus::Running).await;
    assert_eq!(s.post("/api/jobs", long.clone()).await.status(), 201);
    let r = s.post("/api/jobs", long).await;
    assert_eq!(r.status(), 429);
    let e: proto::api::ErrorBody = r.json().await.unwrap();
    assert_eq!(e.code, "queue_full");
    assert!(e.message.contains("try again"));
    let jobs: Vec<JobInfo> = reqwest::get(s.url("/api/jobs"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(jobs.len(), 2, "a refused job is not stored");
    s.stop().await;
}

fn spawn_server(data: &std::path::Path) -> (std::process::Child, String) {
    // One name for every start: a restart frees what the killed process held at once.
    territory_tests::spawn_serving(territory_tests::serve_command(
        data,
        &["--job-threads", "1", "--node", "hardening"],
    ))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_9_loses_nothing_reported_stored() {
    let dir = tempfile::tempdir().unwrap();
    let (mut child, base) = spawn_server(dir.path());
    let http = reqwest::Client::new();
    // A finished job (its policies), finished games, and a job running at the kill.
    let job: JobInfo = territory_tests::post_ok(
        &base,
        "/api/jobs",
        json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 20}),
    )
    .await;
    let done = territory_tests::wait_for_job(&base, &job.id, 30, |j| j.status.is_final()).await;
    assert_eq!(done.status, JobStatus::Succeeded);
    let mut games = Vec::new();
    for _ in 0..3 {
        let c: SessionCreated = territory_tests::post_ok(&base, "/api/sessions", json!({"scenario": "paper-two-guards", "speed": 50.0, "slots": [{"kind": "apollonius"}, {"kind": "apollonius"}, {"kind": "apollonius"}]})).await;
        let (mut ws, _) = tokio_tungstenite::connect_async(format!(
            "{}{}",
            base.replacen("http", "ws", 1),
            c.ws_path
        ))
        .await
        .unwrap();
        let game = loop {
            match tokio::time::timeout(Duration::from_secs(10), ws.next())
                .await
                .unwrap()
            {
                Some(Ok(Message::Text(t))) if t.as_str().starts_with("{\"type\":\"ended\"") => {
                    let v: Value = serde_json::from_str(t.as_str()).unwrap();
                    break v["game"].as_str().unwrap().to_owned();
                }
                Some(Ok(_)) => continue,
                other => panic!("{other:?}"),
            }
        };
        games.push(game);
    }
    let running: JobInfo = territory_tests::post_ok(
        &base,
        "/api/jobs",
        json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 20000}),
    )
    .await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();

    let storage = territory::storage::SqliteStore::open(dir.path())
        .await
        .unwrap();
    assert_eq!(storage.integrity_check().await.unwrap(), "ok");
    drop(storage);
    let (mut child, base) = spawn_server(dir.path());
    for id in &done.policies {
        assert_eq!(
            http.get(format!("{base}/api/policies/{id}"))
                .send()
                .await
                .unwrap()
                .status(),
            200,
            "policy {id}"
        );
    }
    for g in &games {
        assert_eq!(
            http.get(format!("{base}/api/games/{g}"))
                .send()
                .await
                .unwrap()
                .status(),
            200,
            "game {g}"
        );
    }
    // The job's one trial was held by the killed process: the restarted node (same name) frees
    // that lease at its start and claims the trial again, as its second attempt.
    let j = territory_tests::wait_for_job(&base, &running.id, 20, |j| {
        j.trial_states
            .first()
            .is_some_and(|t| t.attempts == 2 && t.status == proto::api::TrialStatus::Running)
    })
    .await;
    assert_eq!(j.status, JobStatus::Running);
    // The owner token the job's creation answered still counts after the restart of the node.
    let token = running.owner_token.clone().unwrap();
    let r = http
        .post(format!("{base}/api/jobs/{}/cancel", running.id))
        .bearer_auth(&token)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let r = http
        .post(format!("{base}/api/jobs/{}/restart", running.id))
        .bearer_auth(&token)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201, "a cancelled job can be restarted");
    child.kill().unwrap();
    child.wait().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_hands_sessions_over_and_exits() {
    let dir = tempfile::tempdir().unwrap();
    let (mut child, base) = spawn_server(dir.path());
    let running: JobInfo = territory_tests::post_ok(
        &base,
        "/api/jobs",
        json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 20000}),
    )
    .await;
    let c: SessionCreated = territory_tests::post_ok(
        &base,
        "/api/sessions",
        json!({"scenario": "paper-two-guards"}),
    )
    .await;
    let (mut ws, _) = tokio_tungstenite::connect_async(format!(
        "{}{}",
        base.replacen("http", "ws", 1),
        c.ws_path
    ))
    .await
    .unwrap();
    let _ = ws.next().await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let start = Instant::now();
    assert!(
        Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status()
            .unwrap()
            .success()
    );
    // No game is in progress (the session waits for its player): the drain hands it over at
    // once; the spectator is told where it goes on (here, once this server is back) and the
    // socket closes with 1012 (service restart).
    let mut moved = None;
    let code = loop {
        match tokio::time::timeout(Duration::from_secs(5), ws.next()).await {
            Ok(Some(Ok(Message::Text(t)))) if t.as_str().starts_with("{\"type\":\"moved\"") => {
                moved = Some(t.to_string());
            }
            Ok(Some(Ok(Message::Close(f)))) => break f.map(|f| u16::from(f.code)),
            Ok(Some(Ok(_))) => {}
            _ => break None,
        }
    };
    assert_eq!(code, Some(1012));
    let moved = moved.expect("told moved before the close");
    assert!(
        moved.contains(&format!("/api/sessions/{}/ws", c.session.id)),
        "{moved}"
    );
    assert!(
        start.elapsed() < Duration::from_secs(1),
        "closed after {:?}",
        start.elapsed()
    );
    let deadline = Instant::now() + Duration::from_secs(10);
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        assert!(
            Instant::now() < deadline,
            "still running 10 s after SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "{status}");
    // The running trial went back to the queue, its attempt not counted: the next node to
    // start (or any other node of a cluster) takes it up.
    let storage = territory::storage::SqliteStore::open(dir.path())
        .await
        .unwrap();
    let j = territory::storage::Rows::job(&storage, &running.id)
        .await
        .unwrap()
        .unwrap();
    assert_eq!(j.info.status, JobStatus::Running, "{:?}", j.info);
    let t = &j.info.trial_states[0];
    assert_eq!(
        (t.status, t.attempts),
        (proto::api::TrialStatus::Queued, 0),
        "the running trial was handed back"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connection_caps_refuse_with_a_reason() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| {
        c.http.max_connections_per_address = 2;
    })
    .await;
    let created = machine_session(&s).await;
    let a = tokio_tungstenite::connect_async(s.ws_url(&created.ws_path))
        .await
        .unwrap();
    let b = tokio_tungstenite::connect_async(s.ws_url(&created.ws_path))
        .await
        .unwrap();
    let (status, _) = territory_tests::ws_refusal(s.ws_url(&created.ws_path)).await;
    assert_eq!(status, 429);
    // A place frees when a connection closes.
    drop(a);
    let deadline = Instant::now() + Duration::from_secs(5);
    while tokio_tungstenite::connect_async(s.ws_url(&created.ws_path))
        .await
        .is_err()
    {
        assert!(Instant::now() < deadline, "the freed place was not reused");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    drop(b);
    s.stop().await;
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| c.http.max_connections = 1).await;
    let created = machine_session(&s).await;
    let _a = tokio_tungstenite::connect_async(s.ws_url(&created.ws_path))
        .await
        .unwrap();
    let (status, _) = territory_tests::ws_refusal(s.ws_url(&created.ws_path)).await;
    assert_eq!(status, 503);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_handshake_is_dropped_after_5_s() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    // Half a request head, then silence.
    let mut tcp = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    tcp.write_all(b"GET /api/sessions HTTP/1.1\r\nHost: x\r\n")
        .await
        .unwrap();
    let start = Instant::now();
    let mut buf = [0u8; 256];
    let n = tokio::time::timeout(Duration::from_secs(10), tcp.read(&mut buf))
        .await
        .expect("dropped within 10 s");
    let waited = start.elapsed();
    assert!(
        matches!(n, Ok(0) | Err(_)),
        "the server closes the connection instead of answering"
    );
    assert!(
        waited >= Duration::from_millis(4500) && waited < Duration::from_millis(6500),
        "dropped after {waited:?}"
    );
    // A complete request on another connection is served as usual.
    let h: Value = reqwest::get(s.url("/health"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(h["status"], "ok");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_that_fails_is_reported_failed_and_the_server_carries_on() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    // Upload a guard policy, queue a job behind a long one that uses it, then delete it: when the
    // job starts its policy is gone.
    let file: Value = {
        let spec =
            territory::game::Scenario::new(territory::game::builtin("paper-two-guards").unwrap())
                .unwrap();
        let p = territory::facl::FaclPolicy::zeros(&spec, 0).to_proto(0);
        json!({"format": "territory-policy", "version": 1, "scenario": "paper-two-guards", "players": [p]})
    };
    let up: proto::api::PoliciesCreated = s.post("/api/policies", file).await.json().await.unwrap();
    let id = &up.policies[0].id;
    let long: JobInfo = s
        .post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 20000}),
        )
        .await
        .json()
        .await
        .unwrap();
    let doomed: JobInfo = s.post("/api/jobs", json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 10, "guards": format!("policy:{id}")})).await.json().await.unwrap();
    assert_eq!(
        s.delete_as(&format!("/api/policies/{id}"), &up.owner_token)
            .await
            .status(),
        204
    );
    s.post_as(
        &format!("/api/jobs/{}/cancel", long.id),
        json!({}),
        long.owner_token.as_deref().unwrap(),
    )
    .await;
    let base = s.url("");
    let j = territory_tests::wait_for_job(&base, &doomed.id, 20, |j| j.status == JobStatus::Failed)
        .await;
    assert_eq!(j.status, JobStatus::Failed);
    assert!(
        j.error.as_deref().unwrap_or("").contains(id.as_str()),
        "{:?}",
        j.error
    );
    // The next job runs.
    let ok: JobInfo = s
        .post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 5}),
        )
        .await
        .json()
        .await
        .unwrap();
    territory_tests::wait_for_job(&base, &ok.id, 20, |j| j.status == JobStatus::Succeeded).await;
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn request_bodies_are_bounded_uploads_at_16_mib() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let c = reqwest::Client::new();
    let post = |path: &str, body: String| {
        c.post(s.url(path))
            .header("content-type", "application/json")
            .body(body)
            .send()
    };
    // A policy file padded with JSON whitespace to exactly 16 MiB is taken; one byte more is not.
    let spec =
        territory::game::Scenario::new(territory::game::builtin("paper-two-guards").unwrap())
            .unwrap();
    let p = territory::facl::FaclPolicy::zeros(&spec, 0).to_proto(0);
    let file = json!({"format": "territory-policy", "version": 1, "scenario": "paper-two-guards", "players": [p]})
        .to_string();
    const LIMIT: usize = 16 * 1024 * 1024;
    let padded = |n: usize| format!("{file}{}", " ".repeat(n - file.len()));
    let r = post("/api/policies", padded(LIMIT)).await.unwrap();
    assert_eq!(r.status(), 201);
    let r = post("/api/policies", padded(LIMIT + 1)).await.unwrap();
    assert_eq!(r.status(), 413);
    let e: Value = r.json().await.unwrap();
    assert_eq!(e["code"], "too_large", "{e}");
    // Every other body is small: 256 KiB.
    for path in ["/api/sessions", "/api/jobs"] {
        let small = json!({"scenario": "paper-two-guards"}).to_string();
        let body = format!("{small}{}", " ".repeat(256 * 1024 + 1 - small.len()));
        let r = post(path, body).await.unwrap();
        assert_eq!(r.status(), 413, "{path}");
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_panic_inside_a_job_fails_it_and_the_server_carries_on() {
    let dir = tempfile::tempdir().unwrap();
    // A bug inside the training, in its worker threads: jobs with seed 666 panic at epoch 7.
    let s = TestServer::start_with(dir.path(), |c| {
        c.jobs.fault = Some(territory::jobs::Fault(std::sync::Arc::new(|job, done| {
            if job.seed == 666 && done == 7 {
                panic!("injected fault at epoch {done}");
            }
        })))
    })
    .await;
    let doomed: JobInfo = s
        .post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 2, "epochs": 50, "seed": 666}),
        )
        .await
        .json()
        .await
        .unwrap();
    let base = s.url("");
    let j = territory_tests::wait_for_job(&base, &doomed.id, 20, |j| j.status == JobStatus::Failed)
        .await;
    assert_eq!(
        j.error.as_deref(),
        Some("the training panicked: injected fault at epoch 7")
    );
    // The test server trains on one thread, so trial 1 comes after trial 0: it stopped at
    // once instead of running its 50 epochs.
    assert!(j.progress.epochs_done < 50, "{:?}", j.progress);
    // Nothing of the failed job is stored as a policy.
    let policies: Vec<proto::api::PolicyInfo> = reqwest::get(s.url("/api/policies"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert!(
        policies
            .iter()
            .all(|p| p.job.as_deref() != Some(doomed.id.as_str()))
    );
    // The server still hosts sessions, and the next job runs to the end.
    let created = machine_session(&s).await;
    let (mut spectator, _) = tokio_tungstenite::connect_async(s.ws_url(&created.ws_path))
        .await
        .unwrap();
    let mut states = 0;
    while states < 2 {
        match tokio::time::timeout(Duration::from_secs(1), spectator.next()).await {
            Ok(Some(Ok(Message::Text(t)))) => states += t.contains(r#""type":"state""#) as usize,
            other => panic!("the session does not stream: {other:?}"),
        }
    }
    let ok: JobInfo = s
        .post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 2, "epochs": 20, "seed": 1}),
        )
        .await
        .json()
        .await
        .unwrap();
    let done =
        territory_tests::wait_for_job(&base, &ok.id, 20, |j| j.status == JobStatus::Succeeded)
            .await;
    assert_eq!(done.progress.epochs_done, 40);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_peer_is_closed_after_15_s() {
    use tokio::io::AsyncReadExt;
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let created = machine_session(&s).await;
    let (ws, _) = tokio_tungstenite::connect_async(s.ws_url(&created.ws_path))
        .await
        .unwrap();
    // Keep draining the socket below the WebSocket layer, so nothing (no pong) is ever sent.
    let tokio_tungstenite::MaybeTlsStream::Plain(mut tcp) = ws.into_inner() else {
        panic!("plain TCP")
    };
    let start = Instant::now();
    let mut buf = vec![0u8; 1 << 16];
    let mut pings = 0;
    loop {
        match tokio::time::timeout(Duration::from_secs(25), tcp.read(&mut buf))
            .await
            .expect("closed within 25 s")
        {
            Ok(0) | Err(_) => break,
            // An unmasked ping frame from the server starts with 0x89.
            Ok(n) => pings += buf[..n].windows(2).filter(|w| w == &[0x89, 0x00]).count(),
        }
    }
    let waited = start.elapsed();
    assert!(
        waited >= Duration::from_secs(14) && waited < Duration::from_secs(18),
        "closed after {waited:?}"
    );
    assert!(
        pings >= 2,
        "the server pinged every 5 s ({pings} pings seen)"
    );
    s.stop().await;
}

/// A PROXY protocol v2 header (PROXY, TCP over IPv4) naming `client`, as HAProxy sends it.
fn proxy_header(client: std::net::SocketAddrV4) -> Vec<u8> {
    let mut h = b"\r\n\r\n\0\r\nQUIT\n\x21\x11\x00\x0c".to_vec();
    h.extend_from_slice(&client.ip().octets());
    h.extend_from_slice(&[127, 0, 0, 1]);
    h.extend_from_slice(&client.port().to_be_bytes());
    h.extend_from_slice(&8080u16.to_be_bytes());
    h
}

/// Connects to `to` from the loopback address `from`, sends `bytes` and returns what the
/// server answers before it closes ("" for a close without an answer, or a reset).
async fn exchange(from: &str, to: std::net::SocketAddr, bytes: &[u8]) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket.bind(format!("{from}:0").parse().unwrap()).unwrap();
    let mut tcp = socket.connect(to).await.unwrap();
    tcp.write_all(bytes).await.unwrap();
    let mut got = vec![];
    let _ = tokio::time::timeout(Duration::from_secs(10), tcp.read_to_end(&mut got))
        .await
        .expect("the server answers or closes within 10 s");
    String::from_utf8_lossy(&got).into_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_a_trusted_proxy_may_name_the_client_and_it_must() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| {
        c.http.clients.trusted = vec!["127.0.0.1/32".parse().unwrap()];
        c.http.max_http_connections_per_address = 1;
        c.http.head_timeout = Duration::from_millis(500);
    })
    .await;
    let get = b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n";
    let with_header = |client: &str| {
        let mut b = proxy_header(client.parse().unwrap());
        b.extend_from_slice(get);
        b
    };
    // The trusted proxy names a client, or says LOCAL (its health checks): served.
    let a = exchange("127.0.0.1", s.addr, &with_header("203.0.113.7:4000")).await;
    assert!(a.starts_with("HTTP/1.1 200"), "{a}");
    let mut local = b"\r\n\r\n\0\r\nQUIT\n\x20\x00\x00\x00".to_vec();
    local.extend_from_slice(get);
    let a = exchange("127.0.0.1", s.addr, &local).await;
    assert!(a.starts_with("HTTP/1.1 200"), "{a}");
    // The trusted proxy without a header, or silent past the head deadline: closed unanswered.
    assert_eq!(exchange("127.0.0.1", s.addr, get).await, "");
    let start = Instant::now();
    assert_eq!(exchange("127.0.0.1", s.addr, b"").await, "");
    assert!(
        start.elapsed() >= Duration::from_millis(400),
        "closed after {:?}",
        start.elapsed()
    );
    // Anyone else with a header: closed unanswered; without one: served as itself.
    assert_eq!(
        exchange("127.0.0.2", s.addr, &with_header("203.0.113.7:4000")).await,
        ""
    );
    // (From another address: the refused connection's place may not be free yet.)
    let a = exchange("127.0.0.3", s.addr, get).await;
    assert!(a.starts_with("HTTP/1.1 200"), "{a}");
    // The connection cap counts the client the proxy names, not the proxy: with one connection
    // per address, a second one for the same client is refused while another client's is not.
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut held = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    let mut keep_alive = proxy_header("203.0.113.7:4001".parse().unwrap());
    keep_alive.extend_from_slice(b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n");
    held.write_all(&keep_alive).await.unwrap();
    // Once answered, the connection is counted and held idle (for the keep-alive timeout).
    let mut buf = [0u8; 12];
    held.read_exact(&mut buf).await.unwrap();
    assert_eq!(&buf, b"HTTP/1.1 200");
    let a = exchange("127.0.0.1", s.addr, &with_header("203.0.113.7:4002")).await;
    assert!(a.starts_with("HTTP/1.1 429"), "{a}");
    assert!(a.contains("too_many_connections_from_address"), "{a}");
    let a = exchange("127.0.0.1", s.addr, &with_header("203.0.113.8:4000")).await;
    assert!(a.starts_with("HTTP/1.1 200"), "{a}");
    drop(held);
    s.stop().await;
}
