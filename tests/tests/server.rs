//! The server end to end: REST with reqwest, the session WebSocket with tokio-tungstenite,
//! against a server on 127.0.0.1:0 in this process.

use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use proto::api::{
    ErrorBody, GameInfo, GameRecord, JobInfo, JobStatus, PolicyInfo, SessionCreated, SessionInfo,
};
use proto::ws::ServerMessage;
use serde_json::{Value, json};
use territory_tests::TestServer;
use tokio_tungstenite::tungstenite::Message;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn get_json<T: serde::de::DeserializeOwned>(s: &TestServer, path: &str) -> T {
    let r = reqwest::get(s.url(path)).await.unwrap();
    assert!(r.status().is_success(), "GET {path}: {}", r.status());
    r.json().await.unwrap()
}

async fn error_of(r: reqwest::Response) -> (u16, ErrorBody) {
    let status = r.status().as_u16();
    (status, r.json().await.expect("errors have a JSON body"))
}

async fn connect(s: &TestServer, path: &str) -> Ws {
    tokio_tungstenite::connect_async(s.ws_url(path))
        .await
        .expect("websocket connects")
        .0
}

/// The next server message, skipping pings; `None` when the socket closed.
async fn next(ws: &mut Ws) -> Option<ServerMessage> {
    loop {
        match tokio::time::timeout(Duration::from_secs(30), ws.next())
            .await
            .expect("a message within 30 s")?
        {
            Ok(Message::Text(t)) => {
                return Some(serde_json::from_str(t.as_str()).expect("server messages parse"));
            }
            Ok(Message::Close(_)) | Err(_) => return None,
            Ok(_) => continue,
        }
    }
}

async fn send(ws: &mut Ws, v: Value) {
    ws.send(Message::Text(v.to_string().into())).await.unwrap();
}

