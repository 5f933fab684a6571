//! Bounded cost per request: each budget of docs/operations.md, hit as a hostile client would,
//! against a server on 127.0.0.1:0. Each test fails on a server without the budget.

use std::time::{Duration, Instant};

use futures_util::StreamExt;
use proto::api::{Health, JobInfo, JobStatus, SessionCreated, SessionInfo, SessionStatus};
use serde_json::{Value, json};
use territory_tests::{TestServer, client_from, error_of};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_tungstenite::tungstenite::Message;

/// The paper's game with every player nearly still and no capture possible: each episode runs
/// its whole `time_limit` (100 steps a second of game time).
fn still(time_limit: f64, guards: usize) -> Value {
    let mut s: Value =
        serde_json::to_value(territory::game::builtin("paper-two-guards").unwrap()).unwrap();
    s["name"] = json!("still");
    s["time_limit"] = json!(time_limit);
    s["capture_radius"] = json!(0.0);
    let guard = s["players"][0].clone();
    let invader = s["players"][2].clone();
    let mut players: Vec<Value> = (0..guards)
        .map(|k| {
            let mut g = guard.clone();
            g["start"]["x"] = json!(1.0 + 1.5 * k as f64);
            g["start"]["y"] = json!(2.0);
            g["speed"] = json!(1e-3);
            g
        })
        .collect();
    let mut i = invader;
    i["speed"] = json!(1.3e-3);
    players.push(i);
    s["players"] = json!(players);
    s
}

fn bots(n: usize) -> Value {
    json!(vec![json!({"kind": "apollonius"}); n])
}

/// `GET /health` of `s`.
async fn health(s: &TestServer) -> Health {
    reqwest::get(s.url("/health"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

/// Sends `bytes` on a fresh connection and reads what comes back until the server closes it or
/// `wait` passes; the text, and whether the server closed.
async fn raw(addr: std::net::SocketAddr, bytes: &[u8], wait: Duration) -> (String, bool) {
    let mut c = tokio::net::TcpStream::connect(addr).await.unwrap();
    c.write_all(bytes).await.unwrap();
    read_until_closed(&mut c, wait).await
}

async fn read_until_closed(c: &mut tokio::net::TcpStream, wait: Duration) -> (String, bool) {
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    let end = Instant::now() + wait;
    loop {
        let Some(left) = end.checked_duration_since(Instant::now()) else {
            return (String::from_utf8_lossy(&out).into_owned(), false);
        };
        match tokio::time::timeout(left, c.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => return (String::from_utf8_lossy(&out).into_owned(), true),
            Ok(Ok(n)) => out.extend_from_slice(&buf[..n]),
            Err(_) => return (String::from_utf8_lossy(&out).into_owned(), false),
        }
    }
}

async fn session(s: &TestServer, id: &str) -> SessionInfo {
    territory_tests::session_info(s, id).await
}

/// Waits until the machine-only session `id` has played `games` games and ended.
async fn ended(s: &TestServer, id: &str, games: usize) {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let i = session(s, id).await;
        if i.status == SessionStatus::Ended && i.games >= games {
            return;
        }
        assert!(Instant::now() < deadline, "session {id} never ended: {i:?}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// The next `ended` message on `ws` (within 15 s).
async fn next_ended(ws: &mut Ws) -> Value {
    loop {
        match tokio::time::timeout(Duration::from_secs(15), ws.next()).await {
            Ok(Some(Ok(Message::Text(t)))) if t.as_str().contains("\"type\":\"ended\"") => {
                return serde_json::from_str(t.as_str()).unwrap();
            }
            Ok(Some(Ok(_))) => continue,
            other => panic!("no ended message: {other:?}"),
        }
    }
}

async fn rematch(s: &TestServer, created: &SessionCreated) -> reqwest::Response {
    let id = &created.session.id;
    s.post_as(
        &format!("/api/sessions/{id}/rematch"),
        json!({}),
        &created.owner_token,
    )
    .await
}

async fn fast_bot_session(s: &TestServer) -> SessionCreated {
    let r = s
        .post(
            "/api/sessions",
            json!({"scenario": "paper-two-guards", "speed": 100.0, "slots": bots(3)}),
        )
        .await;
    assert_eq!(r.status(), 201);
    r.json().await.unwrap()
}

// ---- CPU ----

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn episodes_longer_than_the_step_budget_are_refused_naming_time_limit() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    // The two cases: 10^6 steps of dt = 0.01, and 10^6 steps of dt = 1e-9.
    let mut tiny_dt = still(60.0, 2);
    tiny_dt["time_limit"] = json!(0.001);
    tiny_dt["dt"] = json!(1e-9);
    for scenario in [still(1e4, 2), tiny_dt] {
        for (path, body) in [
            (
                "/api/sessions",
                json!({"scenario": scenario, "slots": bots(3)}),
            ),
            (
                "/api/jobs",
                json!({"scenario": scenario, "trials": 1, "epochs": 1}),
            ),
        ] {
            let (status, e, _) = error_of(s.post(path, body).await).await;
            assert_eq!(
                (status, e.code.as_str()),
                (400, "invalid_scenario"),
                "{path}"
            );
            assert!(
                e.message
                    .starts_with("the scenario is not valid: time_limit:"),
                "{}",
                e.message
            );
            assert!(e.message.contains("100000"), "{}", e.message);
        }
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn creating_a_session_does_not_wait_for_its_optimal_payoff() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    // Sixteen players standing still for 10^5 steps, the most the budget allows: its optimal
    // episode took 1.6 s of one core here (`territory eval` on the same scenario), which the
    // server used to spend before answering, 16 requests then holding both cores for 13 s.
    // Answering is now validation and an actor's start, well under 0.5 s for all eight.
    let heavy = still(1000.0, 15);
    let t0 = Instant::now();
    let mut ids = Vec::new();
    for _ in 0..8 {
        let r = s
            .post(
                "/api/sessions",
                json!({"scenario": heavy, "slots": bots(16)}),
            )
            .await;
        assert_eq!(r.status(), 201);
        let c = r.json::<SessionCreated>().await.unwrap();
        ids.push((c.session.id, c.owner_token));
    }
    let took = t0.elapsed();
    assert!(took < Duration::from_millis(500), "8 creates took {took:?}");
    // Nobody needs them: deleting the sessions stops their workers, and an ordinary game still
    // reports its optimal payoff when it ends.
    for (id, token) in &ids {
        let r = s.delete_as(&format!("/api/sessions/{id}"), token).await;
        assert_eq!(r.status(), 204);
    }
    let created = fast_bot_session(&s).await;
    let (mut ws, _) = tokio_tungstenite::connect_async(s.ws_url(&created.ws_path))
        .await
        .unwrap();
    let ended = next_ended(&mut ws).await;
    assert!(
        (ended["optimal_payoff"].as_f64().unwrap() - 5.17).abs() < 0.05,
        "{ended}"
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_whose_worst_case_exceeds_the_step_budget_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    // 64 x 3000 trial-epochs passed the old cap of 200,000; their worst case is 6.9e9
    // player-steps (x 2 episodes x 6000 steps x 3 players).
    let r = s
        .post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 64, "epochs": 3000}),
        )
        .await;
    let (status, e, _) = error_of(r).await;
    assert_eq!((status, e.code.as_str()), (400, "invalid_job"));
    assert!(
        e.message.contains("6912000000 player-steps"),
        "{}",
        e.message
    );
    assert!(e.message.contains("at most 1000000000"), "{}", e.message);
    // The paper's 10 x 500 (1.8e8) is fine.
    let r = s
        .post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 10, "epochs": 500}),
        )
        .await;
    assert_eq!(r.status(), 201);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cancelled_job_stops_within_a_second_whatever_its_episode_length() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    // Episodes of 10^5 steps (the budget) with two Apollonius guards: one epoch is about two
    // seconds here, so a job checked only between epochs ran on for up to that long. Inside an
    // episode the flag is read every 1024 steps (about 20 ms of this job), so the job stops
    // well within 1 s of the cancel, including the cancel's own storage write.
    let job: JobInfo = territory_tests::post_ok(
        &s.url(""),
        "/api/jobs",
        json!({"scenario": still(1000.0, 2), "trials": 1, "epochs": 3, "guards": "apollonius"}),
    )
    .await;
    territory_tests::wait_for_job(&s.url(""), &job.id, 20, |j| j.status == JobStatus::Running)
        .await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let t0 = Instant::now();
    let r = s
        .post_as(
            &format!("/api/jobs/{}/cancel", job.id),
            json!({}),
            job.owner_token.as_deref().unwrap(),
        )
        .await;
    assert_eq!(r.status(), 200);
    let answered: JobInfo = r.json().await.unwrap();
    let took = t0.elapsed();
    assert_eq!(
        answered.status,
        JobStatus::Cancelled,
        "the answer says what happened"
    );
    assert!(took < Duration::from_secs(1), "cancel took {took:?}");
    // The one-job queue is free again: a short job runs to its end.
    let next: JobInfo = territory_tests::post_ok(
        &s.url(""),
        "/api/jobs",
        json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 5}),
    )
    .await;
    let done =
        territory_tests::wait_for_job(&s.url(""), &next.id, 20, |j| j.status.is_final()).await;
    assert_eq!(done.status, JobStatus::Succeeded);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cancel_that_races_the_end_of_a_job_answers_what_happened() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    // Jobs of about 50 ms, cancelled at moments spread over their run: some answers are
    // `cancelled`, some `succeeded` (or 409 when the job had already ended); each agrees with
    // what the job is afterwards.
    for k in 0..8u64 {
        let job: JobInfo = territory_tests::post_ok(
            &s.url(""),
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 30, "seed": k}),
        )
        .await;
        tokio::time::sleep(Duration::from_millis(10 * k)).await;
        let r = s
            .post_as(
                &format!("/api/jobs/{}/cancel", job.id),
                json!({}),
                job.owner_token.as_deref().unwrap(),
            )
            .await;
        let status = r.status().as_u16();
        let body: Value = r.json().await.unwrap();
        let after: JobInfo = reqwest::get(s.url(&format!("/api/jobs/{}", job.id)))
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert!(after.status.is_final(), "{after:?}");
        match status {
            200 => {
                let answered: JobInfo = serde_json::from_value(body).unwrap();
                assert_eq!(answered.status, after.status, "job {k}");
            }
            409 => {
                assert_eq!(body["code"], "job_final");
                assert!(
                    body["message"]
                        .as_str()
                        .unwrap()
                        .contains(after.status.as_str())
                );
            }
            other => panic!("cancel answered {other}: {body}"),
        }
    }
    s.stop().await;
}

