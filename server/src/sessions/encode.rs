//! Every message a session sends, encoded once: a tick's state (with and without the overlay),
//! status changes, the end of a game, the welcome.

use proto::ws::{Identity, PROTOCOL_VERSION, Welcome};

use super::*;

pub(super) fn json(msg: &ServerMessage) -> Utf8Bytes {
    // Every ServerMessage is plain data with finite numbers replaced below; serialization cannot
    // fail for these types.
    Utf8Bytes::from(serde_json::to_string(msg).unwrap_or_else(|_| {
        String::from("{\"type\":\"error\",\"code\":\"internal\",\"message\":\"serialization\"}")
    }))
}

/// A tick's state, with the overlay when given.
pub(super) fn state(g: &Game, status: SessionStatus, overlay: Option<Overlay>) -> Utf8Bytes {
    json(&ServerMessage::State(StateMessage {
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
pub(super) fn status(status: SessionStatus, countdown: Option<f64>) -> Utf8Bytes {
    json(&ServerMessage::Status(StatusMessage { status, countdown }))
}

/// The end of a game: its outcome, payoffs, and where it is stored (or why not).
pub(super) fn ended(
    info: &GameInfo,
    game: Option<String>,
    not_stored: Option<String>,
) -> Utf8Bytes {
    json(&ServerMessage::Ended(EndedMessage {
        outcome: info.outcome,
        payoff: info.payoff,
        optimal_payoff: info.optimal_payoff,
        time: info.time,
        game,
        not_stored,
    }))
}

/// The first message of a connection: who it is, the session's scenario and slots, the status,
/// and (for a player) the token that reclaims its slot after a drop.
pub fn welcome(session: &SessionHandle, you: Identity, reconnect: Option<String>) -> Utf8Bytes {
    json(&ServerMessage::Welcome(Box::new(Welcome {
        protocol: PROTOCOL_VERSION,
        session: session.id.clone(),
        you,
        status: session.status(),
        scenario: session.scenario.spec().clone(),
        slots: session.slot_infos(),
        dt: session.scenario.spec().dt,
        speed: session.speed,
        reconnect,
    })))
}
