//! A bot that plays a live session over its WebSocket and follows it wherever it goes on:
//! what the hand-off tests (`tests/handoff.rs`, `tests/cluster.rs`) see of a game.

use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use proto::ws::{PlayerState, ResumedMessage, ServerMessage};
use serde_json::json;
use tokio_tungstenite::tungstenite::Message;

pub type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// Connects `token`'s player to the session at `ws_url`, retrying while the session is not
/// there yet (being adopted); the socket and the reconnect token of its welcome.
pub async fn join(ws_url: &str, token: &str, within: Duration) -> (Ws, String) {
    try_join(ws_url, token, within)
        .await
        .unwrap_or_else(|| panic!("{ws_url} did not open within {within:?}"))
}

/// [`join`], or `None` when the session did not open there within `within`.
pub async fn try_join(ws_url: &str, token: &str, within: Duration) -> Option<(Ws, String)> {
    let url = format!("{ws_url}?token={token}");
    let deadline = Instant::now() + within;
    loop {
        if let Ok((mut ws, _)) = tokio_tungstenite::connect_async(&url).await {
            match next_or_close(&mut ws).await {
                Ok(ServerMessage::Welcome(w)) => {
                    return Some((ws, w.reconnect.expect("a player's welcome has a token")));
                }
                other => panic!("not a welcome: {other:?}"),
            }
        }
        if Instant::now() >= deadline {
            return None;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The next message, or the close code (`None` when there was none) once the socket closed.
pub async fn next_or_close(ws: &mut Ws) -> Result<ServerMessage, Option<u16>> {
    loop {
        match tokio::time::timeout(Duration::from_secs(30), ws.next())
            .await
            .expect("a message within 30 s")
        {
            Some(Ok(Message::Text(t))) => return Ok(serde_json::from_str(t.as_str()).unwrap()),
            Some(Ok(Message::Close(c))) => return Err(c.map(|c| u16::from(c.code))),
            Some(Ok(_)) => continue,
            Some(Err(_)) | None => return Err(None),
        }
    }
}

/// What the bot saw of the game on one connection.
#[derive(Debug, Default)]
pub struct Seen {
    pub ticks: Vec<u64>,
    pub resumed: Option<ResumedMessage>,
    /// `moved`'s `ws_url` and token.
    pub moved: Option<(String, Option<String>)>,
    pub close: Option<u16>,
    pub ended: Option<proto::ws::EndedMessage>,
}

/// Plays slot `slot` with the heading `steer` gives for its player in each state, until `stop`
/// says so, the game ends or the socket closes.
pub async fn play(
    ws: &mut Ws,
    slot: usize,
    steer: impl Fn(&PlayerState) -> f64,
    mut stop: impl FnMut(&Seen) -> bool,
) -> Seen {
    let mut seen = Seen::default();
    loop {
        match next_or_close(ws).await {
            Ok(ServerMessage::State(st)) => {
                seen.ticks.push(st.tick);
                let input = json!({"type": "input", "heading": steer(&st.players[slot])});
                let _ = ws.send(Message::Text(input.to_string().into())).await;
                if stop(&seen) {
                    return seen;
                }
            }
            Ok(ServerMessage::Resumed(r)) => seen.resumed = Some(r),
            Ok(ServerMessage::Moved(m)) => seen.moved = Some((m.ws_url, m.reconnect)),
            Ok(ServerMessage::Ended(e)) => {
                seen.ended = Some(e);
                return seen;
            }
            Ok(_) => {}
            Err(code) => {
                seen.close = code;
                return seen;
            }
        }
    }
}

/// Straight at the paper's territory.
pub fn to_territory(me: &PlayerState) -> f64 {
    (8.0 - me.y).atan2(22.0 - me.x)
}

/// Ticks one after another, each once.
pub fn consecutive(ticks: &[u64]) -> bool {
    ticks.windows(2).all(|w| w[1] == w[0] + 1)
}

/// Sends `sig` (`-TERM`, `-KILL`) to process `pid`.
pub fn signal(pid: u32, sig: &str) {
    let ok = std::process::Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .expect("kill runs")
        .success();
    assert!(ok, "kill {sig} {pid}");
}