// ---- Disk ----

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn machine_only_sessions_store_a_bounded_number_of_games_a_minute() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| {
        c.sessions.machine_games_per_minute = 3;
        c.sessions.rematch_burst = 100.0;
    })
    .await;
    let created = fast_bot_session(&s).await;
    let id = created.session.id.clone();
    let (mut ws, _) = tokio_tungstenite::connect_async(s.ws_url(&created.ws_path))
        .await
        .unwrap();
    let mut endings = Vec::new();
    for g in 1..=5 {
        ended(&s, &id, g).await;
        if g < 5 {
            assert_eq!(rematch(&s, &created).await.status(), 200);
        }
    }
    while endings.len() < 5 {
        endings.push(next_ended(&mut ws).await);
    }
    let stored: Vec<bool> = endings.iter().map(|e| e["game"].is_string()).collect();
    assert_eq!(stored, [true, true, true, false, false]);
    assert!(
        endings[3]["not_stored"]
            .as_str()
            .unwrap()
            .contains("at most 3 games a minute"),
        "{}",
        endings[3]
    );
    let h = health(&s).await;
    assert_eq!(h.stored.games, 3);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rematches_are_rate_limited_with_retry_after() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| {
        // One rematch every 10 s after a burst of 2: the third within seconds is refused.
        c.sessions.rematch_rate = 0.1;
        c.sessions.rematch_burst = 2.0;
    })
    .await;
    let created = fast_bot_session(&s).await;
    let id = created.session.id.clone();
    for g in 1..=2 {
        ended(&s, &id, g).await;
        assert_eq!(rematch(&s, &created).await.status(), 200);
    }
    ended(&s, &id, 3).await;
    let (status, e, retry) = error_of(rematch(&s, &created).await).await;
    assert_eq!((status, e.code.as_str()), (429, "rematch_rate"));
    let retry: u64 = retry.expect("Retry-After").parse().unwrap();
    assert!((1..=10).contains(&retry), "Retry-After {retry}");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn old_games_are_pruned_in_the_background() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| {
        c.retention.keep = 2;
        c.prune_every = Duration::from_millis(100);
        c.sessions.rematch_burst = 100.0;
    })
    .await;
    let created = fast_bot_session(&s).await;
    let id = created.session.id.clone();
    for g in 1..=5 {
        ended(&s, &id, g).await;
        if g < 5 {
            assert_eq!(rematch(&s, &created).await.status(), 200);
        }
    }
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let games: Vec<Value> = reqwest::get(s.url("/api/games?limit=1000"))
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        if games.len() == 2 {
            break;
        }
        assert!(Instant::now() < deadline, "{} games kept", games.len());
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    s.stop().await;
}

fn policy_file(players: usize) -> Value {
    let spec =
        territory::game::Scenario::new(territory::game::builtin("paper-two-guards").unwrap())
            .unwrap();
    let p = territory::facl::FaclPolicy::zeros(&spec, 0).to_proto(0);
    json!({"format": "territory-policy", "version": 1, "scenario": "paper-two-guards", "players": vec![p; players]})
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn policies_are_bounded_per_file_and_per_address_and_hour() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| c.http.policies_per_hour = 20).await;
    let (status, e, _) = error_of(s.post("/api/policies", policy_file(17)).await).await;
    assert_eq!((status, e.code.as_str()), (400, "bad_request"));
    assert!(e.message.contains("at most 16 per file"), "{}", e.message);
    // 16 players fit a file; the next five would pass the hour's 20.
    assert_eq!(s.post("/api/policies", policy_file(16)).await.status(), 201);
    assert_eq!(s.post("/api/policies", policy_file(4)).await.status(), 201);
    let (status, e, retry) = error_of(s.post("/api/policies", policy_file(1)).await).await;
    assert_eq!((status, e.code.as_str()), (429, "policy_quota"));
    assert!(e.message.contains("20 policies an hour"), "{}", e.message);
    // One policy comes back every 3 minutes.
    let retry: u64 = retry.expect("Retry-After").parse().unwrap();
    assert!((170..=180).contains(&retry), "Retry-After {retry}");
    let h = health(&s).await;
    assert_eq!(h.stored.policies, 20);
    assert_eq!(h.limits.policies_per_hour, 20);
    assert_eq!(h.limits.max_policy_players, 16);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn scenarios_with_more_players_than_the_server_allows_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let r = s
        .post(
            "/api/sessions",
            json!({"scenario": still(60.0, 16), "slots": bots(17)}),
        )
        .await;
    let (status, e, _) = error_of(r).await;
    assert_eq!((status, e.code.as_str()), (400, "invalid_scenario"));
    assert!(
        e.message
            .contains("players: 17 players; this server allows at most 16"),
        "{}",
        e.message
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn writes_are_refused_with_507_while_the_data_directory_is_low_on_space() {
    let dir = tempfile::tempdir().unwrap();
    // No disk has this much free: the reserve is never met.
    let s = TestServer::start_with(dir.path(), |c| c.min_free = u64::MAX).await;
    for (path, body) in [
        ("/api/policies", policy_file(1)),
        (
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1}),
        ),
    ] {
        let (status, e, retry) = error_of(s.post(path, body).await).await;
        assert_eq!(
            (status, e.code.as_str()),
            (507, "insufficient_storage"),
            "{path}"
        );
        assert_eq!(retry.as_deref(), Some("60"), "{path}");
    }
    // A game still ends and says why it was not stored; reading goes on.
    let created = fast_bot_session(&s).await;
    let (mut ws, _) = tokio_tungstenite::connect_async(s.ws_url(&created.ws_path))
        .await
        .unwrap();
    let ended = next_ended(&mut ws).await;
    assert!(ended["game"].is_null());
    assert!(
        ended["not_stored"].as_str().unwrap().contains("bytes free"),
        "{ended}"
    );
    let h = health(&s).await;
    assert_eq!(h.stored.games + h.stored.jobs + h.stored.policies, 0);
    assert!(h.free_bytes < h.limits.min_free_bytes);
    s.stop().await;
}

