//! The binary state frame of protocol 2: the `state` message in 16 + 16 n bytes (n players)
//! instead of about 110 n bytes of JSON. A connection gets it after sending
//! `{"type":"hello","protocol":2}`; everything else (welcome, status, ended, errors) stays JSON
//! text, and JSON stays the reference: the frame carries the same fields, positions, headings and
//! overlay numbers rounded to `f32` (the game time stays `f64`). See docs/protocol.md.
//!
//! Little-endian throughout:
//!
//! ```text
//! offset  size  field
//! 0       1     kind: 1 = state, 2 = state with the overlay
//! 1       1     status: 0 waiting, 1 countdown, 2 running, 3 ended, 4 lost
//! 2       2     n: the number of players (u16)
//! 4       4     tick (u32; saturates, a game lasts far fewer steps)
//! 8       8     time (f64, game seconds)
//! 16      16 n  players in slot order: slot (u16), role (u8: 0 guard, 1 invader),
//!               active (u8: 0 or 1), x, y, heading (f32 each)
//! kind 2 only, after the players:
//!         2     c: the number of circles (u16)
//!         2     m: the number of optimal points (u16)
//!         24 c  circles: guard (u16), invader (u16), shape (u8: 0 circle, 1 line), 3 zero
//!               bytes, centre x, centre y (f32), then radius and 0 for a circle, or the
//!               normal's x and y for a line (f32)
//!         16 m  optimal points: invader (u16), 2 zero bytes, point x, point y, payoff (f32)
//! ```
//!
//! Pure code: no I/O.

use crate::api::SessionStatus;
use crate::scenario::Role;
use crate::ws::{Overlay, OverlayCircle, OverlayPoint, OverlayShape, PlayerState, StateMessage};

/// The kind byte of a state without the overlay.
pub const KIND_STATE: u8 = 1;
/// The kind byte of a state with the overlay.
pub const KIND_STATE_OVERLAY: u8 = 2;
/// Bytes before the players.
pub const HEADER: usize = 16;
/// Bytes per player.
pub const PLAYER: usize = 16;
const CIRCLE: usize = 24;
const POINT: usize = 16;

/// Why bytes are not a state frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("a state frame is at least {HEADER} bytes, this one {0}")]
    Short(usize),
    #[error("unknown frame kind {0}")]
    Kind(u8),
    #[error("unknown {field} code {code}")]
    Code { field: &'static str, code: u8 },
    #[error("the frame says {expected} bytes, it has {actual}")]
    Length { expected: usize, actual: usize },
}

fn status_code(s: SessionStatus) -> u8 {
    match s {
        SessionStatus::Waiting => 0,
        SessionStatus::Countdown => 1,
        SessionStatus::Running => 2,
        SessionStatus::Ended => 3,
        SessionStatus::Lost => 4,
    }
}

fn status_of(c: u8) -> Result<SessionStatus, FrameError> {
    Ok(match c {
        0 => SessionStatus::Waiting,
        1 => SessionStatus::Countdown,
        2 => SessionStatus::Running,
        3 => SessionStatus::Ended,
        4 => SessionStatus::Lost,
        code => {
            return Err(FrameError::Code {
                field: "status",
                code,
            });
        }
    })
}

fn count(n: usize) -> [u8; 2] {
    u16::try_from(n).unwrap_or(u16::MAX).to_le_bytes()
}

fn f32s(out: &mut Vec<u8>, xs: &[f64]) {
    for &x in xs {
        out.extend_from_slice(&(x as f32).to_le_bytes());
    }
}

