//! A client that stops reading, among healthy ones. In a test binary of its own: it compares
//! the healthy clients' gaps with and without the stalled one, which other tests running at the
//! same time would disturb.

use std::time::{Duration, Instant};

use futures_util::StreamExt;
use proto::api::SessionCreated;
use serde_json::{Value, json};
use territory_tests::TestServer;
use tokio_tungstenite::tungstenite::Message;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A machine-only session whose game outlasts the test: the paper's two-guard game with guards
/// that barely move and an invader that needs minutes to reach the territory.
async fn machine_session(s: &TestServer) -> SessionCreated {
    let mut scenario =
        serde_json::to_value(territory::game::builtin("paper-two-guards").unwrap()).unwrap();
    scenario["time_limit"] = json!(600.0);
    for guard in 0..2 {
        scenario["players"][guard]["speed"] = json!(1e-6);
    }
    scenario["players"][2]["speed"] = json!(0.05);
    let body = json!({"scenario": scenario, "slots": [{"kind": "straight"}, {"kind": "straight"}, {"kind": "straight"}]});
    let r = reqwest::Client::new()
        .post(s.url("/api/sessions"))
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    r.json().await.unwrap()
}

/// A WebSocket client over a socket with a small receive buffer, so that not reading fills the
/// path to it quickly.
async fn small_buffer_client(s: &TestServer, path: &str) -> Ws {
    let sock = tokio::net::TcpSocket::new_v4().unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    let tcp = sock.connect(s.addr).await.unwrap();
    let stream = tokio_tungstenite::MaybeTlsStream::Plain(tcp);
    tokio_tungstenite::client_async(s.ws_url(path), stream)
        .await
        .unwrap()
        .0
}

/// The gaps between states of `clients` spectators over `d`, pooled and sorted (ms).
async fn gaps(clients: Vec<Ws>, d: Duration) -> (Vec<f64>, Vec<Ws>) {
    let mut tasks = Vec::new();
    for mut ws in clients {
        tasks.push(tokio::spawn(async move {
            let mut gaps = Vec::new();
            let mut last = None;
            let end = Instant::now() + d;
            while let Some(left) = end.checked_duration_since(Instant::now()) {
                if let Ok(Some(Ok(Message::Text(t)))) = tokio::time::timeout(left, ws.next()).await
                    && t.as_str().starts_with("{\"type\":\"state\"")
                {
                    let now = Instant::now();
                    if let Some(l) = last {
                        gaps.push(now.duration_since(l).as_secs_f64() * 1e3);
                    }
                    last = Some(now);
                }
            }
            (gaps, ws)
        }));
    }
    let (mut all, mut back) = (Vec::new(), Vec::new());
    for t in tasks {
        let (g, ws) = t.await.unwrap();
        all.extend(g);
        back.push(ws);
    }
    all.sort_by(f64::total_cmp);
    (all, back)
}

fn p99(sorted: &[f64]) -> f64 {
    sorted[(sorted.len() - 1) * 99 / 100]
}

