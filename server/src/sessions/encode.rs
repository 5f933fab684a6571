//! Every message a session sends, encoded once: a tick's state (with and without the overlay),
//! status changes, the end of a game, the welcome.

use proto::ws::{Identity, PROTOCOL_VERSION, PROTOCOLS, Welcome};

use super::*;

pub(super) fn json(msg: &ServerMessage) -> Utf8Bytes {
    // Every ServerMessage is plain data with finite numbers replaced below; serialization cannot
    // fail for these types.
    Utf8Bytes::from(serde_json::to_string(msg).unwrap_or_else(|_| {
        String::from("{\"type\":\"error\",\"code\":\"internal\",\"message\":\"serialization\"}")
    }))
}

/// A tick's state without the overlay, as a frame is made from it: one copy of the players.
#[derive(Debug)]
pub(super) struct Plain {
    tick: u64,
    time: f64,
    status: SessionStatus,
    players: Box<[PlayerState]>,
}

impl Plain {
    #[cfg(test)]
    pub(super) fn empty() -> Self {
        Self {
            tick: 0,
            time: 0.0,
            status: SessionStatus::Waiting,
            players: Box::new([]),
        }
    }

    pub(super) fn of(g: &Game, status: SessionStatus) -> Self {
        Self {
            tick: g.steps(),
            time: g.time(),
            status,
            players: g
                .players()
                .iter()
                .enumerate()
                .map(|(slot, p)| PlayerState {
                    slot,
                    role: g.role(slot),
                    x: p.pos.x,
                    y: p.pos.y,
                    heading: p.heading,
                    active: p.active,
                })
                .collect(),
        }
    }
}

/// A tick's state without the overlay (see [`state_json`]).
#[cfg(test)]
fn state_plain(g: &Game, status: SessionStatus) -> Utf8Bytes {
    state_json(&Plain::of(g, status))
}

/// A tick's state without the overlay: the JSON serde writes for `ServerMessage::State`, byte
/// for byte (tested), written straight into one pre-sized buffer: no intermediate structs, no
/// per-player allocation. Numbers are the shortest round-trip forms (ryu, as serde_json uses).
pub(super) fn state_json(st: &Plain) -> Utf8Bytes {
    use std::fmt::Write as _;
    let players = &st.players;
    let mut s = String::with_capacity(80 + 128 * players.len());
    let mut num = ryu::Buffer::new();
    let mut f = |s: &mut String, x: f64| {
        if x.is_finite() {
            s.push_str(num.format_finite(x));
        } else {
            s.push_str("null");
        }
    };
    let _ = write!(s, "{{\"type\":\"state\",\"tick\":{},\"time\":", st.tick);
    f(&mut s, st.time);
    s.push_str(",\"status\":\"");
    s.push_str(SessionStatus::as_str(st.status));
    s.push_str("\",\"players\":[");
    for (k, p) in players.iter().enumerate() {
        if k > 0 {
            s.push(',');
        }
        let role = match p.role {
            proto::Role::Guard => "guard",
            proto::Role::Invader => "invader",
        };
        let _ = write!(s, "{{\"slot\":{},\"role\":\"{role}\",\"x\":", p.slot);
        f(&mut s, p.x);
        s.push_str(",\"y\":");
        f(&mut s, p.y);
        s.push_str(",\"heading\":");
        f(&mut s, p.heading);
        s.push_str(if p.active {
            ",\"active\":true}"
        } else {
            ",\"active\":false}"
        });
    }
    s.push_str("]}");
    Utf8Bytes::from(s)
}

/// A tick's state as protocol 2's binary frame (`proto::frame`), with the overlay when given:
/// written straight from the game into one pre-sized buffer.
pub(super) fn state_binary(st: &Plain, overlay: Option<&Overlay>) -> Bytes {
    let n = st.players.len();
    let mut out = Vec::with_capacity(proto::frame::HEADER + proto::frame::PLAYER * n);
    proto::frame::encode_state(
        &mut out,
        st.tick,
        st.time,
        st.status,
        st.players.iter().copied(),
        overlay,
    );
    Bytes::from(out)
}

/// A tick's state, with the overlay when given.
pub(super) fn state(g: &Game, status: SessionStatus, overlay: Option<Overlay>) -> Utf8Bytes {
    let st = Plain::of(g, status);
    json(&ServerMessage::State(StateMessage {
        tick: st.tick,
        time: st.time,
        status,
        players: st.players.into_vec(),
        overlay,
    }))
}

/// The Apollonius overlay of the game now: each guard's boundary against each active invader,
/// and each invader's optimal point.
pub(super) fn overlay(planner: &mut Planner, g: &Game) -> Overlay {
    planner.plan(g);
    let spec = g.scenario().spec();
    let mut circles = Vec::new();
    let mut optimal = Vec::new();
    for &i in g.scenario().invaders() {
        if !g.player(i).active {
            continue;
        }
        if let Some(o) = planner.target(i) {
            optimal.push(OverlayPoint {
                invader: i,
                point: [o.point.x, o.point.y],
                payoff: o.payoff,
            });
        }
        for &gd in g.scenario().guards() {
            let lambda = spec.players[gd].speed / spec.players[i].speed;
            circles.push(
                match apollonius_circle(g.player(gd).pos, g.player(i).pos, lambda) {
                    Boundary::Circle { centre, radius } => OverlayCircle {
                        guard: gd,
                        invader: i,
                        kind: proto::ws::OverlayShape::Circle,
                        centre: [centre.x, centre.y],
                        radius: Some(radius),
                        normal: None,
                    },
                    Boundary::Line { point, normal } => OverlayCircle {
                        guard: gd,
                        invader: i,
                        kind: proto::ws::OverlayShape::Line,
                        centre: [point.x, point.y],
                        radius: None,
                        normal: Some([normal.x, normal.y]),
                    },
                },
            );
        }
    }
    Overlay { circles, optimal }
}