/// Appends the frame of a state to `out`: the players in slot order, and the overlay when given.
/// At most `u16::MAX` players, circles and points are written (a scenario has far fewer).
pub fn encode_state(
    out: &mut Vec<u8>,
    tick: u64,
    time: f64,
    status: SessionStatus,
    players: impl ExactSizeIterator<Item = PlayerState>,
    overlay: Option<&Overlay>,
) {
    let n = players.len().min(u16::MAX as usize);
    out.reserve(HEADER + PLAYER * n);
    out.push(if overlay.is_some() {
        KIND_STATE_OVERLAY
    } else {
        KIND_STATE
    });
    out.push(status_code(status));
    out.extend_from_slice(&count(n));
    out.extend_from_slice(&u32::try_from(tick).unwrap_or(u32::MAX).to_le_bytes());
    out.extend_from_slice(&time.to_le_bytes());
    for p in players.take(n) {
        out.extend_from_slice(&count(p.slot));
        out.push(match p.role {
            Role::Guard => 0,
            Role::Invader => 1,
        });
        out.push(u8::from(p.active));
        f32s(out, &[p.x, p.y, p.heading]);
    }
    let Some(o) = overlay else { return };
    let (c, m) = (
        o.circles.len().min(u16::MAX as usize),
        o.optimal.len().min(u16::MAX as usize),
    );
    out.reserve(4 + CIRCLE * c + POINT * m);
    out.extend_from_slice(&count(c));
    out.extend_from_slice(&count(m));
    for k in o.circles.iter().take(c) {
        out.extend_from_slice(&count(k.guard));
        out.extend_from_slice(&count(k.invader));
        out.extend_from_slice(&[u8::from(k.kind == OverlayShape::Line), 0, 0, 0]);
        let [a, b] = match k.kind {
            OverlayShape::Circle => [k.radius.unwrap_or(0.0), 0.0],
            OverlayShape::Line => k.normal.unwrap_or([0.0, 0.0]),
        };
        f32s(out, &[k.centre[0], k.centre[1], a, b]);
    }
    for p in o.optimal.iter().take(m) {
        out.extend_from_slice(&count(p.invader));
        out.extend_from_slice(&[0, 0]);
        f32s(out, &[p.point[0], p.point[1], p.payoff]);
    }
}

/// The frame of `msg`.
pub fn encode(msg: &StateMessage) -> Vec<u8> {
    let mut out = Vec::new();
    encode_state(
        &mut out,
        msg.tick,
        msg.time,
        msg.status,
        msg.players.iter().copied(),
        msg.overlay.as_ref(),
    );
    out
}

/// Reads little-endian fields from a frame whose length was checked.
struct Cursor<'a>(&'a [u8]);

impl Cursor<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let (head, rest) = self.0.split_at(N);
        self.0 = rest;
        head.try_into().expect("N bytes")
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u16(&mut self) -> usize {
        u16::from_le_bytes(self.take()) as usize
    }
    fn f32(&mut self) -> f64 {
        f64::from(f32::from_le_bytes(self.take()))
    }
}

fn need(frame: &[u8], expected: usize) -> Result<(), FrameError> {
    if frame.len() < expected {
        return Err(FrameError::Length {
            expected,
            actual: frame.len(),
        });
    }
    Ok(())
}

/// The state a frame carries. Refuses frames that are short, long, or carry unknown codes.
pub fn decode(frame: &[u8]) -> Result<StateMessage, FrameError> {
    let mut c = Cursor(frame);
    let header = decode_header(frame, &mut c)?;
    let mut expected = HEADER + PLAYER * header.players;
    need(frame, expected)?;
    let players = (0..header.players)
        .map(|_| decode_player(&mut c))
        .collect::<Result<_, _>>()?;
    let overlay = if header.kind == KIND_STATE_OVERLAY {
        Some(decode_overlay(frame, &mut c, &mut expected)?)
    } else {
        None
    };
    if frame.len() != expected {
        return Err(FrameError::Length {
            expected,
            actual: frame.len(),
        });
    }
    Ok(StateMessage {
        tick: header.tick,
        time: header.time,
        status: header.status,
        players,
        overlay,
    })
}

/// What the first `HEADER` bytes say.
struct Header {
    kind: u8,
    status: SessionStatus,
    /// How many players follow.
    players: usize,
    tick: u64,
    time: f64,
}

/// The header, from a frame at least `HEADER` bytes long with a known kind and status.
fn decode_header(frame: &[u8], c: &mut Cursor) -> Result<Header, FrameError> {
    if frame.len() < HEADER {
        return Err(FrameError::Short(frame.len()));
    }
    let kind = c.u8();
    if kind != KIND_STATE && kind != KIND_STATE_OVERLAY {
        return Err(FrameError::Kind(kind));
    }
    let status = status_of(c.u8())?;
    let players = c.u16();
    let tick = u64::from(u32::from_le_bytes(c.take()));
    let time = f64::from_le_bytes(c.take());
    Ok(Header {
        kind,
        status,
        players,
        tick,
        time,
    })
}

