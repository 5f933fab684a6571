//! A session with a person in it beside the hostile probe's heavy machine sessions: the person's
//! states keep their pace and `/health` its speed. In a test binary of its own: the heavy
//! sessions take both cores (at the lowest priority) for seconds, which would slow the
//! machine-only sessions of any test running beside them in the same binary.

use std::time::{Duration, Instant};

use futures_util::StreamExt;
use proto::api::SessionCreated;
use serde_json::{Value, json};
use territory_tests::{TestServer, client_from, session_info as session};
use tokio_tungstenite::tungstenite::Message;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

fn bots(n: usize) -> Value {
    json!(vec![json!({"kind": "apollonius"}); n])
}

/// The paper's game with guards that hardly move and no capture: the person's game lasts.
fn human_game() -> Value {
    let mut s: Value =
        serde_json::to_value(territory::game::builtin("paper-two-guards").unwrap()).unwrap();
    s["name"] = json!("human");
    s["time_limit"] = json!(1000.0);
    s["capture_radius"] = json!(0.0);
    for k in 0..2 {
        s["players"][k]["speed"] = json!(1e-3);
    }
    s["players"][2]["speed"] = json!(1.3e-3);
    s
}

/// The probe's heavy session: 8 Apollonius guards and 8 Apollonius invaders (the slowest
/// controller with the most players allowed), at speed 100, time limit 1000 s, no capture,
/// invaders that hardly move: a game that never ends by itself.
fn heavy_session() -> Value {
    let mut s: Value =
        serde_json::to_value(territory::game::builtin("paper-two-guards").unwrap()).unwrap();
    s["name"] = json!("heavy");
    s["time_limit"] = json!(1000.0);
    s["capture_radius"] = json!(0.0);
    let guard = s["players"][0].clone();
    let invader = s["players"][2].clone();
    let mut players = Vec::new();
    for k in 0..8 {
        let mut g = guard.clone();
        g["start"]["x"] = json!(2.0 + 3.0 * k as f64);
        g["start"]["y"] = json!(3.0);
        players.push(g);
        let mut i = invader.clone();
        i["start"]["x"] = json!(2.0 + 3.0 * k as f64);
        i["start"]["y"] = json!(27.0);
        i["speed"] = json!(0.01);
        players.push(i);
    }
    s["players"] = json!(players);
    json!({"scenario": s, "speed": 100.0, "slots": bots(16)})
}

/// The largest gaps between state messages over `d`: their 99th percentile, from the human
/// player's socket.
async fn gap_p99(ws: &mut Ws, d: Duration) -> (Duration, usize) {
    let end = Instant::now() + d;
    let (mut gaps, mut last) = (Vec::new(), None::<Instant>);
    while let Some(left) = end.checked_duration_since(Instant::now()) {
        if let Ok(Some(Ok(m))) = tokio::time::timeout(left, ws.next()).await {
            let state = match &m {
                Message::Text(t) => t.as_str().starts_with("{\"type\":\"state\""),
                Message::Binary(_) => true,
                _ => false,
            };
            if state {
                let now = Instant::now();
                if let Some(l) = last {
                    gaps.push(now - l);
                }
                last = Some(now);
            }
        }
    }
    gaps.sort();
    let n = gaps.len();
    (gaps[(n * 99 / 100).min(n - 1)], n)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn twenty_heavy_machine_sessions_leave_a_human_game_on_time_and_health_quick() {
    let dir = tempfile::tempdir().unwrap();
    // The server's own defaults for every budget the probe met.
    let defaults = territory::sessions::SessionConfig::default();
    let s = TestServer::start_with(dir.path(), |c| {
        c.sessions.max_sessions_per_address = defaults.max_sessions_per_address;
        c.sessions.machine_steps_per_second = defaults.machine_steps_per_second;
        c.sessions.machine_steps_per_second_per_address =
            defaults.machine_steps_per_second_per_address;
        c.sessions.machine_nice = defaults.machine_nice;
    })
    .await;
    // A person's long game: Apollonius guards, the player invader, no countdown.
    let human = human_game();
    let r = s
        .post(
            "/api/sessions",
            json!({"scenario": human, "countdown": 0.0, "slots": [{"kind": "apollonius"}, {"kind": "apollonius"}, {"kind": "human"}]}),
        )
        .await;
    assert_eq!(r.status(), 201);
    let c: SessionCreated = r.json().await.unwrap();
    let (mut ws, _) = tokio_tungstenite::connect_async(
        s.ws_url(&format!("{}?token={}", c.ws_path, c.tokens[0].token)),
    )
    .await
    .unwrap();
    let health = |s: &TestServer| {
        let url = s.url("/health");
        tokio::spawn(async move {
            let http = reqwest::Client::new();
            let mut took = Vec::new();
            let end = Instant::now() + Duration::from_secs(3);
            while Instant::now() < end {
                let t0 = Instant::now();
                let r = http.get(&url).send().await.unwrap();
                assert_eq!(r.status(), 200);
                let _ = r.bytes().await.unwrap();
                took.push(t0.elapsed());
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            took.sort();
            took[(took.len() * 99 / 100).min(took.len() - 1)]
        })
    };
    // The floor: the same game and the same /health calls on this machine, with nothing else.
    let _ = gap_p99(&mut ws, Duration::from_millis(500)).await;
    let floor_health = health(&s);
    let (floor, n0) = gap_p99(&mut ws, Duration::from_secs(3)).await;
    let floor_health = floor_health.await.unwrap();
    // The probe: twenty heavy sessions from another address.
    let hostile = client_from([127, 0, 0, 9]);
    let mut heavy = Vec::new();
    for _ in 0..20 {
        let r = hostile
            .post(s.url("/api/sessions"))
            .json(&heavy_session())
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 201, "{}", r.text().await.unwrap_or_default());
        heavy.push(r.json::<SessionCreated>().await.unwrap().session.id);
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let loaded_health = health(&s);
    let (loaded, n1) = gap_p99(&mut ws, Duration::from_secs(3)).await;
    let loaded_health = loaded_health.await.unwrap();
    // They run, slowed to the budget: 200,000 player-steps a second for the address, 625 steps
    // a second each of 16 players, a pace of 6.25 instead of their speed 100.
    let info = session(&s, &heavy[0]).await;
    assert!(info.tick > 0, "the heavy sessions run: {info:?}");
    assert!(
        info.pace > 0.0 && info.pace < 100.0,
        "slowed to the budget: {info:?}"
    );
    assert!(info.cpu_us_per_tick > 0.0, "{info:?}");
    eprintln!(
        "human gaps p99: alone {floor:?} ({n0} states), beside 20 heavy sessions {loaded:?} ({n1} states); /health p99 {floor_health:?} then {loaded_health:?}; heavy pace {:.2}, {:.0} us a tick",
        info.pace, info.cpu_us_per_tick
    );
    // The goal: every state (3 s at 100 Hz, a tenth left to scheduling), gaps within
    // 5 ms of the floor measured above, /health under 50 ms.
    assert!(n1 >= 270, "{n1} states in 3 s");
    assert!(
        loaded <= floor + Duration::from_millis(5),
        "gap p99 {loaded:?} beside the heavy sessions, {floor:?} alone"
    );
    assert!(
        loaded_health < Duration::from_millis(50),
        "/health p99 {loaded_health:?}"
    );
    s.stop().await;
}