/// A status change (with the seconds of countdown left).
pub(super) fn status(
    status: SessionStatus,
    countdown: Option<f64>,
    starts: Option<&[proto::Pose]>,
) -> Utf8Bytes {
    json(&ServerMessage::Status(StatusMessage {
        status,
        countdown,
        starts: starts.map(<[proto::Pose]>::to_vec),
    }))
}

/// The end of a game: its outcome, payoffs, and where it is stored (or why not).
pub(super) fn ended(
    info: &GameInfo,
    game: Option<String>,
    not_stored: Option<String>,
) -> (Utf8Bytes, EndedMessage) {
    let m = EndedMessage {
        outcome: info.outcome,
        payoff: info.payoff,
        optimal_payoff: info.optimal_payoff,
        time: info.time,
        game,
        not_stored,
    };
    (json(&ServerMessage::Ended(m.clone())), m)
}

/// A session's `moved`: where it goes on, with a player's token for its slot there.
pub fn moved(ws_url: &str, reconnect: Option<String>) -> Utf8Bytes {
    json(&ServerMessage::Moved(proto::ws::MovedMessage {
        ws_url: ws_url.to_owned(),
        reconnect,
    }))
}

/// A resumed session's `resumed`: the step it went on from, and whether from a checkpoint.
pub(super) fn resumed(tick: u64, rewound: bool) -> Utf8Bytes {
    json(&ServerMessage::Resumed(proto::ws::ResumedMessage {
        tick,
        rewound,
    }))
}

/// The first message of a connection: who it is, the session's scenario and slots, the status,
/// and (for a player) the token that reclaims its slot after a drop.
pub fn welcome(session: &SessionHandle, you: Identity, reconnect: Option<String>) -> Utf8Bytes {
    let starts = session.starts();
    json(&ServerMessage::Welcome(Box::new(Welcome {
        protocol: PROTOCOL_VERSION,
        protocols: PROTOCOLS.to_vec(),
        session: session.id.clone(),
        you,
        status: session.status(),
        scenario: session.scenario.with_starts(&starts).spec().clone(),
        slots: session.slot_infos(),
        dt: session.scenario.spec().dt,
        speed: session.speed,
        reconnect,
        starts,
    })))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::game::builtin;
    use crate::policies::Match;

    /// A built-in scenario's game with every slot Apollonius, frozen rates, a seeded generator.
    fn optimal_play(name: &str) -> (Match, crate::facl::Rates, ChaCha8Rng) {
        let scenario = crate::game::Scenario::new(builtin(name).unwrap()).unwrap();
        let controllers = (0..scenario.players().len())
            .map(|_| Controller::Apollonius)
            .collect();
        let m = Match::new(Game::new(scenario), controllers);
        (
            m,
            crate::facl::Rates::frozen(),
            ChaCha8Rng::seed_from_u64(1),
        )
    }

    /// The hand-written state is what serde writes, byte for byte, through a whole game of
    /// every built-in scenario (positions, headings, times, inactive players, every status).
    #[test]
    fn the_plain_state_is_serdes_json_byte_for_byte() {
        for (name, _) in crate::game::BUILTIN {
            let (mut m, rates, mut rng) = optimal_play(name);
            let statuses = [
                SessionStatus::Waiting,
                SessionStatus::Countdown,
                SessionStatus::Running,
                SessionStatus::Ended,
                SessionStatus::Lost,
            ];
            let mut k = 0;
            loop {
                let status = statuses[k % statuses.len()];
                let ours = state_plain(m.game(), status);
                let serde = state(m.game(), status, None);
                assert_eq!(ours.as_str(), serde.as_str(), "{name}, step {k}");
                if m.game().is_over() {
                    break;
                }
                m.step(&rates, false, &mut rng);
                k += 1;
            }
            assert!(k > 10, "{name}: {k} steps");
        }
    }

    /// The binary frame carries what the JSON says, rounded as `proto::frame` documents: through
    /// a whole game of every built-in scenario, with and without the overlay, the decoded frame
    /// is the parsed JSON with its numbers rounded to f32 (the time kept).
    #[test]
    fn the_binary_frame_round_trips_against_the_json_one() {
        let mut sizes = Vec::new();
        for (name, _) in crate::game::BUILTIN {
            let (mut m, rates, mut rng) = optimal_play(name);
            let mut planner = Planner::new();
            let mut k = 0;
            loop {
                let g = m.game();
                let o = overlay(&mut planner, g);
                for o in [None, Some(&o)] {
                    let json = state(g, SessionStatus::Running, o.cloned());
                    let binary = state_binary(&Plain::of(g, SessionStatus::Running), o);
                    let Ok(ServerMessage::State(parsed)) = serde_json::from_str(json.as_str())
                    else {
                        panic!("{name}: a state")
                    };
                    let decoded = proto::frame::decode(&binary).unwrap();
                    assert_eq!(decoded, proto::frame::as_sent(&parsed), "{name}, step {k}");
                    if k == 0 {
                        sizes.push((name, o.is_some(), json.len(), binary.len()));
                    }
                }
                if m.game().is_over() {
                    break;
                }
                m.step(&rates, false, &mut rng);
                k += 1;
            }
        }
        // Bytes per state, for the docs (cargo test -- --nocapture).
        for (name, overlay, json, binary) in sizes {
            println!("{name} overlay={overlay}: JSON {json} bytes, binary {binary} bytes");
        }
    }
}
