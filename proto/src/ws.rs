//! The WebSocket protocol of a live session (`/api/sessions/{id}/ws[?token=...]`), JSON text
//! frames, one message per frame, tagged by `type`; in protocol 2 the `state` messages come as
//! binary frames instead (see [`crate::frame`]). See docs/protocol.md.

use serde::{Deserialize, Serialize};

use crate::api::{SessionStatus, SlotInfo};
use crate::scenario::{Role, ScenarioSpec};

/// The protocol version a connection speaks until its client says otherwise, said in `welcome`:
/// 1, JSON text frames only. A client that sends `hello` with 2 gets the same messages with the
/// `state` messages as binary frames (see [`crate::frame`]); a `hello` with a version not in
/// [`PROTOCOLS`] gets an `error` with code `protocol_version` and is closed.
pub const PROTOCOL_VERSION: u32 = 1;

/// Every protocol version this build speaks, said in `welcome`'s `protocols`.
pub const PROTOCOLS: [u32; 2] = [1, 2];

/// Messages a client sends. Their `type` words are [`ClientMessageType`]'s, from the same
/// variants (tested to agree with serde's tags).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, strum::EnumDiscriminants)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
#[strum_discriminants(
    name(ClientMessageType),
    derive(strum::IntoStaticStr, strum::VariantArray),
    strum(serialize_all = "snake_case")
)]
pub enum ClientMessage {
    /// Optional: the protocol version the client speaks (1 by default; 2 asks for binary state
    /// frames from the next tick on).
    Hello { protocol: u32 },
    /// The desired heading U of the client's slot, radians from the x axis (any finite value;
    /// only U - theta wrapped to [-pi, pi) matters). Holds until the next `input`.
    Input { heading: f64 },
    /// Ask for (or stop) the Apollonius overlay in this connection's `state` messages.
    Overlay { enabled: bool },
    /// After `ended`: start the game again from the test starts (players only).
    Rematch {},
}

impl ClientMessageType {
    /// The `type` of a message of this kind, as the wire writes it.
    pub fn as_str(self) -> &'static str {
        self.into()
    }

    /// The kind whose `type` is `word`, if a client message has it.
    pub fn of(word: &str) -> Option<Self> {
        crate::parse_word(word).ok()
    }
}

/// Messages the server sends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    /// First message on every connection.
    Welcome(Box<Welcome>),
    /// Sent when the lifecycle changes.
    Status(StatusMessage),
    /// One per tick (100 per second of game time at speed 1).
    State(StateMessage),
    /// The game is over.
    Ended(EndedMessage),
    /// A request was refused or malformed; see docs/protocol.md for which close the connection.
    Error(ErrorMessage),
    /// The session goes on elsewhere (this node is stopping): the socket closes with 1012
    /// next; reconnect to `ws_url`, a player with the `reconnect` token its `welcome` gave.
    Moved(MovedMessage),
    /// The session went on after its node stopped without handing it over: from `tick`, the
    /// last checkpoint's, so the game since then was played again. Sent after `welcome`.
    Resumed(ResumedMessage),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct MovedMessage {
    /// The session's WebSocket URL where it goes on (the same id).
    pub ws_url: String,
    /// A player's token for the slot there (the one its `welcome` gave, still current).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reconnect: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ResumedMessage {
    /// The game's step it went on from.
    pub tick: u64,
    /// Whether it went on from a checkpoint (its node was lost) rather than a hand-off.
    pub rewound: bool,
}

/// Who the connection is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Identity {
    /// Controls `slot`.
    Player { slot: usize, role: Role },
    /// Watches; cannot steer.
    Spectator,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Welcome {
    /// The version this connection speaks now: 1 (see `hello`).
    pub protocol: u32,
    /// Every version the server speaks; a client may ask for any of them with `hello`.
    #[serde(default)]
    pub protocols: Vec<u32>,
    pub session: String,
    pub you: Identity,
    pub status: SessionStatus,
    pub scenario: ScenarioSpec,
    pub slots: Vec<SlotInfo>,
    /// Seconds of game time per tick.
    pub dt: f64,
    /// Game seconds per real second.
    pub speed: f64,
    /// For a player: the token that reclaims this slot after this connection closes (the one
    /// presented is used up).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reconnect: Option<String>,
    /// The current game's start, one per player in slot order (the scenario's own test start
    /// unless the session draws its starts; `scenario` says the same in its players' `start`).
    #[serde(default)]
    pub starts: Vec<crate::Pose>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct StatusMessage {
    pub status: SessionStatus,
    /// Seconds left of the countdown, while counting down.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub countdown: Option<f64>,
    /// A new game's start (after a rematch), one per player in slot order.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub starts: Option<Vec<crate::Pose>>,
}

/// One player in a `state`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct PlayerState {
    pub slot: usize,
    pub role: Role,
    pub x: f64,
    pub y: f64,
    pub heading: f64,
    pub active: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct StateMessage {
    /// Steps since the game started.
    pub tick: u64,
    /// Game seconds since the game started.
    pub time: f64,
    pub status: SessionStatus,
    pub players: Vec<PlayerState>,
    /// Present when this connection asked for it with `overlay`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub overlay: Option<Overlay>,
}

/// The Apollonius construction at this tick, for drawing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Overlay {
    /// One per (guard, active invader) pair: eqs. (29)-(30).
    pub circles: Vec<OverlayCircle>,
    /// One per active invader: the optimal point every player heads for.
    pub optimal: Vec<OverlayPoint>,
}

/// The shape of a dominance boundary in the overlay.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum OverlayShape {
    Circle,
    Line,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct OverlayCircle {
    pub guard: usize,
    pub invader: usize,
    /// `circle` (centre and radius) or `line` (the perpendicular bisector at equal speeds:
    /// through `centre`, normal `normal`).
    pub kind: OverlayShape,
    pub centre: [f64; 2],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal: Option<[f64; 2]>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct OverlayPoint {
    pub invader: usize,
    pub point: [f64; 2],
    /// The payoff if play ended there.
    pub payoff: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct EndedMessage {
    /// `captured`, `reached`, `mixed` or `timeout`.
    pub outcome: crate::Outcome,
    pub payoff: f64,
    /// The payoff optimal play reaches from the same start.
    pub optimal_payoff: f64,
    pub time: f64,
    /// The stored game, for replay (`GET /api/games/{id}`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub game: Option<String>,
    /// Why the game was not stored, when it was not: a machine-only session over its budget of
    /// stored games, a data directory low on space, or a storage failure.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub not_stored: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ErrorMessage {
    /// `malformed`, `unknown_type`, `protocol_version`, `not_a_player`, `non_finite`,
    /// `not_ended`, `rate_limited`, `too_large`.
    pub code: crate::ErrorCode,
    pub message: String,
}

#[cfg(test)]
mod tests {
    #[test]
    fn client_message_types_are_serde_s_tags() {
        use strum::VariantArray;
        let samples = [
            super::ClientMessage::Hello { protocol: 1 },
            super::ClientMessage::Input { heading: 0.0 },
            super::ClientMessage::Overlay { enabled: true },
            super::ClientMessage::Rematch {},
        ];
        assert_eq!(samples.len(), super::ClientMessageType::VARIANTS.len());
        for m in samples {
            let json = serde_json::to_value(&m).unwrap();
            let kind = super::ClientMessageType::from(&m);
            assert_eq!(json["type"], kind.as_str());
            assert_eq!(super::ClientMessageType::of(kind.as_str()), Some(kind));
        }
        assert_eq!(super::ClientMessageType::of("teleport"), None);
    }
}
