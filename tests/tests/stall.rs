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

async fn machine_session(s: &TestServer) -> SessionCreated {
    let body = json!({"scenario": "paper-two-guards", "slots": [{"kind": "straight"}, {"kind": "straight"}, {"kind": "straight"}]});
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
    let rss = |pid: u32| -> f64 {
        let st = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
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
    tokio::time::sleep(Duration::from_millis(500)).await;
    // The 50 healthy clients alone, twice (the spread between two such windows is this VM's
    // noise), then with a client that stops reading.
    let (before1, healthy) = gaps(healthy, Duration::from_secs(3)).await;
    let (before2, healthy) = gaps(healthy, Duration::from_secs(3)).await;
    let stalled_session = machine_session(&s).await;
    let mut stalled = small_buffer_client(&s, &stalled_session.ws_path).await;
    let _ = stalled.next().await;
    let rss0 = rss(std::process::id());
    let start = Instant::now();
    // The whole time the stalled client fills its buffers (the check below waits for it anyway).
    let (after, healthy) = gaps(healthy, Duration::from_secs(8)).await;
    assert!(
        after.len() > 50 * 750,
        "{} states in 8 s to 50 clients",
        after.len()
    );
    // On this project's 2-core VM the p99 gap of 50 healthy clients is 12 to 41 ms on its own
    // (the machine's timer and scheduling jitter; see docs/operations.md), around the 20 ms the
    // issue asks for; what the stalled client must not do is make it worse. The bound is the
    // worse of the two baseline windows plus one tick (10 ms). A slowdown caused by the stalled
    // client lasts as long as it is stalled, so a second window with it must fail too; a burst
    // of machine noise does not last, so a window that fails is measured again once.
    let baseline = p99(&before1).max(p99(&before2));
    let mut p_after = p99(&after);
    eprintln!(
        "p99 gap of 50 healthy clients: {:.1} and {:.1} ms alone (3 s each), {p_after:.1} ms beside a stalled client (8 s)",
        p99(&before1),
        p99(&before2)
    );
    if p_after >= baseline + 10.0 {
        let (again, _) = gaps(healthy, Duration::from_secs(4)).await;
        eprintln!("measured again: {:.1} ms (4 s)", p99(&again));
        p_after = p_after.min(p99(&again));
    }
    assert!(
        p_after < baseline + 10.0,
        "p99 gap {baseline:.1} ms alone, {p_after:.1} ms with a stalled client"
    );
    // The stalled client's queue keeps only the newest states and its socket buffers are bounded:
    // this process (server and clients) grows by less than 5 MB.
    let grown = rss(std::process::id()) - rss0;
    assert!(grown < 5.0, "memory grew by {grown:.1} MB");
    // Once its socket accepts nothing for 5 s it is disconnected. Its buffers (4 KiB here, 64 KiB
    // of send buffer at the server, doubled by the kernel) fill in about 5 s at 100 states a
    // second; wait well past that plus the 5 s stall without reading, then read: after the states
    // already buffered the stream ends.
    tokio::time::sleep(Duration::from_secs(20).saturating_sub(start.elapsed())).await;
    let info: Value = reqwest::get(s.url(&format!("/api/sessions/{}", stalled_session.session.id)))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(
        info["spectators"], 0,
        "the server dropped the stalled spectator"
    );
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