// ---- Memory ----

/// The paper's game with 10 offset sets: the invader's rule base is the 100,000 rules the server
/// allows, 1.6 MB of actor and critic.
fn big_invader() -> Value {
    let mut spec: Value =
        serde_json::to_value(territory::game::builtin("paper-two-guards").unwrap()).unwrap();
    spec["name"] = json!("big-invader");
    spec["facl"]["offset_sets"] = json!(10);
    spec
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sessions_are_admitted_by_the_bytes_they_hold_per_address_and_in_all() {
    let dir = tempfile::tempdir().unwrap();
    const MIB: u64 = 1 << 20;
    let s = TestServer::start_with(dir.path(), |c| {
        c.sessions.memory.per_address = 8 * MIB;
        c.sessions.memory.total = 11 * MIB;
    })
    .await;
    // A person's slot nobody joins, an optimal guard and a learning invader of 100,000 rules:
    // 2.3 MiB (its rule base, the bound on its recording, the rest).
    let body = json!({"scenario": big_invader(), "slots": [
        {"kind": "human"}, {"kind": "apollonius"}, {"kind": "facl"}]});
    let create = |c: &reqwest::Client| c.post(s.url("/api/sessions")).json(&body).send();
    let (a, b) = (client_from([127, 0, 0, 2]), client_from([127, 0, 0, 3]));
    let mut mine = Vec::new();
    for _ in 0..3 {
        let r = create(&a).await.unwrap();
        assert_eq!(r.status(), 201);
        mine.push(r.json::<SessionCreated>().await.unwrap());
    }
    let (status, e, retry) = error_of(create(&a).await.unwrap()).await;
    assert_eq!(
        (status, e.code.as_str()),
        (429, "memory_per_address"),
        "{}",
        e.message
    );
    // 100,000 rules of 16 bytes (1.53 MiB), the bound on a 3-player recording (0.69 MiB) and
    // the base: 2.3 MiB.
    assert!(
        e.message.contains("needs 2.3 MiB")
            && e.message.contains("127.0.0.2 already holds ")
            && e.message.contains(" of its 8.0 MiB share"),
        "{}",
        e.message
    );
    assert!(retry.is_some());
    // Another address is admitted while the node has room; then the node is full for it.
    assert_eq!(create(&b).await.unwrap().status(), 201);
    let (status, e, retry) = error_of(create(&b).await.unwrap()).await;
    assert_eq!(
        (status, e.code.as_str()),
        (503, "memory_full"),
        "{}",
        e.message
    );
    // Four sessions hold 9.1 MiB: a fifth would take the node past its 11.
    assert!(
        e.message.contains(" of the server's 11.0 MiB"),
        "{}",
        e.message
    );
    assert!(retry.is_some());
    let h = health(&s).await;
    assert_eq!(
        (
            h.limits.session_memory_bytes,
            h.limits.session_memory_per_address_bytes
        ),
        (11 * MIB, 8 * MIB)
    );
    let used = h.session_memory_used_bytes;
    assert!(
        (4 * 2 * MIB..=4 * 3 * MIB).contains(&used),
        "four sessions of about 2.4 MiB: {used}"
    );
    // Ending a session frees its bytes for its address.
    let gone = &mine[0];
    let r = s
        .delete_as(
            &format!("/api/sessions/{}", gone.session.id),
            &gone.owner_token,
        )
        .await;
    assert_eq!(r.status(), 204);
    assert_eq!(create(&a).await.unwrap().status(), 201);
    s.stop().await;
}

// ---- Connections ----

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_body_that_never_finishes_gets_408_and_the_connection_closes() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| {
        c.http.request_timeout = Duration::from_secs(1);
    })
    .await;
    let t0 = Instant::now();
    let head = "POST /api/sessions HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{\"scen";
    let (text, closed) = raw(s.addr, head.as_bytes(), Duration::from_secs(5)).await;
    assert!(text.starts_with("HTTP/1.1 408"), "{text}");
    assert!(text.contains("request_timeout"), "{text}");
    assert!(closed, "the connection stays open");
    assert!(t0.elapsed() < Duration::from_secs(3), "{:?}", t0.elapsed());
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idle_keep_alive_connection_is_closed() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| {
        c.http.keepalive_timeout = Duration::from_secs(1);
    })
    .await;
    let mut c = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    c.write_all(b"GET /health HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    let t0 = Instant::now();
    let (text, closed) = read_until_closed(&mut c, Duration::from_secs(5)).await;
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    assert!(closed, "an idle connection was held 5 s");
    let idle = t0.elapsed();
    assert!(
        idle >= Duration::from_millis(900) && idle < Duration::from_secs(3),
        "{idle:?}"
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_over_the_caps_are_answered_and_closed() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| {
        c.http.max_http_connections_per_address = 3;
    })
    .await;
    let mut held = Vec::new();
    for _ in 0..3 {
        held.push(tokio::net::TcpStream::connect(s.addr).await.unwrap());
    }
    let (text, closed) = raw(
        s.addr,
        b"GET /health HTTP/1.1\r\nHost: x\r\n\r\n",
        Duration::from_secs(3),
    )
    .await;
    assert!(text.starts_with("HTTP/1.1 429"), "{text}");
    assert!(text.contains("retry-after: 1"), "{text}");
    assert!(text.contains("too_many_connections_from_address"), "{text}");
    assert!(closed);
    // A place frees when a connection closes.
    drop(held.pop());
    let deadline = Instant::now() + Duration::from_secs(3);
    loop {
        let (text, _) = raw(
            s.addr,
            b"GET /health HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n",
            Duration::from_secs(3),
        )
        .await;
        if text.starts_with("HTTP/1.1 200") {
            break;
        }
        assert!(Instant::now() < deadline, "{text}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    drop(held);
    s.stop().await;
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| c.http.max_http_connections = 2).await;
    let _a = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    let _b = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    let (text, _) = raw(
        s.addr,
        b"GET /health HTTP/1.1\r\nHost: x\r\n\r\n",
        Duration::from_secs(3),
    )
    .await;
    assert!(text.starts_with("HTTP/1.1 503"), "{text}");
    assert!(text.contains("\"too_many_connections\""), "{text}");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_huge_content_length_gets_413_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    for path in ["/api/sessions", "/api/policies"] {
        let head = format!(
            "POST {path} HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 1000000000000\r\n\r\n"
        );
        let t0 = Instant::now();
        let (text, _) = raw(s.addr, head.as_bytes(), Duration::from_secs(3)).await;
        assert!(text.starts_with("HTTP/1.1 413"), "{path}: {text}");
        assert!(text.contains("\"too_large\""), "{text}");
        assert!(t0.elapsed() < Duration::from_secs(1), "{:?}", t0.elapsed());
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn api_requests_are_rate_limited_per_address_with_retry_after() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| {
        c.http.rest_rate = 2.0;
        c.http.rest_burst = 5;
    })
    .await;
    let c = reqwest::Client::new();
    let mut codes = Vec::new();
    for _ in 0..8 {
        let r = c.get(s.url("/api/scenarios")).send().await.unwrap();
        codes.push(r.status().as_u16());
        if r.status() == 429 {
            let (_, e, retry) = error_of(r).await;
            assert_eq!(e.code, "rate_limited");
            assert!(retry.is_some(), "429 without Retry-After");
        }
    }
    // The burst of 5 passes; at 2 a second, the next three within milliseconds do not.
    assert_eq!(codes[..5], [200; 5]);
    assert_eq!(codes[5..], [429; 3]);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_429_and_503_carries_retry_after() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| {
        c.sessions.max_sessions = 1;
        c.jobs.queue = 1;
        c.http.max_connections = 1;
    })
    .await;
    let created = fast_bot_session(&s).await;
    let (status, e, retry) = error_of(
        s.post(
            "/api/sessions",
            json!({"scenario": "paper-two-guards", "slots": bots(3)}),
        )
        .await,
    )
    .await;
    assert_eq!((status, e.code.as_str()), (503, "too_many_sessions"));
    assert!(retry.is_some());
    let long = json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 20000});
    let first: JobInfo = territory_tests::post_ok(&s.url(""), "/api/jobs", long.clone()).await;
    territory_tests::wait_for_job(&s.url(""), &first.id, 20, |j| {
        j.status == JobStatus::Running
    })
    .await;
    assert_eq!(s.post("/api/jobs", long.clone()).await.status(), 201);
    let (status, e, retry) = error_of(s.post("/api/jobs", long).await).await;
    assert_eq!((status, e.code.as_str()), (429, "queue_full"));
    assert!(retry.is_some());
    let _ws = tokio_tungstenite::connect_async(s.ws_url(&created.ws_path))
        .await
        .unwrap();
    let (status, code, retry) = territory_tests::ws_refusal_retry(s.ws_url(&created.ws_path)).await;
    assert_eq!((status, code.as_str()), (503, "too_many_connections"));
    assert!(retry.is_some());
    s.stop().await;
}