/// One player's `PLAYER` bytes.
fn decode_player(c: &mut Cursor) -> Result<PlayerState, FrameError> {
    let slot = c.u16();
    let role = match c.u8() {
        0 => Role::Guard,
        1 => Role::Invader,
        code => {
            return Err(FrameError::Code {
                field: "role",
                code,
            });
        }
    };
    let active = match c.u8() {
        0 => false,
        1 => true,
        code => {
            return Err(FrameError::Code {
                field: "active",
                code,
            });
        }
    };
    let (x, y, heading) = (c.f32(), c.f32(), c.f32());
    Ok(PlayerState {
        slot,
        role,
        x,
        y,
        heading,
        active,
    })
}

/// The overlay after the players: its two counts, then as many circles and optimal points.
/// `expected`, the frame's length so far, grows by what the overlay says it holds.
fn decode_overlay(
    frame: &[u8],
    c: &mut Cursor,
    expected: &mut usize,
) -> Result<Overlay, FrameError> {
    *expected += 4;
    need(frame, *expected)?;
    let (nc, nm) = (c.u16(), c.u16());
    *expected += CIRCLE * nc + POINT * nm;
    need(frame, *expected)?;
    let circles = (0..nc)
        .map(|_| decode_circle(c))
        .collect::<Result<_, _>>()?;
    let optimal = (0..nm).map(|_| decode_point(c)).collect();
    Ok(Overlay { circles, optimal })
}

/// One circle's (or line's) `CIRCLE` bytes.
fn decode_circle(c: &mut Cursor) -> Result<OverlayCircle, FrameError> {
    let (guard, invader) = (c.u16(), c.u16());
    let [shape, ..] = c.take::<4>();
    let centre = [c.f32(), c.f32()];
    let (a, b) = (c.f32(), c.f32());
    Ok(match shape {
        0 => OverlayCircle {
            guard,
            invader,
            kind: OverlayShape::Circle,
            centre,
            radius: Some(a),
            normal: None,
        },
        1 => OverlayCircle {
            guard,
            invader,
            kind: OverlayShape::Line,
            centre,
            radius: None,
            normal: Some([a, b]),
        },
        code => {
            return Err(FrameError::Code {
                field: "shape",
                code,
            });
        }
    })
}

/// One optimal point's `POINT` bytes.
fn decode_point(c: &mut Cursor) -> OverlayPoint {
    let invader = c.u16();
    c.take::<2>();
    OverlayPoint {
        invader,
        point: [c.f32(), c.f32()],
        payoff: c.f32(),
    }
}