async fn human_session(s: &TestServer, countdown: f64) -> SessionCreated {
    let r = s
        .post(
            "/api/sessions",
            json!({"scenario": "paper-two-guards", "countdown": countdown}),
        )
        .await;
    assert_eq!(r.status(), 201);
    r.json().await.unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_human_steering_at_the_territory_is_captured_by_optimal_guards() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let created = human_session(&s, 0.5).await;
    let token = &created.tokens[0];
    assert_eq!(token.slot, 2);
    assert_eq!(token.token.len(), 32, "128 bits in hex");
    let mut ws = connect(&s, &format!("{}?token={}", created.ws_path, token.token)).await;
    send(&mut ws, json!({"type": "hello", "protocol": 1})).await;
    let Some(ServerMessage::Welcome(w)) = next(&mut ws).await else {
        panic!("welcome first")
    };
    assert_eq!(w.protocol, 1);
    assert!(matches!(w.you, proto::ws::Identity::Player { slot: 2, .. }));
    // The countdown starts when this connection takes the slot: the welcome may already say so.
    let mut saw_countdown = w.status == proto::api::SessionStatus::Countdown;
    let ended = loop {
        match next(&mut ws).await.expect("the session runs to its end") {
            ServerMessage::State(st) => {
                let me = st.players[2];
                let heading = (8.0 - me.y).atan2(22.0 - me.x);
                send(&mut ws, json!({"type": "input", "heading": heading})).await;
            }
            ServerMessage::Status(st) => {
                saw_countdown |= st.status == proto::api::SessionStatus::Countdown
            }
            ServerMessage::Ended(e) => break e,
            other => panic!("unexpected {other:?}"),
        }
    };
    assert!(saw_countdown);
    // Straight at the territory against optimal guards is a capture (territory eval --invader
    // straight: 5.674 after 11.98 s); the bot steers from states up to a tick old, so allow 0.3.
    assert_eq!(ended.outcome, proto::Outcome::Captured);
    assert!((ended.payoff - 5.674).abs() < 0.3, "{ended:?}");
    assert!((ended.optimal_payoff - 5.173).abs() < 1e-3);
    let game = ended.game.expect("the game is stored");
    let rec: GameRecord = get_json(&s, &format!("/api/games/{game}")).await;
    assert_eq!(rec.info.outcome, proto::Outcome::Captured);
    assert_eq!(rec.trajectory.frames.len() as u64, rec.info.steps + 1);
    let games: Vec<GameInfo> = get_json(&s, "/api/games").await;
    assert!(games.iter().any(|g| g.id == game));
    // A rematch starts again from the test starts.
    send(&mut ws, json!({"type": "rematch"})).await;
    loop {
        if let Some(ServerMessage::State(st)) = next(&mut ws).await
            && st.tick == 0
        {
            assert_eq!((st.players[2].x, st.players[2].y), (5.0, 25.0));
            break;
        }
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_spectator_gets_100_states_per_second_and_cannot_steer() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    // A machine-only session runs at once, in real time.
    let r = s.post("/api/sessions", json!({"scenario": "paper-two-guards", "slots": [{"kind": "apollonius"}, {"kind": "apollonius"}, {"kind": "straight"}]})).await;
    let created: SessionCreated = r.json().await.unwrap();
    assert!(created.tokens.is_empty());
    let mut ws = connect(&s, &created.ws_path).await;
    let Some(ServerMessage::Welcome(w)) = next(&mut ws).await else {
        panic!("welcome first")
    };
    assert_eq!(w.you, proto::ws::Identity::Spectator);
    send(&mut ws, json!({"type": "input", "heading": 1.0})).await;
    let start = Instant::now();
    let (mut states, mut refused) = (0, false);
    while start.elapsed() < Duration::from_secs(2) {
        match tokio::time::timeout(Duration::from_millis(100), ws.next()).await {
            Ok(Some(Ok(Message::Text(t)))) => {
                match serde_json::from_str::<ServerMessage>(t.as_str()).unwrap() {
                    ServerMessage::State(_) => states += 1,
                    ServerMessage::Error(e) => refused |= e.code == "not_a_player",
                    _ => {}
                }
            }
            Ok(Some(Ok(_))) | Err(_) => {}
            Ok(_) => panic!("socket closed"),
        }
    }
    assert!(states >= 190, "{states} states in 2 s");
    assert!(refused, "a spectator's input is refused");
    s.stop().await;
}

/// The states of `n` ticks a connection gets, by tick, from the first for which `from` holds
/// (what came before, queued before a change of view, is skipped): JSON text parsed, binary
/// frames decoded (`proto::frame`), each with whether it came binary.
async fn states_by_tick(
    ws: &mut Ws,
    n: usize,
    from: impl Fn(bool, &proto::ws::StateMessage) -> bool,
) -> std::collections::BTreeMap<u64, (bool, proto::ws::StateMessage)> {
    let mut got = std::collections::BTreeMap::new();
    let mut started = false;
    let mut keep =
        |got: &mut std::collections::BTreeMap<_, _>, binary, st: proto::ws::StateMessage| {
            started |= from(binary, &st);
            if started {
                got.insert(st.tick, (binary, st));
            }
        };
    while got.len() < n {
        let m = tokio::time::timeout(Duration::from_secs(30), ws.next())
            .await
            .expect("a message within 30 s")
            .expect("the socket stays open")
            .unwrap();
        match m {
            Message::Text(t) => {
                if let ServerMessage::State(st) = serde_json::from_str(t.as_str()).unwrap() {
                    keep(&mut got, false, st);
                }
            }
            Message::Binary(b) => {
                let st = proto::frame::decode(&b).expect("a binary frame is a state");
                keep(&mut got, true, st);
            }
            _ => {}
        }
    }
    got
}

/// Protocol 2 (docs/protocol.md): after `hello` with 2 a connection gets its states as binary
/// frames, which say what the JSON states of a protocol 1 connection say at the same ticks (as
/// sent: rounded to f32), with and without the overlay; `hello` with 1 turns JSON back on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn protocol_2_sends_states_as_binary_frames_that_say_what_json_says() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    // A long game: optimal guards against an invader at the far corner.
    let r = s.post("/api/sessions", json!({"scenario": "paper-two-guards", "slots": [{"kind": "apollonius"}, {"kind": "apollonius"}, {"kind": "straight"}]})).await;
    let created: SessionCreated = r.json().await.unwrap();
    let mut json_ws = connect(&s, &created.ws_path).await;
    let mut bin_ws = connect(&s, &created.ws_path).await;
    for ws in [&mut json_ws, &mut bin_ws] {
        let Some(ServerMessage::Welcome(w)) = next(ws).await else {
            panic!("welcome first")
        };
        assert_eq!((w.protocol, w.protocols.as_slice()), (1, &[1, 2][..]));
    }
    send(&mut bin_ws, json!({"type": "hello", "protocol": 2})).await;
    for overlay in [false, true] {
        if overlay {
            for ws in [&mut json_ws, &mut bin_ws] {
                send(ws, json!({"type": "overlay", "enabled": true})).await;
            }
        }
        // From the first state in the new view on, every one is in it.
        let wanted = |st: &proto::ws::StateMessage| st.overlay.is_some() == overlay;
        let bin = states_by_tick(&mut bin_ws, 60, |b, st| b && wanted(st)).await;
        let text = states_by_tick(&mut json_ws, 80, |_, st| wanted(st)).await;
        let mut compared = 0;
        for (tick, (binary, st)) in &bin {
            assert!(binary, "tick {tick}: a binary frame once protocol 2 is on");
            assert_eq!(st.overlay.is_some(), overlay, "tick {tick}");
            if let Some((false, json)) = text.get(tick)
                && json.overlay.is_some() == overlay
            {
                assert_eq!(st, &proto::frame::as_sent(json), "tick {tick}");
                compared += 1;
            }
        }
        assert!(
            compared >= 30,
            "{compared} ticks compared (overlay {overlay})"
        );
    }
    send(&mut bin_ws, json!({"type": "hello", "protocol": 1})).await;
    let back = states_by_tick(&mut bin_ws, 30, |b, _| !b).await;
    assert!(back.values().all(|(binary, _)| !binary), "JSON again");
    s.stop().await;
}