#[test]
fn refusals_under_a_cap_are_warnings_logged_once_per_interval() {
    use std::io::Read;
    let dir = tempfile::tempdir().unwrap();
    let mut cmd = std::process::Command::new(territory_tests::territory_bin());
    cmd.args([
        "serve",
        "--bind",
        "127.0.0.1:0",
        "--no-bootstrap",
        "--max-sessions",
        "1",
    ])
    .arg("--data")
    .arg(dir.path())
    .env("RUST_LOG", "info");
    let mut child = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    let base = line
        .trim()
        .strip_prefix("territory listening on ")
        .unwrap()
        .to_owned();
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let body = json!({"scenario": "paper-two-guards", "slots": bots(3)});
        assert_eq!(
            territory_tests::post_to(&base, "/api/sessions", body.clone())
                .await
                .status(),
            201
        );
        for _ in 0..30 {
            let r = territory_tests::post_to(&base, "/api/sessions", body.clone()).await;
            assert_eq!(r.status(), 503);
        }
    });
    child.kill().unwrap();
    child.wait().unwrap();
    let mut log = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut log)
        .unwrap();
    assert!(!log.contains("ERROR"), "{log}");
    let warnings: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("WARN") && l.contains("too_many_sessions"))
        .collect();
    // 30 refusals well within one 10 s interval: one line, counting the first.
    assert_eq!(warnings.len(), 1, "{log}");
    assert!(warnings[0].contains("refused=1"), "{}", warnings[0]);
}