/// `msg` as the frame carries it: every number but the time rounded to `f32`. `decode(encode(m))`
/// is `as_sent(m)` (tested).
pub fn as_sent(msg: &StateMessage) -> StateMessage {
    let r = |x: f64| f64::from(x as f32);
    let mut m = msg.clone();
    for p in &mut m.players {
        (p.x, p.y, p.heading) = (r(p.x), r(p.y), r(p.heading));
    }
    if let Some(o) = &mut m.overlay {
        for k in &mut o.circles {
            k.centre = k.centre.map(r);
            k.radius = k.radius.map(r);
            k.normal = k.normal.map(|n| n.map(r));
        }
        for p in &mut o.optimal {
            p.point = p.point.map(r);
            p.payoff = r(p.payoff);
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    fn player(slot: usize, role: Role, x: f64, active: bool) -> PlayerState {
        PlayerState {
            slot,
            role,
            x,
            y: 30.0 - x,
            heading: -std::f64::consts::PI + x / 10.0,
            active,
        }
    }

    fn state(overlay: bool) -> StateMessage {
        StateMessage {
            tick: 1234,
            time: 12.34,
            status: SessionStatus::Running,
            players: vec![
                player(0, Role::Guard, 5.123_456_789, true),
                player(1, Role::Guard, 25.0 / 3.0, false),
                player(2, Role::Invader, 0.1, true),
            ],
            overlay: overlay.then(|| Overlay {
                circles: vec![
                    OverlayCircle {
                        guard: 0,
                        invader: 2,
                        kind: OverlayShape::Circle,
                        centre: [1.0 / 3.0, 7.7],
                        radius: Some(2.0f64.sqrt()),
                        normal: None,
                    },
                    OverlayCircle {
                        guard: 1,
                        invader: 2,
                        kind: OverlayShape::Line,
                        centre: [4.0, 5.0],
                        radius: None,
                        normal: Some([0.6, -0.8]),
                    },
                ],
                optimal: vec![OverlayPoint {
                    invader: 2,
                    point: [22.5, 8.25],
                    payoff: 5.171_234_567_891_234,
                }],
            }),
        }
    }

    #[test]
    fn a_state_round_trips_as_sent() {
        for overlay in [false, true] {
            let m = state(overlay);
            let frame = encode(&m);
            let extra = if overlay { 4 + 2 * CIRCLE + POINT } else { 0 };
            assert_eq!(frame.len(), HEADER + 3 * PLAYER + extra);
            assert_eq!(decode(&frame).unwrap(), as_sent(&m));
            // What rounding costs: under 1e-6 of the arena's size.
            let back = decode(&frame).unwrap();
            for (a, b) in m.players.iter().zip(&back.players) {
                assert!((a.x - b.x).abs() <= 30.0 * f64::from(f32::EPSILON));
            }
            assert_eq!(back.time, m.time);
        }
    }

    #[test]
    fn every_status_round_trips() {
        for s in [
            SessionStatus::Waiting,
            SessionStatus::Countdown,
            SessionStatus::Running,
            SessionStatus::Ended,
            SessionStatus::Lost,
        ] {
            let mut m = state(false);
            m.status = s;
            assert_eq!(decode(&encode(&m)).unwrap().status, s);
        }
    }

    #[test]
    fn bad_frames_are_refused_with_the_reason() {
        let good = encode(&state(true));
        assert_eq!(decode(&good[..10]), Err(FrameError::Short(10)));
        let mut bad = good.clone();
        bad[0] = 9;
        assert_eq!(decode(&bad), Err(FrameError::Kind(9)));
        let mut bad = good.clone();
        bad[1] = 7;
        assert_eq!(
            decode(&bad),
            Err(FrameError::Code {
                field: "status",
                code: 7
            })
        );
        assert_eq!(
            decode(&good[..good.len() - 1]),
            Err(FrameError::Length {
                expected: good.len(),
                actual: good.len() - 1
            })
        );
        let mut long = good.clone();
        long.push(0);
        assert!(matches!(decode(&long), Err(FrameError::Length { .. })));
        // Every truncation is refused, none panics.
        for k in 0..good.len() {
            assert!(decode(&good[..k]).is_err(), "{k}");
        }
    }

    /// The browser's decoder (web/js/frame.js) is tested on frames this build writes: the
    /// fixtures under web/tests/fixtures are these frames and the JSON they decode to. After a
    /// change of layout, `TERRITORY_BLESS=1 cargo test -p territory-proto frame` writes them anew.
    #[test]
    fn the_web_client_s_fixtures_are_this_build_s_frames() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../web/tests/fixtures");
        for (name, overlay) in [("state-v2", false), ("state-v2-overlay", true)] {
            let m = state(overlay);
            let frame = encode(&m);
            let json = serde_json::to_string_pretty(&crate::ws::ServerMessage::State(as_sent(&m)))
                .unwrap()
                + "\n";
            let (bin_path, json_path) = (
                dir.join(format!("{name}.bin")),
                dir.join(format!("{name}.json")),
            );
            if std::env::var_os("TERRITORY_BLESS").is_some() {
                std::fs::create_dir_all(&dir).unwrap();
                std::fs::write(&bin_path, &frame).unwrap();
                std::fs::write(&json_path, &json).unwrap();
            }
            let again = "regenerate with TERRITORY_BLESS=1 cargo test -p territory-proto frame";
            assert_eq!(
                std::fs::read(&bin_path).ok(),
                Some(frame),
                "{name}.bin: {again}"
            );
            assert_eq!(
                std::fs::read_to_string(&json_path).ok(),
                Some(json),
                "{name}.json: {again}"
            );
        }
    }
}