/// The status and error code of a refused WebSocket upgrade of `path`.
async fn refused(s: &TestServer, path: &str) -> (u16, String) {
    territory_tests::ws_refusal(s.ws_url(path)).await
}

/// Connects with a slot token and returns the socket and the `reconnect` token of its welcome.
async fn take_slot(s: &TestServer, ws_path: &str, token: &str) -> (Ws, String) {
    welcomed(connect(s, &format!("{ws_path}?token={token}")).await).await
}

/// Reads a player's welcome and returns the socket and the welcome's `reconnect` token.
async fn welcomed(mut ws: Ws) -> (Ws, String) {
    match next(&mut ws).await {
        Some(ServerMessage::Welcome(w)) => {
            let next = w
                .reconnect
                .expect("a player's welcome carries a reconnect token");
            assert_eq!(next.len(), 32, "128 bits in hex");
            (ws, next)
        }
        other => panic!("expected welcome, got {other:?}"),
    }
}

/// Connects with `token` once the server has noticed that the slot's last connection closed.
async fn retake_slot(s: &TestServer, ws_path: &str, token: &str) -> (Ws, String) {
    let deadline = Instant::now() + Duration::from_secs(5);
    let url = format!("{ws_path}?token={token}");
    loop {
        match tokio_tungstenite::connect_async(s.ws_url(&url)).await {
            Ok((ws, _)) => return welcomed(ws).await,
            Err(tokio_tungstenite::tungstenite::Error::Http(r))
                if r.status() == 409 && Instant::now() < deadline =>
            {
                tokio::time::sleep(Duration::from_millis(50)).await
            }
            Err(e) => panic!("the token did not reclaim its slot: {e}"),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tokens_control_exactly_one_slot() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let created = human_session(&s, 3.0).await;
    let path = &created.ws_path;
    let t0 = &created.tokens[0].token;
    assert_eq!(
        refused(
            &s,
            &format!("{path}?token=00112233445566778899aabbccddeeff")
        )
        .await,
        (403, "bad_token".into())
    );
    let (first, t1) = take_slot(&s, path, t0).await;
    assert_ne!(&t1, t0);
    // A second connection for the slot is refused, whichever token it brings.
    assert_eq!(
        refused(&s, &format!("{path}?token={t1}")).await,
        (409, "slot_taken".into())
    );
    assert_eq!(
        refused(&s, &format!("{path}?token={t0}")).await,
        (403, "token_used".into())
    );
    let info: SessionInfo = get_json(&s, &format!("/api/sessions/{}", created.session.id)).await;
    assert_eq!(info.slots[2].connected, Some(true));
    // A lost connection frees the slot; the token of its welcome reclaims it, once.
    drop(first);
    let (again, t2) = retake_slot(&s, path, &t1).await;
    assert_ne!(t2, t1);
    drop(again);
    assert_eq!(
        refused(&s, &format!("{path}?token={t1}")).await,
        (403, "token_used".into())
    );
    let (_third, _t3) = retake_slot(&s, path, &t2).await;
    // Another session's token is no good here.
    let other = human_session(&s, 3.0).await;
    assert_eq!(
        refused(&s, &format!("{path}?token={}", other.tokens[0].token)).await,
        (403, "bad_token".into())
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slot_left_longer_than_the_reclaim_window_is_given_up() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| {
        c.sessions.reclaim = Duration::from_millis(500)
    })
    .await;
    let created = human_session(&s, 3.0).await;
    let path = &created.ws_path;
    let (first, t1) = take_slot(&s, path, &created.tokens[0].token).await;
    drop(first);
    // Within the window the token reclaims the slot (the close takes a moment to be noticed).
    let (again, t2) = retake_slot(&s, path, &t1).await;
    drop(again);
    // Once the server has seen the close, the window runs out and the token is refused.
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let info: SessionInfo =
            get_json(&s, &format!("/api/sessions/{}", created.session.id)).await;
        if info.slots[2].connected == Some(false) {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the close was not noticed in 5 s"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    tokio::time::sleep(Duration::from_millis(600)).await;
    assert_eq!(
        refused(&s, &format!("{path}?token={t2}")).await,
        (410, "token_expired".into())
    );
    s.stop().await;
}

/// A rematch too soon is the same mistake over the WebSocket and over REST, and gets the same
/// code from both.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rematch_too_soon_has_one_code_over_the_websocket_and_rest() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| {
        c.sessions.rematch_rate = 0.01;
        c.sessions.rematch_burst = 1.0;
    })
    .await;
    // Games of a fifth of a second, each ended by the time limit.
    let mut scenario: Value = get_json(&s, "/api/scenarios/paper-two-guards").await;
    scenario["time_limit"] = json!(0.2);
    let r = s
        .post(
            "/api/sessions",
            json!({"scenario": scenario, "countdown": 0.0}),
        )
        .await;
    assert_eq!(r.status(), 201);
    let created: SessionCreated = r.json().await.unwrap();
    let mut ws = connect(
        &s,
        &format!("{}?token={}", created.ws_path, created.tokens[0].token),
    )
    .await;
    let mut codes = vec![];
    // The first rematch spends the burst, the second is refused.
    while codes.len() < 2 {
        match next(&mut ws).await.expect("the connection stays open") {
            ServerMessage::Ended(_) => send(&mut ws, json!({"type": "rematch"})).await,
            ServerMessage::Error(e) => codes.push(e.code),
            _ => {}
        }
        if codes.len() == 1 {
            let path = format!("/api/sessions/{}/rematch", created.session.id);
            let r = s.post_as(&path, json!({}), &created.owner_token).await;
            let (status, e, _) = territory_tests::error_of(r).await;
            assert_eq!(status, 429);
            codes.push(e.code);
        }
    }
    assert_eq!(codes, ["rematch_rate", "rematch_rate"]);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_websocket_messages_get_errors_and_the_session_carries_on() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let created = human_session(&s, 0.0).await;
    let mut ws = connect(
        &s,
        &format!("{}?token={}", created.ws_path, created.tokens[0].token),
    )
    .await;
    assert!(matches!(
        next(&mut ws).await,
        Some(ServerMessage::Welcome(_))
    ));
    let cases = [
        ("{not json", "malformed"),
        (r#"{"type":"teleport","x":1}"#, "unknown_type"),
        (r#"{"type":"input","heading":"NaN"}"#, "non_finite"),
        (r#"{"type":"input","heading":1e999}"#, "non_finite"),
        (r#"{"type":"rematch"}"#, "not_ended"),
    ];
    for (text, code) in cases {
        ws.send(Message::Text(text.into())).await.unwrap();
        let got = loop {
            match next(&mut ws).await.expect("the connection stays open") {
                ServerMessage::Error(e) => break e,
                _ => continue,
            }
        };
        assert_eq!(got.code, code, "{text}: {}", got.message);
    }
    // Still steering and receiving states after all that.
    send(&mut ws, json!({"type": "input", "heading": -1.0})).await;
    let mut turned = false;
    for _ in 0..200 {
        if let Some(ServerMessage::State(st)) = next(&mut ws).await
            && st.players[2].heading < -0.05
        {
            turned = true;
            break;
        }
    }
    assert!(turned, "the input was applied");
    // A client speaking another protocol version is closed.
    send(&mut ws, json!({"type": "hello", "protocol": 99})).await;
    let mut closed = false;
    for _ in 0..400 {
        match next(&mut ws).await {
            Some(ServerMessage::Error(e)) => assert_eq!(e.code, "protocol_version"),
            Some(_) => continue,
            None => {
                closed = true;
                break;
            }
        }
    }
    assert!(closed);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rest_errors_are_precise() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let c = reqwest::Client::new();
    let r = c
        .post(s.url("/api/sessions"))
        .header("content-type", "application/json")
        .body("{\"scenario\":")
        .send()
        .await
        .unwrap();
    assert_eq!(error_of(r).await.1.code, "malformed_json");
    let r = c
        .post(s.url("/api/sessions"))
        .body("scenario=paper")
        .send()
        .await
        .unwrap();
    assert_eq!(
        error_of(r).await,
        (
            415,
            error_of(c.post(s.url("/api/jobs")).body("x").send().await.unwrap())
                .await
                .1
        )
    );
    let (status, e) = error_of(
        s.post(
            "/api/sessions",
            json!({"scenario": "paper-two-guards", "slots": "all"}),
        )
        .await,
    )
    .await;
    assert_eq!((status, e.code.as_str()), (422, "invalid_body"));
    assert!(e.message.contains("slots"), "{}", e.message);
    let mut spec: Value = get_json(&s, "/api/scenarios/paper-two-guards").await;
    spec["players"][1]["speed"] = json!(-1.0);
    let (status, e) = error_of(s.post("/api/sessions", json!({"scenario": spec})).await).await;
    assert_eq!((status, e.code.as_str()), (400, "invalid_scenario"));
    assert!(e.message.contains("players[1].speed"), "{}", e.message);
    let (status, e) = error_of(
        s.post("/api/sessions", json!({"scenario": "nowhere"}))
            .await,
    )
    .await;
    assert_eq!(status, 404);
    assert!(e.message.contains("paper-two-guards"));
    let (status, _) = error_of(
        s.post(
            "/api/sessions",
            json!({"scenario": "paper-two-guards", "slots": [{"kind": "human"}]}),
        )
        .await,
    )
    .await;
    assert_eq!(status, 400);
    let (status, e) = error_of(s.post("/api/sessions", json!({"scenario": "paper-two-guards",
        "slots": [{"kind": "facl", "policy": "p-missing"}, {"kind": "apollonius"}, {"kind": "human"}]})).await).await;
    assert_eq!((status, e.code.as_str()), (404, "not_found"));
    for path in [
        "/api/sessions/s-nope",
        "/api/jobs/j-nope",
        "/api/policies/p-nope",
        "/api/games/g-nope",
        "/api/nothing-here",
    ] {
        let (status, e) = error_of(reqwest::get(s.url(path)).await.unwrap()).await;
        assert_eq!((status, e.code.as_str()), (404, "not_found"), "{path}");
    }
    let (status, _) = error_of(s.post("/api/jobs/j-nope/cancel", json!({})).await).await;
    assert_eq!(status, 404);
    let (status, e) = error_of(
        s.post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "overrides": ["facl.gamma=7"]}),
        )
        .await,
    )
    .await;
    assert_eq!((status, e.code.as_str()), (400, "invalid_scenario"));
    assert!(e.message.contains("facl.gamma"));
    assert_eq!(
        refused(&s, "/api/sessions/s-nope/ws").await,
        (404, "not_found".into())
    );
    // An oversized body is refused before it is parsed.
    let big = "x".repeat(300 * 1024);
    let r = c
        .post(s.url("/api/sessions"))
        .header("content-type", "application/json")
        .body(format!("\"{big}\""))
        .send()
        .await
        .unwrap();
    assert_eq!(error_of(r).await.0, 413);
    // The server is fine afterwards.
    let h: Value = get_json(&s, "/health").await;
    assert_eq!(h["status"], "ok");
    let doc: Value = get_json(&s, "/api/openapi.json").await;
    assert!(doc["paths"]["/api/sessions"]["post"].is_object());
    assert!(doc["components"]["schemas"]["ScenarioSpec"].is_object());
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_trained_policy_guards_a_session_and_everything_survives_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    // Progress is streamed while the job runs.
    let r = s
        .post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 2, "epochs": 60, "seed": 5}),
        )
        .await;
    let job: JobInfo = r.json().await.unwrap();
    let events = reqwest::get(s.url(&format!("/api/jobs/{}/events", job.id)))
        .await
        .unwrap();
    assert_eq!(events.headers()["content-type"], "text/event-stream");
    let body = tokio::time::timeout(Duration::from_secs(60), events.text())
        .await
        .expect("the stream ends with the job")
        .unwrap();
    assert!(
        body.contains("event: job") && body.contains("event: curve"),
        "{body}"
    );
    assert!(body.contains("\"status\":\"succeeded\""));
    let job: JobInfo = get_json(&s, &format!("/api/jobs/{}", job.id)).await;
    assert_eq!(job.status, JobStatus::Succeeded);
    assert_eq!(job.progress.epochs_done, 120);
    assert_eq!(job.policies.len(), 6, "3 players x 2 trials");
    let summary = job.summary.clone().unwrap();
    assert!((summary.optimal_payoff - 5.173).abs() < 1e-3);
    let curve: Value = get_json(&s, &format!("/api/jobs/{}/curve", job.id)).await;
    assert_eq!(curve["mean"].as_array().unwrap().len(), 60);
    let png = reqwest::get(s.url(&format!("/api/jobs/{}/plots/payoff.png", job.id)))
        .await
        .unwrap()
        .bytes()
        .await
        .unwrap();
    assert!(png.starts_with(b"\x89PNG"));
    let policies: Vec<PolicyInfo> = get_json(&s, "/api/policies").await;
    let guards: Vec<&PolicyInfo> = policies
        .iter()
        .filter(|p| {
            p.job.as_deref() == Some(job.id.as_str())
                && p.trial == Some(0)
                && p.role == proto::Role::Guard
        })
        .collect();
    assert_eq!(guards.len(), 2);
    // The download is a policy file the CLI reads; uploading it makes a new policy.
    let file: proto::PolicyFile = get_json(&s, &format!("/api/policies/{}", guards[0].id)).await;
    assert_eq!(file.players[0].actor.len(), 490);
    let up = s
        .post("/api/policies", serde_json::to_value(&file).unwrap())
        .await;
    assert_eq!(up.status(), 201);
    let up: proto::api::PoliciesCreated = up.json().await.unwrap();
    let r = s
        .delete_as(
            &format!("/api/policies/{}", up.policies[0].id),
            &up.owner_token,
        )
        .await;
    assert_eq!(r.status(), 204);
    // Learned guards against an optimal invader, faster than real time.
    let r = s.post("/api/sessions", json!({"scenario": "paper-two-guards", "speed": 20.0, "slots": [
        {"kind": "facl", "policy": guards[0].id}, {"kind": "facl", "policy": guards[1].id, "learn": true}, {"kind": "apollonius"}]})).await;
    assert_eq!(r.status(), 201);
    let created: SessionCreated = r.json().await.unwrap();
    let mut ws = connect(&s, &created.ws_path).await;
    let ended = loop {
        match next(&mut ws).await.expect("runs to the end") {
            ServerMessage::Ended(e) => break e,
            _ => continue,
        }
    };
    let game = ended.game.unwrap();
    // The learning slot's policy can be kept.
    let r = s
        .post_as(
            &format!("/api/sessions/{}/slots/1/policy", created.session.id),
            json!({}),
            &created.owner_token,
        )
        .await;
    assert_eq!(r.status(), 201);
    let saved: proto::api::SavedPolicy = r.json().await.unwrap();
    assert_eq!(saved.policy.parent.as_deref(), Some(guards[1].id.as_str()));
    let r = s
        .post_as(
            &format!("/api/sessions/{}/slots/2/policy", created.session.id),
            json!({}),
            &created.owner_token,
        )
        .await;
    assert_eq!(error_of(r).await.1.code, "not_facl");
    // Cancel a long job.
    let r = s
        .post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 20000, "seed": 1}),
        )
        .await;
    let long: JobInfo = r.json().await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while get_json::<JobInfo>(&s, &format!("/api/jobs/{}", long.id))
        .await
        .status
        != JobStatus::Running
    {
        assert!(Instant::now() < deadline);
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let r = s
        .post_as(
            &format!("/api/jobs/{}/cancel", long.id),
            json!({}),
            long.owner_token.as_deref().unwrap(),
        )
        .await;
    assert_eq!(r.status(), 200);
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let j: JobInfo = get_json(&s, &format!("/api/jobs/{}", long.id)).await;
        if j.status == JobStatus::Cancelled {
            break;
        }
        assert!(Instant::now() < deadline, "{j:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // A running job at shutdown is recorded as interrupted.
    let r = s
        .post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 20000, "seed": 2}),
        )
        .await;
    let running: JobInfo = r.json().await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while get_json::<JobInfo>(&s, &format!("/api/jobs/{}", running.id))
        .await
        .status
        != JobStatus::Running
    {
        assert!(Instant::now() < deadline);
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    s.stop().await;

    let s = TestServer::start(dir.path()).await;
    let jobs: Vec<JobInfo> = get_json(&s, "/api/jobs").await;
    let status = |id: &str| jobs.iter().find(|j| j.id == id).map(|j| j.status);
    assert_eq!(status(&job.id), Some(JobStatus::Succeeded));
    assert_eq!(status(&long.id), Some(JobStatus::Cancelled));
    // The job running at the stop handed its trial back to the queue: it runs again here.
    assert!(
        matches!(
            status(&running.id),
            Some(JobStatus::Running | JobStatus::Queued)
        ),
        "{:?}",
        status(&running.id)
    );
    let policies: Vec<PolicyInfo> = get_json(&s, "/api/policies").await;
    assert!(policies.iter().any(|p| p.id == guards[0].id));
    assert!(policies.iter().any(|p| p.id == saved.policy.id));
    let rec: GameRecord = get_json(&s, &format!("/api/games/{game}")).await;
    assert_eq!(
        rec.info.players[0].policy.as_deref(),
        Some(guards[0].id.as_str())
    );
    let png = reqwest::get(s.url(&format!("/api/jobs/{}/plots/trajectories.png", job.id)))
        .await
        .unwrap();
    assert_eq!(png.status(), 200);
    // Cancelled, it can be restarted.
    let token = running.owner_token.clone().unwrap();
    let r = s
        .post_as(
            &format!("/api/jobs/{}/cancel", running.id),
            json!({}),
            &token,
        )
        .await;
    assert_eq!(r.status(), 200);
    let r = s
        .post_as(
            &format!("/api/jobs/{}/restart", running.id),
            json!({}),
            &token,
        )
        .await;
    assert_eq!(r.status(), 201);
    let restarted: JobInfo = r.json().await.unwrap();
    assert_eq!(
        restarted.owner_token.as_deref(),
        Some(token.as_str()),
        "the restart belongs to the same owner"
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn asked_to_train_a_first_start_trains_the_default_guards() {
    let dir = tempfile::tempdir().unwrap();
    let train = |c: &mut territory::serve::ServerConfig| {
        c.bootstrap = true;
        c.train_default_guards = true;
    };
    let s = TestServer::start_with(dir.path(), train).await;
    // About 32 s of one core (4 x 2000 epochs in the territory's frame with a teacher, from
    // arena starts), 16 s on the two job threads, and the panels of the four pairs; the other
    // tests share the two cores meanwhile.
    let deadline = Instant::now() + Duration::from_secs(150);
    let d = loop {
        let d: proto::api::DefaultGuards = get_json(&s, "/api/policies/default").await;
        if !d.policies.is_empty() {
            break d;
        }
        assert!(Instant::now() < deadline, "no default guards after 150 s");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(d.policies.len(), 2);
    // The ladder, for clients that read it: the one pair this server trained.
    assert_eq!(d.levels.len(), 1, "{d:?}");
    let level = &d.levels[0];
    assert_eq!(
        (level.name.as_str(), level.strongest, level.source),
        ("trained", true, proto::api::PolicySource::Job)
    );
    assert_eq!((&level.policies, &level.panel), (&d.policies, &d.panel));
    // The pair chosen is the most robust of the job's trials on the panel (Apollonius and
    // straight invaders, 100 seeded starts from the training regions and 100 across the
    // arena): the same numbers GET /api/policies/panel gives.
    let panel = d
        .panel
        .clone()
        .expect("the default guards carry their panel");
    let ratios = [
        panel.test_vs_optimal,
        panel.vs_optimal,
        panel.test_vs_straight,
        panel.vs_straight,
    ];
    let least = ratios
        .iter()
        .flatten()
        .copied()
        .fold(f64::INFINITY, f64::min);
    assert_eq!(panel.robustness, Some(least));
    let (Some(arena_a), Some(arena_s)) = (panel.arena_vs_optimal, panel.arena_vs_straight) else {
        panic!("the panel has the arena's figures: {panel:?}");
    };
    let chosen = [
        panel.vs_optimal.unwrap(),
        panel.vs_straight.unwrap(),
        arena_a,
        arena_s,
    ]
    .into_iter()
    .fold(f64::INFINITY, f64::min);
    let policies: Vec<PolicyInfo> = get_json(&s, "/api/policies").await;
    let mut trials: Vec<usize> = policies
        .iter()
        .filter(|p| p.job == d.job)
        .filter_map(|p| p.trial)
        .collect();
    trials.sort_unstable();
    trials.dedup();
    assert_eq!(trials.len(), 4);
    for t in trials {
        let mut pair: Vec<&PolicyInfo> = policies
            .iter()
            .filter(|p| p.job == d.job && p.trial == Some(t) && p.role == proto::Role::Guard)
            .collect();
        pair.sort_by_key(|p| p.slot);
        let ids: Vec<&str> = pair.iter().map(|p| p.id.as_str()).collect();
        let mut over_starts = f64::INFINITY;
        for from in ["regions", "arena"] {
            let url = format!(
                "/api/policies/panel?guards={}&starts=100&seed=1&from={from}",
                ids.join(",")
            );
            let report: proto::PanelReport = get_json(&s, &url).await;
            if from == "regions" && ids == d.policies.iter().map(String::as_str).collect::<Vec<_>>()
            {
                assert_eq!(
                    report.robustness, panel.robustness,
                    "trial {t}: the recorded panel"
                );
            }
            // Chosen on the seeded starts: the smallest of the invaders' ratios there.
            over_starts = report
                .rows
                .iter()
                .filter_map(|r| r.starts.as_ref().and_then(|s| s.ratio))
                .fold(over_starts, f64::min);
        }
        if ids == d.policies.iter().map(String::as_str).collect::<Vec<_>>() {
            assert_eq!(over_starts, chosen, "trial {t}");
        } else {
            assert!(
                over_starts <= chosen,
                "trial {t} holds better: {over_starts} > {chosen}"
            );
        }
    }
    let r = s.post("/api/sessions", json!({"scenario": "paper-two-guards", "slots": [
        {"kind": "facl", "policy": d.policies[0]}, {"kind": "facl", "policy": d.policies[1]}, {"kind": "human"}]})).await;
    assert_eq!(r.status(), 201);
    s.stop().await;
    // A second start on the same data trains nothing new.
    let s = TestServer::start_with(dir.path(), train).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let jobs: Vec<JobInfo> = get_json(&s, "/api/jobs").await;
    assert_eq!(jobs.len(), 1);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_closes_sockets_with_1001() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let created = human_session(&s, 3.0).await;
    let mut ws = connect(&s, &created.ws_path).await;
    assert!(matches!(
        next(&mut ws).await,
        Some(ServerMessage::Welcome(_))
    ));
    let stop = tokio::spawn(s.stop());
    let started = Instant::now();
    let code = loop {
        match tokio::time::timeout(Duration::from_secs(5), ws.next())
            .await
            .expect("closed within 5 s")
        {
            Some(Ok(Message::Close(Some(f)))) => break u16::from(f.code),
            Some(Ok(_)) => continue,
            other => panic!("expected a close frame, got {other:?}"),
        }
    };
    assert_eq!(code, 1001);
    assert!(started.elapsed() < Duration::from_secs(1));
    stop.await.unwrap();
    let _ = ws.close(None).await;
}

/// The close frame a socket gets within `within`, skipping other messages.
async fn close_frame(ws: &mut Ws, within: Duration) -> (u16, String) {
    let end = Instant::now() + within;
    loop {
        let left = end.saturating_duration_since(Instant::now());
        match tokio::time::timeout(left, ws.next()).await {
            Ok(Some(Ok(Message::Close(Some(f))))) => {
                break (u16::from(f.code), f.reason.to_string());
            }
            Ok(Some(Ok(_))) => continue,
            other => panic!("expected a close frame within {within:?}, got {other:?}"),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn deleting_a_session_closes_its_sockets_with_1001_only() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let doomed = human_session(&s, 3.0).await;
    let other = human_session(&s, 3.0).await;
    let (mut player, _) = take_slot(&s, &doomed.ws_path, &doomed.tokens[0].token).await;
    let mut watcher = connect(&s, &doomed.ws_path).await;
    let mut bystander = connect(&s, &other.ws_path).await;
    for ws in [&mut watcher, &mut bystander] {
        assert!(matches!(next(ws).await, Some(ServerMessage::Welcome(_))));
    }
    let r = s
        .delete_as(
            &format!("/api/sessions/{}", doomed.session.id),
            &doomed.owner_token,
        )
        .await;
    assert_eq!(r.status(), 204);
    for ws in [&mut player, &mut watcher] {
        assert_eq!(
            close_frame(ws, Duration::from_secs(1)).await,
            (1001, "session ended".to_owned())
        );
    }
    // The other session's socket is untouched: it still answers a ping.
    bystander.send(Message::Ping(vec![7].into())).await.unwrap();
    let pong = loop {
        match tokio::time::timeout(Duration::from_secs(2), bystander.next()).await {
            Ok(Some(Ok(Message::Pong(p)))) => break p,
            Ok(Some(Ok(_))) => continue,
            other => panic!("the other session's socket: {other:?}"),
        }
    };
    assert_eq!(&pong[..], &[7]);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_counts_the_jobs_and_trials_waiting_for_a_claim() {
    let dir = tempfile::tempdir().unwrap();
    // A node that runs no trials itself (as when workers do): what it is given waits.
    let s = TestServer::start_with(dir.path(), |c| c.jobs.threads = 0).await;
    let health: Value = get_json(&s, "/health").await;
    assert_eq!(
        (
            health["jobs_queued"].as_u64(),
            health["trials_queued"].as_u64()
        ),
        (Some(0), Some(0))
    );
    for trials in [3, 2] {
        let r = s
            .post(
                "/api/jobs",
                json!({"scenario": "paper-two-guards", "trials": trials, "epochs": 5}),
            )
            .await;
        assert_eq!(r.status(), 201);
    }
    let health: Value = get_json(&s, "/health").await;
    assert_eq!(
        (
            health["jobs_queued"].as_u64(),
            health["trials_queued"].as_u64()
        ),
        (Some(2), Some(5)),
        "{health}"
    );
    s.stop().await;
}