// ---- Smaller ----

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_empty_token_is_a_bad_token_not_a_spectator() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let created: SessionCreated = s
        .post("/api/sessions", json!({"scenario": "paper-two-guards"}))
        .await
        .json()
        .await
        .unwrap();
    let (status, code) =
        territory_tests::ws_refusal(s.ws_url(&format!("{}?token=", created.ws_path))).await;
    assert_eq!((status, code.as_str()), (403, "bad_token"));
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_paths_and_queries_answer_json_errors() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let id = fast_bot_session(&s).await.session.id;
    for slot in ["abc", "-1", "99999999999999999999999"] {
        let r = s
            .post(
                &format!("/api/sessions/{id}/slots/{slot}/policy"),
                json!({}),
            )
            .await;
        let (status, e, _) = error_of(r).await;
        assert_eq!((status, e.code.as_str()), (400, "bad_path"), "{slot}");
        assert!(!e.message.is_empty());
    }
    for limit in ["0", "1001", "-3", "x"] {
        let r = reqwest::get(s.url(&format!("/api/games?limit={limit}")))
            .await
            .unwrap();
        let (status, e, _) = error_of(r).await;
        assert_eq!(status, 400, "{limit}");
        assert!(e.message.contains("1 to 1000"), "{}", e.message);
    }
    // A method a route does not have: JSON too, with Allow.
    let r = reqwest::Client::new()
        .put(s.url("/api/jobs"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 405);
    assert!(r.headers().get("allow").is_some());
    let (_, e, _) = error_of(r).await;
    assert_eq!(e.code, "method_not_allowed");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pages_carry_security_headers_and_options_answers_with_allow() {
    let dir = tempfile::tempdir().unwrap();
    let web = std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../web"));
    let s = TestServer::start_with(dir.path(), |c| c.http.web_dir = Some(web)).await;
    for path in ["/", "/api/scenarios"] {
        let r = reqwest::get(s.url(path)).await.unwrap();
        assert_eq!(r.status(), 200, "{path}");
        let h = r.headers();
        let csp = h.get("content-security-policy").unwrap().to_str().unwrap();
        assert!(
            csp.contains("default-src 'self'") && csp.contains("frame-ancestors 'none'"),
            "{csp}"
        );
        assert_eq!(h.get("x-content-type-options").unwrap(), "nosniff");
        assert_eq!(h.get("x-frame-options").unwrap(), "DENY");
        assert_eq!(h.get("referrer-policy").unwrap(), "no-referrer");
    }
    let r = reqwest::Client::new()
        .request(reqwest::Method::OPTIONS, s.url("/api/sessions"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 204);
    let allow = r
        .headers()
        .get("allow")
        .unwrap()
        .to_str()
        .unwrap()
        .to_owned();
    for m in ["GET", "POST", "OPTIONS"] {
        assert!(allow.contains(m), "{allow}");
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn extreme_but_finite_numbers_are_refused_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let paper: Value =
        serde_json::to_value(territory::game::builtin("paper-two-guards").unwrap()).unwrap();
    for (pointer, value, field) in [
        ("/capture_radius", 1e300, "capture_radius"),
        ("/arena/x_max", 1e308, "arena.x_max"),
        ("/players/2/speed", 1e308, "players[2].speed"),
    ] {
        let mut sc = paper.clone();
        *sc.pointer_mut(pointer).unwrap() = json!(value);
        let r = s
            .post("/api/sessions", json!({"scenario": sc, "slots": bots(3)}))
            .await;
        let (status, e, _) = error_of(r).await;
        assert_eq!(
            (status, e.code.as_str()),
            (400, "invalid_scenario"),
            "{field}"
        );
        assert!(e.message.contains(&format!("{field}: ")), "{}", e.message);
    }
    s.stop().await;
}

// ---- Storage never on a session's tick ----

/// Reads a spectator's states for `d`: their ticks, and the largest gap between two.
async fn watch(ws: &mut Ws, d: Duration) -> (Vec<u64>, Duration) {
    let end = Instant::now() + d;
    let (mut ticks, mut gap, mut last) = (Vec::new(), Duration::ZERO, None::<Instant>);
    while let Some(left) = end.checked_duration_since(Instant::now()) {
        if let Ok(Some(Ok(Message::Text(t)))) = tokio::time::timeout(left, ws.next()).await
            && t.as_str().starts_with("{\"type\":\"state\"")
        {
            let v: Value = serde_json::from_str(t.as_str()).unwrap();
            ticks.push(v["tick"].as_u64().unwrap());
            let now = Instant::now();
            if let Some(l) = last {
                gap = gap.max(now - l);
            }
            last = Some(now);
        }
    }
    (ticks, gap)
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A machine-only session that runs for 1000 s, and a spectator of it.
async fn watched(s: &TestServer) -> Ws {
    watched_session(s).await.0
}

/// A long machine game at speed 1 with a spectator, and the session as created.
async fn watched_session(s: &TestServer) -> (Ws, SessionCreated) {
    let r = s
        .post(
            "/api/sessions",
            json!({"scenario": still(1000.0, 2), "slots": [{"kind": "facl"}, {"kind": "apollonius"}, {"kind": "straight"}]}),
        )
        .await;
    assert_eq!(r.status(), 201);
    let c: SessionCreated = r.json().await.unwrap();
    let (ws, _) = tokio_tungstenite::connect_async(s.ws_url(&c.ws_path))
        .await
        .unwrap();
    (ws, c)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn saving_a_policy_does_not_stop_the_session_while_storage_is_slow() {
    let dir = tempfile::tempdir().unwrap();
    // Every write takes 2 s: a session that waited on it would send nothing meanwhile.
    let s = TestServer::start_with(dir.path(), |c| {
        c.sessions.store_delay = Some(Duration::from_secs(2));
    })
    .await;
    let (mut ws, created) = watched_session(&s).await;
    let id = created.session.id.clone();
    let save = {
        let url = s.url(&format!("/api/sessions/{id}/slots/0/policy"));
        let token = created.owner_token.clone();
        tokio::spawn(async move {
            reqwest::Client::new()
                .post(url)
                .bearer_auth(token)
                .send()
                .await
                .unwrap()
        })
    };
    tokio::time::sleep(Duration::from_millis(100)).await;
    let (ticks, gap) = watch(&mut ws, Duration::from_millis(1500)).await;
    // 150 states in 1.5 s at 100 Hz; the bound leaves a fifth to this machine's scheduling
    // (the server tests ask 190 of 200).
    assert!(
        ticks.len() >= 120,
        "{} states, largest gap {gap:?}",
        ticks.len()
    );
    assert!(!save.is_finished(), "the slow write answered early");
    let r = save.await.unwrap();
    assert_eq!(r.status(), 201, "{}", r.text().await.unwrap());
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_hundred_games_stored_at_once_leave_other_sessions_ticking() {
    // Two servers doing the same work, 200 fast games ending within about a second, one storing
    // them and one not (its machine-only sessions may store none): a spectator of a long game on
    // each. The storing side must deliver every state, and the median over five alternating
    // rounds of its largest gap must be within 5 ticks of the other side's median. One round's
    // largest gap is at the mercy of whatever else the machine runs at that moment (a round of
    // 699 ms beside one of 288 ms was seen with another process on a core); storing in the tick
    // path would slow every round, so the medians tell it and the noise of one round does not.
    let (da, db) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let storing = TestServer::start(da.path()).await;
    let not_storing =
        TestServer::start_with(db.path(), |c| c.sessions.machine_games_per_minute = 0).await;
    let mut gaps = [Vec::new(), Vec::new()];
    const ROUNDS: usize = 5;
    for round in 0..ROUNDS {
        for (k, s) in [&storing, &not_storing].into_iter().enumerate() {
            let mut ws = watched(s).await;
            watch(&mut ws, Duration::from_millis(300)).await;
            let burst = {
                let base = s.url("");
                tokio::spawn(async move {
                    for _ in 0..200 {
                        let r = territory_tests::post_to(
                            &base,
                            "/api/sessions",
                            json!({"scenario": "paper-two-guards", "speed": 100.0, "slots": bots(3)}),
                        )
                        .await;
                        assert_eq!(r.status(), 201);
                    }
                })
            };
            let (ticks, gap) = watch(&mut ws, Duration::from_millis(2500)).await;
            burst.await.unwrap();
            let skipped: Vec<_> = ticks.windows(2).filter(|w| w[1] != w[0] + 1).collect();
            assert!(
                skipped.is_empty(),
                "round {round}, server {k}: states skipped {skipped:?}"
            );
            gaps[k].push(gap);
        }
    }
    let median = |g: &[Duration]| {
        let mut g = g.to_vec();
        g.sort();
        g[g.len() / 2]
    };
    let (with, without) = (median(&gaps[0]), median(&gaps[1]));
    eprintln!(
        "largest gaps per round: storing {:?}, not storing {:?}",
        gaps[0], gaps[1]
    );
    assert!(
        with <= without + Duration::from_millis(50),
        "median largest gap {with:?} storing, {without:?} not ({gaps:?})"
    );
    // Every game of the storing side is there.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let h: Health = reqwest::get(storing.url("/health"))
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        if h.stored.games >= 200 * ROUNDS as u64 {
            assert_eq!(h.store_refused, 0);
            break;
        }
        assert!(Instant::now() < deadline, "{} games stored", h.stored.games);
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    storing.stop().await;
    not_storing.stop().await;
}

// ---- the budgets of ownership's round: sessions per address, the machine budget, rules,
// listings, event streams, disk by bytes, hosts ----

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_address_may_hold_only_so_many_sessions() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| c.sessions.max_sessions_per_address = 2).await;
    let body = json!({"scenario": "paper-two-guards", "slots": bots(3)});
    let a = client_from([127, 0, 0, 2]);
    for _ in 0..2 {
        let r = a
            .post(s.url("/api/sessions"))
            .json(&body)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 201);
    }
    let (status, e, retry) = error_of(
        a.post(s.url("/api/sessions"))
            .json(&body)
            .send()
            .await
            .unwrap(),
    )
    .await;
    assert_eq!(
        (status, e.code.as_str()),
        (429, "too_many_sessions_from_address")
    );
    assert!(
        e.message.contains("127.0.0.2") && e.message.contains('2'),
        "{}",
        e.message
    );
    assert!(retry.is_some());
    // Another address is not held back by the first one's sessions.
    let b = client_from([127, 0, 0, 3]);
    let r = b
        .post(s.url("/api/sessions"))
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rule_bases_over_the_budget_are_refused_wherever_they_come_in() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    // The probe's job: 35 offset sets, 10 x 35^4 = 15 million rules for the invader.
    let (status, e, _) = error_of(
        s.post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1, "overrides": ["facl.offset_sets=35"]}),
        )
        .await,
    )
    .await;
    assert_eq!((status, e.code.as_str()), (400, "invalid_scenario"));
    assert!(
        e.message.contains("facl.offset_sets") && e.message.contains("100000"),
        "{}",
        e.message
    );
    let mut spec: Value =
        serde_json::to_value(territory::game::builtin("paper-two-guards").unwrap()).unwrap();
    spec["facl"]["offset_sets"] = json!(35);
    for (path, body) in [
        (
            "/api/jobs",
            json!({"scenario": spec.clone(), "trials": 1, "epochs": 1}),
        ),
        (
            "/api/sessions",
            json!({"scenario": spec.clone(), "slots": bots(3)}),
        ),
    ] {
        let (status, e, _) = error_of(s.post(path, body).await).await;
        assert_eq!(
            (status, e.code.as_str()),
            (400, "invalid_scenario"),
            "{path}"
        );
        assert!(
            e.message.contains("facl.offset_sets"),
            "{path}: {}",
            e.message
        );
    }
    s.stop().await;
    // An upload over a server's bound, which names it.
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| c.http.max_rules = 400).await;
    let sc = territory::game::Scenario::new(territory::game::builtin("paper-two-guards").unwrap())
        .unwrap();
    let p = territory::facl::FaclPolicy::zeros(&sc, 0).to_proto(0);
    let file = json!({"format": "territory-policy", "version": 1, "scenario": "paper-two-guards", "players": [p]});
    let (status, e, _) = error_of(s.post("/api/policies", file).await).await;
    assert_eq!((status, e.code.as_str()), (400, "too_many_rules"));
    assert!(
        e.message.contains("players[0].actor") && e.message.contains("400"),
        "{}",
        e.message
    );
    let health = health(&s).await;
    assert_eq!(
        health.limits.max_rules, 100_000,
        "the scenarios' budget, as configured"
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn labels_overrides_and_names_are_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let long = "x".repeat(201);
    let many: Vec<String> = (0..65).map(|_| "facl.gamma=0.5".to_owned()).collect();
    let mut named: Value =
        serde_json::to_value(territory::game::builtin("paper-two-guards").unwrap()).unwrap();
    named["name"] = json!("../../etc/passwd");
    for (body, field) in [
        (
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1, "label": long}),
            "label",
        ),
        (
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1, "label": "a\u{7}b"}),
            "label",
        ),
        (
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1, "label": "gnp\u{202e}exe"}),
            "label: format characters",
        ),
        (
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1, "label": "de\u{200b}fault guards"}),
            "label: format characters",
        ),
        (
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1, "overrides": ["facl.frame=\u{2066}territory"]}),
            "overrides[0]: format characters",
        ),
        (
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1, "overrides": many}),
            "overrides",
        ),
        (
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1, "overrides": [format!("facl.gamma={}", "1".repeat(300))]}),
            "overrides[0]",
        ),
        (
            json!({"scenario": named.clone(), "trials": 1, "epochs": 1}),
            "name",
        ),
    ] {
        let (status, e, _) = error_of(s.post("/api/jobs", body).await).await;
        assert_eq!(status, 400, "{field}: {}", e.message);
        assert!(e.message.contains(field), "{field}: {}", e.message);
    }
    let (status, e, _) = error_of(
        s.post(
            "/api/sessions",
            json!({"scenario": named, "slots": bots(3)}),
        )
        .await,
    )
    .await;
    assert_eq!((status, e.code.as_str()), (400, "invalid_scenario"));
    assert!(e.message.contains("name"), "{}", e.message);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_address_holds_at_most_its_share_of_the_job_queue() {
    let dir = tempfile::tempdir().unwrap();
    // No trial runs here, so every job stays queued; the queue holds 16, an address 4.
    let s = TestServer::start_with(dir.path(), |c| {
        c.jobs.threads = 0;
        c.jobs.queue = 16;
        c.jobs.queue_per_address = 4;
    })
    .await;
    let (hog, other) = (client_from([127, 0, 0, 2]), client_from([127, 0, 0, 3]));
    let job = json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1});
    let post = |c: &reqwest::Client| c.post(s.url("/api/jobs")).json(&job).send();
    for _ in 0..4 {
        assert_eq!(post(&hog).await.unwrap().status(), 201);
    }
    let (status, e, retry) = error_of(post(&hog).await.unwrap()).await;
    assert_eq!(
        (status, e.code.as_str()),
        (429, "queue_share"),
        "{}",
        e.message
    );
    assert!(e.message.contains("4 jobs waiting"), "{}", e.message);
    assert!(retry.is_some());
    // Another client still queues, up to its own share.
    for _ in 0..4 {
        assert_eq!(post(&other).await.unwrap().status(), 201);
    }
    assert_eq!(error_of(post(&other).await.unwrap()).await.0, 429);
    // Many at once from one address: the count and the insert are one transaction, so no
    // burst gets past the share.
    let third = client_from([127, 0, 0, 4]);
    let burst: Vec<_> = (0..12).map(|_| post(&third)).collect();
    let admitted = futures_util::future::join_all(burst)
        .await
        .into_iter()
        .filter(|r| r.as_ref().unwrap().status() == 201)
        .count();
    assert_eq!(admitted, 4);
    let h = health(&s).await;
    assert_eq!(h.stored.jobs, 12);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_policy_quota_counts_bytes_for_saved_slots_uploads_and_jobs() {
    let dir = tempfile::tempdir().unwrap();
    const MIB: u64 = 1 << 20;
    let s = TestServer::start_with(dir.path(), |c| c.http.policy_bytes_per_hour = 12 * MIB).await;
    let a = client_from([127, 0, 0, 2]);
    // A learning invader of 100,000 rules: each of its policies is counted at 4.8 MiB (50 bytes
    // a rule and 1 KiB), two in the 12 MiB an hour.
    let r = a
        .post(s.url("/api/sessions"))
        .json(&json!({"scenario": big_invader(), "slots": [
            {"kind": "human"}, {"kind": "apollonius"}, {"kind": "facl"}]}))
        .send()
        .await
        .unwrap();
    let created: SessionCreated = r.json().await.unwrap();
    let save = a
        .post(s.url(&format!(
            "/api/sessions/{}/slots/2/policy",
            created.session.id
        )))
        .bearer_auth(&created.owner_token)
        .send()
        .await
        .unwrap();
    assert_eq!(save.status(), 201);
    let saved: proto::api::SavedPolicy = save.json().await.unwrap();
    let file: Value = reqwest::get(s.url(&format!("/api/policies/{}", saved.policy.id)))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let upload = |c: &reqwest::Client| c.post(s.url("/api/policies")).json(&file).send();
    assert_eq!(upload(&a).await.unwrap().status(), 201);
    // 9.5 MiB taken of 12: the third policy is over, though the count (200) is not.
    let (status, e, retry) = error_of(upload(&a).await.unwrap()).await;
    assert_eq!(
        (status, e.code.as_str()),
        (429, "policy_quota"),
        "{}",
        e.message
    );
    assert!(
        e.message.contains("1 policies of up to 4.8 MiB")
            && e.message.contains("at most 12.0 MiB of policies an hour"),
        "{}",
        e.message
    );
    let retry: u64 = retry.unwrap().parse().unwrap();
    assert!((1..=3600).contains(&retry), "{retry}");
    // A job that would learn such a policy is counted the same, before it is queued.
    let job = json!({"scenario": big_invader(), "trials": 1, "epochs": 1,
                     "guards": {"kind": "apollonius"}});
    let (status, e, _) =
        error_of(a.post(s.url("/api/jobs")).json(&job).send().await.unwrap()).await;
    assert_eq!(
        (status, e.code.as_str()),
        (429, "policy_quota"),
        "{}",
        e.message
    );
    // Another address has its own bytes.
    let b = client_from([127, 0, 0, 3]);
    assert_eq!(upload(&b).await.unwrap().status(), 201);
    let h = health(&s).await;
    assert_eq!(h.limits.policy_bytes_per_hour, 12 * MIB);
    assert_eq!(h.stored.policies, 3);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn past_their_total_the_policies_nothing_uses_are_pruned_and_no_job_s() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let base = s.url("");
    let job = |body: Value| territory_tests::post_ok::<JobInfo>(&base, "/api/jobs", body);
    let done = |id: String| {
        let base = base.clone();
        async move {
            territory_tests::wait_for_job(&base, &id, 60, |j| j.status == JobStatus::Succeeded)
                .await
        }
    };
    // A job's policies, and three uploads of its learned invader.
    let learned = done(
        job(json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1}))
            .await
            .id,
    )
    .await;
    let all: Vec<proto::api::PolicyInfo> = reqwest::get(s.url("/api/policies"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let invader = all
        .iter()
        .find(|p| p.job.as_deref() == Some(learned.id.as_str()) && p.role == proto::Role::Invader)
        .expect("the job's invader")
        .id
        .clone();
    let file: Value = reqwest::get(s.url(&format!("/api/policies/{invader}")))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let mut uploads = Vec::new();
    for _ in 0..3 {
        let r = s.post("/api/policies", file.clone()).await;
        assert_eq!(r.status(), 201);
        let created: Value = r.json().await.unwrap();
        uploads.push(created["policies"][0]["id"].as_str().unwrap().to_owned());
    }
    // A saved slot, and a job that plays the first upload as its invader.
    let created: SessionCreated = territory_tests::post_ok(
        &base,
        "/api/sessions",
        json!({"scenario": "paper-two-guards", "slots": [
            {"kind": "human"}, {"kind": "apollonius"}, {"kind": "facl"}]}),
    )
    .await;
    let r = s
        .post_as(
            &format!("/api/sessions/{}/slots/2/policy", created.session.id),
            json!({}),
            &created.owner_token,
        )
        .await;
    let saved = r.json::<proto::api::SavedPolicy>().await.unwrap().policy.id;
    let playing = done(
        job(
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1,
                   "invader": {"kind": "facl", "policy": uploads[0], "learn": false}}),
        )
        .await
        .id,
    )
    .await;
    s.stop().await;
    // The same store with a total nothing fits in: what may go goes, at the next pass.
    let s = TestServer::start_with(dir.path(), |c| {
        c.policies_max_bytes = 1;
        c.prune_every = Duration::from_millis(100);
    })
    .await;
    let mut kept: Vec<String> = learned.policies.clone();
    kept.extend(playing.policies.iter().cloned());
    kept.push(uploads[0].clone());
    kept.sort();
    let deadline = Instant::now() + Duration::from_secs(10);
    let left = loop {
        let all: Vec<proto::api::PolicyInfo> = reqwest::get(s.url("/api/policies"))
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let mut ids: Vec<String> = all.into_iter().map(|p| p.id).collect();
        ids.sort();
        if ids == kept || Instant::now() > deadline {
            break ids;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(
        left,
        kept,
        "the jobs' policies and the upload a job plays stay; uploads {:?} and the saved {saved} go",
        &uploads[1..]
    );
    let h = health(&s).await;
    assert_eq!(h.limits.policies_max_bytes, 1);
    assert!(h.stored.policy_bytes > 0, "what stays is counted");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn what_a_job_will_store_counts_against_the_address_s_policy_quota() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| c.http.policies_per_hour = 5).await;
    // Two trials of three learners: six policies, over the five an hour.
    let (status, e, retry) = error_of(
        s.post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 2, "epochs": 1}),
        )
        .await,
    )
    .await;
    assert_eq!((status, e.code.as_str()), (429, "policy_quota"));
    assert!(retry.is_some());
    // One trial (three policies) fits; then two more do not.
    let r = s
        .post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1}),
        )
        .await;
    assert_eq!(r.status(), 201);
    let (status, e, _) = error_of(
        s.post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1}),
        )
        .await,
    )
    .await;
    assert_eq!((status, e.code.as_str()), (429, "policy_quota"));
    // Frozen guards store nothing for themselves: one learning invader fits what is left.
    let r = s
        .post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1, "guards": "apollonius"}),
        )
        .await;
    assert_eq!(r.status(), 201);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_job_listing_comes_a_page_at_a_time() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| c.jobs.threads = 0).await;
    let mut ids = Vec::new();
    for seed in 0..5 {
        let j: JobInfo = territory_tests::post_ok(
            &s.url(""),
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1, "seed": seed}),
        )
        .await;
        ids.push(j.id);
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    ids.reverse();
    let mut seen = Vec::new();
    let mut next = Some(s.url("/api/jobs?limit=2"));
    let mut pages = 0;
    while let Some(url) = next {
        let r = reqwest::get(&url).await.unwrap();
        assert_eq!(r.status(), 200);
        next = r
            .headers()
            .get("link")
            .and_then(|l| l.to_str().ok())
            .and_then(|l| l.strip_prefix('<'))
            .and_then(|l| l.split_once(">; rel=\"next\""))
            .map(|(path, _)| s.url(path));
        let page: Vec<JobInfo> = r.json().await.unwrap();
        assert!(page.len() <= 2);
        seen.extend(page.into_iter().map(|j| j.id));
        pages += 1;
        assert!(pages < 10);
    }
    assert_eq!(seen, ids, "every job once, newest first");
    // The default page is bounded too; bad values name the parameter.
    let all: Vec<JobInfo> = reqwest::get(s.url("/api/jobs"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(all.len(), 5);
    for q in ["limit=0", "limit=1001", "limit=x", "before=j-nope"] {
        let (status, e, _) = error_of(
            reqwest::get(s.url(&format!("/api/jobs?{q}")))
                .await
                .unwrap(),
        )
        .await;
        assert_eq!(
            (status, e.code.as_str()),
            (400, "bad_query"),
            "{q}: {}",
            e.message
        );
    }
    s.stop().await;
}

/// Reads a job's event stream until it ends (or `secs` pass): its events, as (name, data).
async fn job_events(s: &TestServer, id: &str, secs: u64) -> Vec<(String, Value)> {
    let mut r = reqwest::get(s.url(&format!("/api/jobs/{id}/events")))
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let (mut text, mut events) = (String::new(), Vec::new());
    let end = Instant::now() + Duration::from_secs(secs);
    while let Some(left) = end.checked_duration_since(Instant::now()) {
        match tokio::time::timeout(left, r.chunk()).await {
            Ok(Ok(Some(chunk))) => text.push_str(&String::from_utf8_lossy(&chunk)),
            _ => break,
        }
        while let Some((event, rest)) = text.split_once("\n\n") {
            let (mut name, mut data) = (String::new(), String::new());
            for line in event.lines() {
                if let Some(n) = line.strip_prefix("event:") {
                    name = n.trim().to_owned();
                } else if let Some(d) = line.strip_prefix("data:") {
                    data.push_str(d.trim_start());
                }
            }
            if !data.is_empty() {
                events.push((name, serde_json::from_str(&data).unwrap()));
            }
            text = rest.to_owned();
        }
    }
    events
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn job_events_send_what_changed_and_streams_per_address_are_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| c.http.max_event_streams_per_address = 2).await;
    let job: JobInfo = territory_tests::post_ok(
        &s.url(""),
        "/api/jobs",
        json!({"scenario": "paper-two-guards", "trials": 2, "epochs": 1500, "seed": 2}),
    )
    .await;
    let events = job_events(&s, &job.id, 60).await;
    let curves: Vec<proto::api::JobCurve> = events
        .iter()
        .filter(|(n, _)| n == "curve")
        .map(|(_, d)| serde_json::from_value(d.clone()).unwrap())
        .collect();
    let jobs = events.iter().filter(|(n, _)| n == "job").count();
    assert!(curves.len() >= 3, "{} curve events", curves.len());
    // Patches merged in order give the stored curve exactly.
    let (mut mean, mut stderr) = (Vec::<f64>::new(), Vec::<f64>::new());
    let mut sent = 0;
    for c in &curves {
        mean.resize(c.epochs.max(mean.len()), f64::NAN);
        stderr.resize(mean.len(), f64::NAN);
        mean[c.first..c.first + c.mean.len()].copy_from_slice(&c.mean);
        stderr[c.first..c.first + c.stderr.len()].copy_from_slice(&c.stderr);
        sent += c.mean.len();
    }
    let whole: proto::api::JobCurve =
        reqwest::get(s.url(&format!("/api/jobs/{}/curve?points=10000", job.id)))
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
    assert_eq!(whole.stride, 1);
    assert_eq!(mean.len(), 1500);
    for k in 0..1500 {
        assert_eq!(mean[k].to_bits(), whole.mean[k].to_bits(), "epoch {k}");
        assert_eq!(stderr[k].to_bits(), whole.stderr[k].to_bits(), "epoch {k}");
    }
    // Each event sends what changed since the one before, not the curve again: its patch
    // starts at the first epoch whose value it changes (or at the curve's old end). How much
    // that saves depends on how the trials' epochs interleave with the events (with one job
    // thread, a second trial changes the mean from epoch 0 on), so the saving is printed and
    // what is checked is that no patch resends an epoch it does not change.
    let resent: usize = curves.iter().map(|c| c.epochs).sum();
    eprintln!(
        "{} curve events, {jobs} job events: {sent} points sent, {resent} if each had resent the curve",
        curves.len()
    );
    let mut seen: Vec<(u64, u64)> = Vec::new();
    for (i, c) in curves.iter().enumerate() {
        let first = c.first;
        if first < seen.len() {
            let old = seen[first];
            let new = (c.mean[0].to_bits(), c.stderr[0].to_bits());
            assert_ne!(old, new, "curve event {i} resends epoch {first} unchanged");
        }
        seen.resize(c.epochs.max(seen.len()), (u64::MAX, u64::MAX));
        for (k, (m, e)) in c.mean.iter().zip(&c.stderr).enumerate() {
            seen[first + k] = (m.to_bits(), e.to_bits());
        }
    }
    assert!(sent <= resent, "{sent} points sent against {resent}");
    // The cap on streams per address, while a job runs (a finished job's stream ends by
    // itself, giving its place back): a third stream is refused, naming it.
    let long: JobInfo = territory_tests::post_ok(
        &s.url(""),
        "/api/jobs",
        json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 20000}),
    )
    .await;
    let hold = || reqwest::get(s.url(&format!("/api/jobs/{}/events", long.id)));
    let (a, b) = (hold().await.unwrap(), hold().await.unwrap());
    assert_eq!((a.status().as_u16(), b.status().as_u16()), (200, 200));
    let (status, e, retry) = error_of(hold().await.unwrap()).await;
    assert_eq!((status, e.code.as_str()), (429, "too_many_event_streams"));
    assert!(retry.is_some());
    // Closed streams give their places back.
    drop((a, b));
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let r = hold().await.unwrap();
        if r.status() == 200 {
            break;
        }
        assert!(Instant::now() < deadline, "the places never came back");
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    s.post_as(
        &format!("/api/jobs/{}/cancel", long.id),
        json!({}),
        long.owner_token.as_deref().unwrap(),
    )
    .await;
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_curve_comes_as_a_range_thinned_to_a_number_of_points() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let job: JobInfo = territory_tests::post_ok(
        &s.url(""),
        "/api/jobs",
        json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 40, "seed": 2}),
    )
    .await;
    territory_tests::wait_for_job(&s.url(""), &job.id, 30, |j| j.status.is_final()).await;
    let curve = |q: &str| {
        let url = s.url(&format!("/api/jobs/{}/curve{q}", job.id));
        async move { reqwest::get(url).await.unwrap() }
    };
    let whole: proto::api::JobCurve = curve("").await.json().await.unwrap();
    assert_eq!(
        (whole.mean.len(), whole.first, whole.stride, whole.epochs),
        (40, 0, 1, 40)
    );
    let part: proto::api::JobCurve = curve("?from=10&to=30&points=5").await.json().await.unwrap();
    assert_eq!((part.first, part.stride, part.epochs), (10, 4, 40));
    assert_eq!(part.mean, [10, 14, 18, 22, 26].map(|k| whole.mean[k]));
    for q in ["?points=0x", "?from=-1", "?points=10001"] {
        let (status, e, _) = error_of(curve(q).await).await;
        assert_eq!((status, e.code.as_str()), (400, "bad_query"), "{q}");
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn games_are_kept_by_bytes_and_long_recordings_at_a_bounded_size() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| {
        c.sessions.max_recording_points = 3000;
        c.sessions.machine_games_per_minute = 100;
        c.retention.max_bytes = 200_000;
        c.prune_every = Duration::from_millis(100);
    })
    .await;
    // Machine games of the paper at speed 100: each stored at most 1000 frames of 3 players.
    let mut ids = Vec::new();
    for _ in 0..6 {
        let c = fast_bot_session(&s).await;
        ids.push(c.session.id);
    }
    for id in &ids {
        ended(&s, id, 1).await;
    }
    tokio::time::sleep(Duration::from_millis(600)).await;
    let games: Vec<proto::api::GameInfo> = reqwest::get(s.url("/api/games?limit=100"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let mut bytes = 0;
    for g in &games {
        let r = reqwest::get(s.url(&format!("/api/games/{}", g.id)))
            .await
            .unwrap();
        let text = r.text().await.unwrap();
        bytes += text.len();
        let rec: proto::api::GameRecord = serde_json::from_str(&text).unwrap();
        let frames = rec.trajectory.frames.len();
        assert!(frames * 3 <= 3000 + 3, "{frames} frames");
        // The replay's step says how far apart they are: the game's length is kept.
        let span = (frames - 1) as f64 * rec.trajectory.dt;
        assert!(
            (span - rec.info.time).abs() <= rec.trajectory.dt + 1e-9,
            "{frames} frames of {} s for a game of {} s",
            rec.trajectory.dt,
            rec.info.time
        );
    }
    assert!(!games.is_empty());
    assert!(
        games.len() < ids.len(),
        "{} of {} games kept",
        games.len(),
        ids.len()
    );
    assert!(bytes <= 200_000 + 20_000, "{bytes} bytes kept");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_says_degraded_while_writes_are_refused_and_deletes_still_work() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let sc = territory::game::Scenario::new(territory::game::builtin("paper-two-guards").unwrap())
        .unwrap();
    let p = territory::facl::FaclPolicy::zeros(&sc, 0).to_proto(0);
    let file = json!({"format": "territory-policy", "version": 1, "scenario": "paper-two-guards", "players": [p]});
    let up: proto::api::PoliciesCreated = s
        .post("/api/policies", file.clone())
        .await
        .json()
        .await
        .unwrap();
    let h = health(&s).await;
    assert_eq!((h.status.as_str(), h.reason.as_deref()), ("ok", None));
    // As if the disk were full: the same data directory with a reserve beyond every byte free.
    s.stop().await;
    let s = TestServer::start_with(dir.path(), |c| c.min_free = u64::MAX / 2).await;
    let h = health(&s).await;
    assert_eq!(h.status, "degraded");
    assert!(
        h.reason.as_deref().is_some_and(|r| r.contains("refused")),
        "{h:?}"
    );
    let (status, e, _) = error_of(s.post("/api/policies", file).await).await;
    assert_eq!((status, e.code.as_str()), (507, "insufficient_storage"));
    // Deleting is how space comes back: it still works.
    let r = s
        .delete_as(
            &format!("/api/policies/{}", up.policies[0].id),
            &up.owner_token,
        )
        .await;
    assert_eq!(r.status(), 204);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_foreign_host_is_refused_for_rest_and_websocket_alike() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| {
        c.http.allowed_hosts = territory::http::hosts::AllowedHosts::from_config(
            &[],
            None,
            "127.0.0.1:0".parse().unwrap(),
        );
    })
    .await;
    let created = fast_bot_session(&s).await;
    let port = s.addr.port();
    // A page of evil.example whose name points at 127.0.0.1 (DNS rebinding) sends its own Host,
    // and an Origin that matches it.
    let (text, _) = raw(
        s.addr,
        format!(
            "GET /api/sessions HTTP/1.1\r\nHost: evil.example:{port}\r\nConnection: close\r\n\r\n"
        )
        .as_bytes(),
        Duration::from_secs(2),
    )
    .await;
    assert!(text.starts_with("HTTP/1.1 403"), "{text}");
    assert!(text.contains("host_not_allowed"), "{text}");
    assert!(
        text.to_ascii_lowercase()
            .contains("x-content-type-options: nosniff"),
        "{text}"
    );
    let mut req = tokio_tungstenite::tungstenite::client::IntoClientRequest::into_client_request(
        s.ws_url(&created.ws_path),
    )
    .unwrap();
    req.headers_mut()
        .insert("host", format!("evil.example:{port}").parse().unwrap());
    req.headers_mut().insert(
        "origin",
        format!("http://evil.example:{port}").parse().unwrap(),
    );
    let (status, code) = territory_tests::ws_refusal(req).await;
    assert_eq!((status, code.as_str()), (403, "host_not_allowed"));
    // The names a browser may use for this server are answered.
    for host in [format!("127.0.0.1:{port}"), format!("localhost:{port}")] {
        let (text, _) = raw(
            s.addr,
            format!("GET /health HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n").as_bytes(),
            Duration::from_secs(2),
        )
        .await;
        assert!(text.starts_with("HTTP/1.1 200"), "{host}: {text}");
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_host_that_is_no_host_and_port_is_400_even_where_any_host_is_answered() {
    let dir = tempfile::tempdir().unwrap();
    // No allow-list: every well-formed Host is answered.
    let s = TestServer::start_with(dir.path(), |c| c.http.allowed_hosts = None).await;
    for (host, says) in [
        ("[::1", "close with ']'"),
        ("localhost:99999", "not a port"),
        ("a b", "not a host name"),
    ] {
        let (text, _) = raw(
            s.addr,
            format!("GET /health HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n").as_bytes(),
            Duration::from_secs(2),
        )
        .await;
        assert!(text.starts_with("HTTP/1.1 400"), "{host}: {text}");
        assert!(
            text.contains("bad_host") && text.contains(says),
            "{host}: {text}"
        );
    }
    let (text, _) = raw(
        s.addr,
        b"GET /health HTTP/1.1\r\nHost: games.example.org:8443\r\nConnection: close\r\n\r\n",
        Duration::from_secs(2),
    )
    .await;
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    s.stop().await;
}
