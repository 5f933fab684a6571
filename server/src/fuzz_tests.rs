//! Property tests standing in for a fuzzer (cargo fuzz needs nightly): the WebSocket client
//! message decoder and the scenario validator run over a million inputs each without a panic.

use std::f64::consts::PI;

use proptest::prelude::*;
use proptest::test_runner::{Config, FileFailurePersistence};
use proto::ws::ClientMessage;

use crate::game::{Game, Scenario, builtin};

fn config() -> Config {
    Config {
        cases: 1_000_000,
        failure_persistence: Some(Box::new(FileFailurePersistence::Off)),
        ..Config::default()
    }
}

/// A number as JSON may spell it, including ones f64 cannot hold.
fn number() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<f64>().prop_map(|v| format!("{v:e}")),
        any::<i64>().prop_map(|v| v.to_string()),
        Just("1e999".to_owned()),
        Just("-1e999".to_owned()),
        Just("\"NaN\"".to_owned()),
        Just("null".to_owned()),
        Just("true".to_owned()),
        "\"[a-z]{0,8}\"",
    ]
}

/// Client messages: well-formed, nearly well-formed, and noise.
fn client_text() -> impl Strategy<Value = String> {
    let kind = prop_oneof![
        Just("hello"),
        Just("input"),
        Just("overlay"),
        Just("rematch"),
        Just("teleport"),
        Just("")
    ];
    let key = prop_oneof![
        Just("heading"),
        Just("protocol"),
        Just("enabled"),
        Just("x"),
        Just("type")
    ];
    prop_oneof![
        (kind.clone(), key.clone(), number())
            .prop_map(|(t, k, v)| format!("{{\"type\":\"{t}\",\"{k}\":{v}}}")),
        (kind, key.clone(), number(), key, number()).prop_map(|(t, k1, v1, k2, v2)| format!(
            "{{\"type\":\"{t}\",\"{k1}\":{v1},\"{k2}\":{v2}}}"
        )),
        ".{0,64}",
        proptest::collection::vec(any::<u8>(), 0..64)
            .prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
    ]
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn the_client_message_decoder_never_panics(text in client_text()) {
        match proto::json::from_json_str::<ClientMessage>(&text) {
            // JSON cannot spell a non-finite number that f64 accepts.
            Ok(ClientMessage::Input { heading }) => prop_assert!(heading.is_finite()),
            Ok(_) => {}
            Err(e) => {
                // Whatever it was, the socket answers with one of the documented codes.
                let m = crate::http::ws::classify(&text, &e);
                let axum::extract::ws::Message::Text(t) = m else { panic!("errors are text") };
                let code = serde_json::from_str::<serde_json::Value>(t.as_str()).unwrap()["code"].as_str().unwrap().to_owned();
                prop_assert!(["malformed", "unknown_type", "non_finite"].contains(&code.as_str()), "{code}");
            }
        }
    }
}

/// A value for a numeric scenario field: ordinary, extreme or not a number at all.
fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -40.0..40.0f64,
        1 => any::<f64>(),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => Just(-PI),
    ]
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn the_scenario_validator_never_panics(field in 0usize..24, v in value(), sets in 0usize..70, k in 0usize..6) {
        let mut s = builtin("paper-two-guards").unwrap();
        match field {
            0 => s.arena.x_min = v,
            1 => s.arena.x_max = v,
            2 => s.arena.y_min = v,
            3 => s.arena.y_max = v,
            4 => s.territory.center[0] = v,
            5 => s.territory.radius = v,
            6 => s.capture_radius = v,
            7 => s.dt = v,
            8 => s.time_limit = v,
            9 => s.steering_gain = v,
            10 => s.players[0].speed = v,
            11 => s.players[1].start.x = v,
            12 => s.players[2].start.heading = v,
            13 => s.players[2].training_region.x[1] = v,
            14 => s.players[0].training_region.heading[0] = v,
            15 => s.rewards.invader_territory = v,
            16 => s.facl.gamma = v,
            17 => s.facl.alpha0 = v,
            18 => s.facl.sigma0_sq = v,
            19 => s.facl.beta_decay = v,
            20 => s.facl.offset_range = v,
            21 => s.facl.angle_sets = sets,
            22 => s.facl.invader_observed_guards = k,
            _ => s.players.truncate(k.min(3)),
        }
        if let Ok(scenario) = Scenario::new(s) {
            // A scenario that passes runs: a few steps of the game must not panic either.
            let mut g = Game::new(scenario);
            let n = g.players().len();
            for _ in 0..3 {
                g.step(&vec![v; n]);
            }
            prop_assert!(g.players().iter().all(|p| p.pos.x.is_finite() && p.pos.y.is_finite()));
        }
    }
}