fn median(xs: &[f64]) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_stops_reading_is_cut_off_without_slowing_the_others() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let mut healthy = Vec::new();
    for _ in 0..50 {
        let c = machine_session(&s).await;
        healthy.push(
            // Small read buffers, as the server's: tungstenite zero-fills its 128 KiB default
            // before every read, which would load the machine this test measures.
            tokio_tungstenite::connect_async_with_config(
                s.ws_url(&c.ws_path),
                Some(
                    tokio_tungstenite::tungstenite::protocol::WebSocketConfig::default()
                        .read_buffer_size(8 * 1024),
                ),
                false,
            )
            .await
            .unwrap()
            .0,
        );
    }
    let rss = || -> f64 {
        let st = std::fs::read_to_string("/proc/self/status").unwrap();
        st.lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))
            .unwrap()
            .split_whitespace()
            .next()
            .unwrap()
            .parse::<f64>()
            .unwrap()
            / 1024.0
    };
    let session_info = |id: String| {
        let url = s.url(&format!("/api/sessions/{id}"));
        async move {
            reqwest::get(url)
                .await
                .unwrap()
                .json::<Value>()
                .await
                .unwrap()
        }
    };
    tokio::time::sleep(Duration::from_millis(500)).await;
    // Rounds of: the healthy clients' p99 gap in one-second windows alone, then while a client
    // that stops reading is connected, until the server cuts it off. Its buffers (4 KiB here,
    // 64 KiB of send buffer at the server, doubled by the kernel) fill within seconds at 100
    // states a second; once its socket has accepted nothing for 5 s it is disconnected.
    let window = Duration::from_secs(1);
    let (mut alone, mut beside) = (Vec::new(), Vec::new());
    let mut first_stalled = None;
    for round in 0..4 {
        for _ in 0..4 {
            let (g, back) = gaps(healthy, window).await;
            healthy = back;
            alone.push(p99(&g));
        }
        let stalled_session = machine_session(&s).await;
        let id = stalled_session.session.id.clone();
        let mut stalled = small_buffer_client(&s, &stalled_session.ws_path).await;
        let _ = stalled.next().await;
        let rss0 = rss();
        let start = Instant::now();
        let tick0 = session_info(id.clone()).await["tick"].as_u64().unwrap();
        let mut delivered = 0;
        let windows = beside.len();
        let info = loop {
            let (g, back) = gaps(healthy, window).await;
            healthy = back;
            delivered += g.len();
            beside.push(p99(&g));
            let info = session_info(id.clone()).await;
            if info["spectators"] == 0 {
                break info;
            }
            assert!(
                start.elapsed() < Duration::from_secs(20),
                "the stalled client was not cut off within 20 s"
            );
        };
        let cut = start.elapsed();
        assert!(
            cut >= Duration::from_secs(5),
            "cut off after {cut:?}, before 5 s of stall"
        );
        let n = beside.len() - windows;
        assert!(
            delivered > n * 50 * 90,
            "{delivered} states in {n} s to 50 clients"
        );
        // Its own session kept ticking at 100 Hz (the made-up ticks included).
        let ticks = info["tick"].as_u64().unwrap() - tick0;
        assert!(
            ticks as f64 >= 0.9 * 100.0 * cut.as_secs_f64(),
            "{ticks} ticks in {cut:?}"
        );
        // Its queue keeps only the newest states and its socket buffers are bounded: this
        // process (server and clients) grew by less than 5 MB by the time it was cut off.
        let grown = rss() - rss0;
        assert!(grown < 5.0, "memory grew by {grown:.1} MB");
        if first_stalled.is_none() {
            first_stalled = Some((stalled, start));
        }
        // On this project's 2-core VM the p99 gap of 50 healthy clients is 11 to 55 ms in a
        // one-second window (the machine's timer and scheduling jitter; see docs/operations.md),
        // around the 20 ms the issue asks for; what the stalled client must not do is make it
        // worse. The bound: the median of the windows beside it stays within one tick (10 ms) of
        // the median alone, over two rounds. The machine's noise drifts over tens of seconds and
        // comes in bursts, so rounds alternate the two, and two rounds that fail are followed by
        // two more, all four counted: a slowdown caused by the stalled client is there in every
        // round; noise is not.
        if round == 1 || round == 3 {
            let (m_alone, m_beside) = (median(&alone), median(&beside));
            eprintln!(
                "after {} rounds, p99 gap of 50 healthy clients per second: median {m_alone:.1} ms alone {alone:.1?}, {m_beside:.1} ms beside a stalled client {beside:.1?}",
                round + 1
            );
            if m_beside < m_alone + 10.0 {
                break;
            }
            assert!(
                round < 3,
                "median p99 gap {m_alone:.1} ms alone, {m_beside:.1} ms with a stalled client"
            );
        }
    }
    // The first stalled client, read now: after the states already buffered its stream ends.
    let (mut stalled, start) = first_stalled.unwrap();
    let deadline = start + Duration::from_secs(60);
    let closed = loop {
        match tokio::time::timeout(Duration::from_secs(1), stalled.next()).await {
            Ok(None) | Ok(Some(Err(_))) | Ok(Some(Ok(Message::Close(_)))) => break true,
            Ok(Some(Ok(_))) | Err(_) => {}
        }
        if Instant::now() > deadline {
            break false;
        }
    };
    assert!(closed, "the stalled client was never disconnected");
    s.stop().await;
}
