//! The built-in scenarios: the paper's two experiments and a few generalisations.
//!
//! The paper's figure of the training regions is not in its text; the text says only that each
//! test start lies 1.5 units from its player's training region. Our choice: each region is a
//! 5 x 5 square whose nearest edge is 1.5 units from the test start, on the side the test
//! heading points to (guard 1 and the invader face +x, guard 2 faces -y), so training covers the
//! ground each player crosses early in a test episode without containing its test start. Start
//! headings in training are uniform on [-pi, pi].

use std::f64::consts::{FRAC_PI_2, PI};

use proto::{
    ApolloniusSpec, ArenaRule, ArenaSpec, FaclSpec, PlayerSpec, Pose, RegionSpec, RewardSpec, Role,
    ScenarioSpec, TerritorySpec,
};

/// Names and one-line descriptions of the built-in scenarios, in listing order.
pub const BUILTIN: &[(&str, &str)] = &[
    (
        "paper-two-guards",
        "The paper's main experiment: two guards (speed 1) against an invader 30% faster.",
    ),
    (
        "paper-one-guard",
        "The paper's first experiment: guard 2 absent, one guard against the fast invader.",
    ),
    (
        "equal-speeds",
        "One guard and one invader of the same speed (perpendicular bisector).",
    ),
    (
        "four-guards-two-invaders",
        "Four guards against two fast invaders in the paper's arena.",
    ),
];

/// The built-in scenario called `name`, or `None`.
pub fn builtin(name: &str) -> Option<ScenarioSpec> {
    let spec = match name {
        "paper-two-guards" => paper(name, BUILTIN[0].1, vec![guard1(), guard2(), invader()]),
        "paper-one-guard" => paper(name, BUILTIN[1].1, vec![guard1(), invader()]),
        "equal-speeds" => {
            let mut inv = invader();
            inv.speed = 1.0;
            paper(name, BUILTIN[2].1, vec![guard1(), inv])
        }
        "four-guards-two-invaders" => {
            let g3 = player(
                Role::Guard,
                1.0,
                (25.0, 5.0, PI),
                region(18.5, 23.5, 2.5, 7.5),
            );
            let g4 = player(
                Role::Guard,
                1.0,
                (15.0, 15.0, 0.0),
                region(16.5, 21.5, 12.5, 17.5),
            );
            let i2 = player(
                Role::Invader,
                1.3,
                (28.0, 28.0, PI),
                region(21.5, 26.5, 25.5, 30.0),
            );
            paper(
                name,
                BUILTIN[3].1,
                vec![guard1(), guard2(), g3, g4, invader(), i2],
            )
        }
        _ => return None,
    };
    Some(spec)
}

fn paper(name: &str, description: &str, players: Vec<PlayerSpec>) -> ScenarioSpec {
    ScenarioSpec {
        name: name.to_owned(),
        description: description.to_owned(),
        arena: ArenaSpec::default(),
        arena_rule: ArenaRule::Stay,
        territory: TerritorySpec::default(),
        capture_radius: 2.0,
        dt: 0.01,
        time_limit: 60.0,
        steering_gain: 1.0,
        players,
        rewards: RewardSpec::default(),
        facl: FaclSpec::default(),
        apollonius: ApolloniusSpec::default(),
    }
}

fn region(x0: f64, x1: f64, y0: f64, y1: f64) -> RegionSpec {
    RegionSpec {
        x: [x0, x1],
        y: [y0, y1],
        heading: [-PI, PI],
    }
}

fn player(role: Role, speed: f64, (x, y, heading): (f64, f64, f64), r: RegionSpec) -> PlayerSpec {
    PlayerSpec {
        role,
        speed,
        start: Pose { x, y, heading },
        training_region: r,
    }
}

fn guard1() -> PlayerSpec {
    player(
        Role::Guard,
        1.0,
        (5.0, 5.0, 0.0),
        region(6.5, 11.5, 2.5, 7.5),
    )
}

fn guard2() -> PlayerSpec {
    player(
        Role::Guard,
        1.0,
        (25.0, 25.0, -FRAC_PI_2),
        region(22.5, 27.5, 18.5, 23.5),
    )
}

fn invader() -> PlayerSpec {
    player(
        Role::Invader,
        1.3,
        (5.0, 25.0, 0.0),
        region(6.5, 11.5, 22.5, 27.5),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::game::Scenario;

    #[test]
    fn every_builtin_is_valid_and_round_trips_through_json() {
        for (name, _) in BUILTIN {
            let spec = builtin(name).unwrap();
            Scenario::new(spec.clone()).unwrap();
            let json = serde_json::to_string_pretty(&spec).unwrap();
            let back: ScenarioSpec = serde_json::from_str(&json).unwrap();
            assert_eq!(back, spec, "{name}");
        }
    }

    #[test]
    fn test_starts_are_one_and_a_half_units_from_their_training_regions() {
        let spec = builtin("paper-two-guards").unwrap();
        for p in &spec.players {
            let r = p.training_region;
            let dx = (r.x[0] - p.start.x).max(p.start.x - r.x[1]).max(0.0);
            let dy = (r.y[0] - p.start.y).max(p.start.y - r.y[1]).max(0.0);
            assert!((dx.hypot(dy) - 1.5).abs() < 1e-12, "{p:?}");
        }
    }
}
