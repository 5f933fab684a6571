//! Games that start anywhere: a session's `start` (the scenario's test start, or a start drawn
//! for each game from the training regions or across the arena) and its `start_seed`, seen in
//! the session's info, the welcome, each rematch's status, the `ended` message's optimal payoff
//! and the stored game. Against a server on 127.0.0.1:0.

use std::time::{Duration, Instant};

use futures_util::StreamExt;
use proto::Pose;
use proto::api::{GameRecord, SessionCreated, SessionInfo, SessionStatus, Start};
use serde_json::{Value, json};
use territory_tests::{TestServer, error_of, session_info};
use tokio_tungstenite::tungstenite::Message;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A session of the paper's game with every slot the Apollonius policy, faster than real time.
async fn optimal_session(s: &TestServer, start: Value) -> SessionCreated {
    let mut body = json!({
        "scenario": "paper-two-guards",
        "speed": 50.0,
        "slots": vec![json!({"kind": "apollonius"}); 3],
    });
    for (k, v) in start.as_object().unwrap() {
        body[k] = v.clone();
    }
    let r = s.post("/api/sessions", body).await;
    assert_eq!(r.status(), 201);
    r.json().await.unwrap()
}

/// The next message of `kind` on `ws` (within 15 s).
async fn next_of(ws: &mut Ws, kind: &str) -> Value {
    let tag = format!("\"type\":\"{kind}\"");
    loop {
        match tokio::time::timeout(Duration::from_secs(15), ws.next()).await {
            Ok(Some(Ok(Message::Text(t)))) if t.as_str().contains(&tag) => {
                return serde_json::from_str(t.as_str()).unwrap();
            }
            Ok(Some(Ok(_))) => continue,
            other => panic!("no {kind} message: {other:?}"),
        }
    }
}

async fn stored(s: &TestServer, ended: &Value) -> GameRecord {
    let id = ended["game"].as_str().expect("the game was stored");
    reqwest::get(s.url(&format!("/api/games/{id}")))
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

fn poses(v: &Value) -> Vec<Pose> {
    serde_json::from_value(v.clone()).unwrap()
}

fn test_start() -> Vec<Pose> {
    territory::game::builtin("paper-two-guards")
        .unwrap()
        .players
        .iter()
        .map(|p| p.start)
        .collect()
}

/// Plays two games of a session (a rematch between them) and returns each game's start, as the
/// info, the welcome or the rematch's status, and the stored game say it, checking that they
/// agree and that the optimal payoff is from that start.
async fn two_games(s: &TestServer, start: Value) -> (SessionInfo, Vec<Vec<Pose>>) {
    let created = optimal_session(s, start).await;
    let id = created.session.id.clone();
    let (mut ws, _) = tokio_tungstenite::connect_async(s.ws_url(&created.ws_path))
        .await
        .unwrap();
    let welcome = next_of(&mut ws, "welcome").await;
    let first = poses(&welcome["starts"]);
    assert_eq!(
        first, created.session.starts,
        "the welcome and the creation agree"
    );
    for (p, want) in welcome["scenario"]["players"]
        .as_array()
        .unwrap()
        .iter()
        .zip(&first)
    {
        assert_eq!(
            &poses(&json!([p["start"]]))[0],
            want,
            "the welcome's scenario"
        );
    }
    let mut starts = vec![first];
    for game in 0..2 {
        let ended = next_of(&mut ws, "ended").await;
        let record = stored(s, &ended).await;
        let recorded: Vec<Pose> = record.scenario.players.iter().map(|p| p.start).collect();
        assert_eq!(recorded, starts[game], "the stored game's start");
        // Every slot plays optimally, so the game played is optimal play from its start: the
        // optimal payoff reported is from that same start (the same code, to rounding).
        let payoff = ended["payoff"].as_f64().unwrap();
        let optimal = ended["optimal_payoff"].as_f64().unwrap();
        assert!(
            (payoff - optimal).abs() < 1e-9,
            "{payoff} against {optimal}"
        );
        assert_eq!(record.info.optimal_payoff, optimal);
        if game == 0 {
            wait_ended(s, &id).await;
            let r = s
                .post_as(
                    &format!("/api/sessions/{id}/rematch"),
                    json!({}),
                    &created.owner_token,
                )
                .await;
            assert_eq!(r.status(), 200);
            let status = loop {
                let m = next_of(&mut ws, "status").await;
                if m.get("starts").is_some() {
                    break m;
                }
            };
            let next = poses(&status["starts"]);
            assert_eq!(session_info(s, &id).await.starts, next, "the info follows");
            starts.push(next);
        }
    }
    (session_info(s, &id).await, starts)
}

async fn wait_ended(s: &TestServer, id: &str) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while session_info(s, id).await.status != SessionStatus::Ended {
        assert!(Instant::now() < deadline, "session {id} never ended");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_game_draws_its_own_start_and_a_seed_repeats_them() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    for from in ["regions", "arena"] {
        let (info, starts) = two_games(&s, json!({"start": from, "start_seed": 11})).await;
        assert_eq!(info.start.as_str(), from);
        assert_eq!(info.start_seed, Some(11));
        assert_ne!(starts[0], starts[1], "{from}: two games, two starts");
        assert_ne!(starts[0], test_start(), "{from}: not the paper's start");
        // The same seed draws the same starts, game after game.
        let (_, again) = two_games(&s, json!({"start": from, "start_seed": 11})).await;
        assert_eq!(again, starts, "{from}");
        let (_, other) = two_games(&s, json!({"start": from, "start_seed": 12})).await;
        assert_ne!(other[0], starts[0], "{from}: another seed");
    }
    // Without a seed the server picks one and says which.
    let created = optimal_session(&s, json!({"start": "arena"})).await;
    assert!(created.session.start_seed.is_some());
    // By default every game starts from the scenario's test start, as in the paper.
    let (info, starts) = two_games(&s, json!({})).await;
    assert_eq!(info.start, Start::Scenario);
    assert_eq!(info.start_seed, None);
    assert_eq!(starts, vec![test_start(), test_start()]);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unknown_start_is_refused_naming_the_field() {
    // A body that does not read as a `CreateSession` is 422 `invalid_body` here, as every body
    // of the API is (docs/protocol.md), with the field at fault named.
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    for body in [
        json!({"scenario": "paper-two-guards", "start": "everywhere"}),
        json!({"scenario": "paper-two-guards", "start": "arena", "start_seed": -1}),
    ] {
        let (status, e, _) = error_of(s.post("/api/sessions", body.clone()).await).await;
        assert_eq!(status, 422, "{body}");
        assert_eq!(e.code, proto::ErrorCode::InvalidBody, "{body}");
        assert!(e.message.starts_with("start"), "{body}: {}", e.message);
    }
    assert!(
        reqwest::get(s.url("/api/sessions"))
            .await
            .unwrap()
            .json::<Vec<SessionInfo>>()
            .await
            .unwrap()
            .is_empty(),
        "nothing was created"
    );
    s.stop().await;
}
