//! A [`Match`] between two steps as a value ([`proto::snapshot::MatchSnapshot`]), and back: the
//! game's state, every controller with its weights, the planner's warm starts. A FACL agent
//! between two steps is its weights and the activation of the current observation, which the
//! restore computes again; its value and noise are written by the next `act` before they are
//! read. What a restored match plays next is what the uninterrupted one would have, bit for bit
//! (the tests below).

use proto::snapshot::{
    ControllerSnapshot, FateSnapshot, MatchSnapshot, PlayerSnapshot, RngSnapshot,
};
use rand_chacha::ChaCha8Rng;

use super::{Controller, Match};
use crate::facl::{FaclAgent, FaclPolicy, PolicyMismatch};
use crate::game::{Game, InvaderFate, PlayerState, Scenario, Vec2};

/// Why a snapshot does not restore.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RestoreError {
    /// It does not fit the scenario (players, fates, controllers).
    #[error("the snapshot does not fit its scenario: {0}")]
    Shape(String),
    #[error("slot {slot}'s policy does not fit: {error}")]
    Policy { slot: usize, error: PolicyMismatch },
    #[error("the generator's state is not valid: {0}")]
    Rng(String),
}

impl Match {
    /// The match as it is between two steps.
    pub fn snapshot(&self) -> MatchSnapshot {
        let g = &self.game;
        MatchSnapshot {
            step: g.steps(),
            players: g
                .players()
                .iter()
                .map(|p| PlayerSnapshot {
                    x: p.pos.x,
                    y: p.pos.y,
                    heading: p.heading,
                    active: p.active,
                })
                .collect(),
            fates: g.fates().iter().map(|f| fate_to_proto(*f)).collect(),
            controllers: self
                .controllers
                .iter()
                .enumerate()
                .map(|(slot, c)| controller_to_proto(c, slot))
                .collect(),
            headings: self.headings.clone(),
            hints: self
                .planner
                .hints()
                .iter()
                .map(|h| h.map(|v| [v.x, v.y]))
                .collect(),
            teacher: self.teacher,
        }
    }

    /// The match `s` describes, in `scenario` (the current game's: its test start where the game
    /// started).
    pub fn restore(scenario: Scenario, s: &MatchSnapshot) -> Result<Self, RestoreError> {
        let n = scenario.players().len();
        if s.controllers.len() != n || s.headings.len() != n {
            return Err(RestoreError::Shape(format!(
                "{} controllers and {} headings for {n} players",
                s.controllers.len(),
                s.headings.len()
            )));
        }
        let controllers = s
            .controllers
            .iter()
            .enumerate()
            .map(|(slot, c)| controller_from_proto(&scenario, slot, c))
            .collect::<Result<Vec<_>, _>>()?;
        let players: Vec<PlayerState> = s
            .players
            .iter()
            .map(|p| PlayerState {
                pos: Vec2::new(p.x, p.y),
                heading: p.heading,
                active: p.active,
            })
            .collect();
        let fates: Vec<InvaderFate> = s.fates.iter().map(|f| fate_from_proto(*f)).collect();
        let mut m = Match::new(Game::new(scenario), controllers);
        m.game
            .restore(&players, &fates, s.step)
            .map_err(RestoreError::Shape)?;
        m.begin_agents();
        m.headings.clone_from(&s.headings);
        m.planner.set_hints(
            s.hints
                .iter()
                .map(|h| h.map(|[x, y]| Vec2::new(x, y)))
                .collect(),
        );
        m.set_teacher(s.teacher);
        Ok(m)
    }
}

fn fate_to_proto(f: InvaderFate) -> FateSnapshot {
    match f {
        InvaderFate::Active => FateSnapshot::Active,
        InvaderFate::Reached { step } => FateSnapshot::Reached { step },
        InvaderFate::Captured { step, by } => FateSnapshot::Captured { step, by },
    }
}

fn fate_from_proto(f: FateSnapshot) -> InvaderFate {
    match f {
        FateSnapshot::Active => InvaderFate::Active,
        FateSnapshot::Reached { step } => InvaderFate::Reached { step },
        FateSnapshot::Captured { step, by } => InvaderFate::Captured { step, by },
    }
}

fn controller_to_proto(c: &Controller, slot: usize) -> ControllerSnapshot {
    match c {
        Controller::Facl { agent, learn } => ControllerSnapshot::Facl {
            learn: *learn,
            policy: Box::new(agent.policy().to_proto(slot)),
        },
        Controller::Apollonius => ControllerSnapshot::Apollonius,
        Controller::Straight => ControllerSnapshot::Straight,
        Controller::External { heading } => ControllerSnapshot::External { heading: *heading },
    }
}

fn controller_from_proto(
    scenario: &Scenario,
    slot: usize,
    c: &ControllerSnapshot,
) -> Result<Controller, RestoreError> {
    Ok(match c {
        ControllerSnapshot::Facl { learn, policy } => {
            let p = FaclPolicy::from_proto(scenario, slot, policy)
                .map_err(|error| RestoreError::Policy { slot, error })?;
            Controller::facl(FaclAgent::new(p), *learn)
        }
        ControllerSnapshot::Stored { policy } => {
            return Err(RestoreError::Shape(format!(
                "slot {slot} plays the stored policy {policy}, which was not read"
            )));
        }
        ControllerSnapshot::Apollonius => Controller::Apollonius,
        ControllerSnapshot::Straight => Controller::Straight,
        ControllerSnapshot::External { heading } => Controller::External { heading: *heading },
    })
}

/// A generator's position.
pub fn rng_snapshot(rng: &ChaCha8Rng) -> RngSnapshot {
    RngSnapshot {
        seed: rng.get_seed().iter().map(|b| format!("{b:02x}")).collect(),
        stream: rng.get_stream(),
        word_pos: rng.get_word_pos().to_string(),
    }
}

/// The generator at the position `s` names.
pub fn rng_restore(s: &RngSnapshot) -> Result<ChaCha8Rng, RestoreError> {
    use rand::SeedableRng;
    let bad = |what: &str| RestoreError::Rng(what.to_owned());
    if s.seed.len() != 64 || !s.seed.is_ascii() {
        return Err(bad("the seed is not 64 hex digits"));
    }
    let mut seed = [0u8; 32];
    for (i, b) in seed.iter_mut().enumerate() {
        *b = u8::from_str_radix(&s.seed[2 * i..2 * i + 2], 16)
            .map_err(|_| bad("the seed is not 64 hex digits"))?;
    }
    let pos: u128 = s
        .word_pos
        .parse()
        .map_err(|_| bad("the word position is not a number"))?;
    let mut rng = ChaCha8Rng::from_seed(seed);
    rng.set_stream(s.stream);
    rng.set_word_pos(pos);
    Ok(rng)
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;
    use rand::{RngExt, SeedableRng};

    use super::*;
    use crate::facl::Rates;
    use crate::game::builtin;

    /// The slot mixes the property draws from: FACL learners (from zeros, exploring), the
    /// Apollonius and straight players, and a person whose inputs are replayed.
    #[derive(Debug, Clone, Copy)]
    enum Kind {
        Facl,
        Apollonius,
        Straight,
        Human,
    }

    fn controller(s: &Scenario, slot: usize, k: Kind) -> Controller {
        match k {
            Kind::Facl => Controller::facl(FaclAgent::new(FaclPolicy::zeros(s, slot)), true),
            Kind::Apollonius => Controller::Apollonius,
            Kind::Straight => Controller::Straight,
            Kind::Human => Controller::External { heading: 0.0 },
        }
    }

    /// A person's heading at `step`: a fixed, irregular schedule.
    fn human_input(slot: usize, step: u64) -> f64 {
        ((step / 37) as f64 * 1.3 + slot as f64).sin() * 3.0
    }

    fn step(m: &mut Match, rng: &mut ChaCha8Rng, kinds: &[Kind]) -> bool {
        let step = m.game().steps();
        for (slot, k) in kinds.iter().enumerate() {
            if matches!(k, Kind::Human) {
                *m.controller_mut(slot) = Controller::External {
                    heading: human_input(slot, step),
                };
            }
        }
        let rates = Rates::for_epoch(m.game().scenario(), 3);
        m.step(&rates, true, rng);
        m.game().is_over()
    }

    /// Everything that must agree, bit for bit: poses, fates, every weight.
    fn fingerprint(m: &Match) -> (Vec<u64>, String) {
        let s = m.snapshot();
        let poses = s
            .players
            .iter()
            .flat_map(|p| [p.x.to_bits(), p.y.to_bits(), p.heading.to_bits()])
            .collect();
        (poses, serde_json::to_string(&s).unwrap())
    }

    fn check(name: &str, kinds: &[Kind], teacher: f64, seed: u64, cut: u64, steps: u64) {
        let s = Scenario::new(builtin(name).unwrap()).unwrap();
        let kinds: Vec<Kind> = (0..s.players().len())
            .map(|i| kinds[i % kinds.len()])
            .collect();
        let controllers = (0..kinds.len())
            .map(|slot| controller(&s, slot, kinds[slot]))
            .collect();
        let mut whole = Match::new(Game::new(s.clone()), controllers);
        whole.set_teacher(teacher);
        let mut cut_one = whole.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut rng2 = rng.clone();
        let mut trajectory = Vec::new();
        for _ in 0..steps {
            let over = step(&mut whole, &mut rng, &kinds);
            trajectory.push(fingerprint(&whole).0);
            if over {
                break;
            }
        }
        // The same game, cut at `cut`: snapshotted, through its JSON, restored.
        let mut restored_trajectory = Vec::new();
        let mut k = 0;
        while k < cut.min(trajectory.len() as u64) {
            step(&mut cut_one, &mut rng2, &kinds);
            restored_trajectory.push(fingerprint(&cut_one).0);
            k += 1;
        }
        let wire = serde_json::to_string(&cut_one.snapshot()).unwrap();
        let back: MatchSnapshot = serde_json::from_str(&wire).unwrap();
        assert_eq!(back, cut_one.snapshot(), "the snapshot round-trips");
        let rng_wire = serde_json::to_string(&rng_snapshot(&rng2)).unwrap();
        let mut rng3 = rng_restore(&serde_json::from_str(&rng_wire).unwrap()).unwrap();
        let mut restored = Match::restore(s.clone(), &back).unwrap();
        assert_eq!(fingerprint(&restored), fingerprint(&cut_one));
        while restored_trajectory.len() < trajectory.len() {
            step(&mut restored, &mut rng3, &kinds);
            restored_trajectory.push(fingerprint(&restored).0);
        }
        assert_eq!(restored_trajectory, trajectory, "{name} cut at {cut}");
        assert_eq!(
            fingerprint(&restored),
            fingerprint(&whole),
            "the weights too"
        );
    }

    #[test]
    fn a_generator_restores_where_it_was() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..13 {
            let _: f64 = rng.random();
        }
        let mut back = rng_restore(&rng_snapshot(&rng)).unwrap();
        let a: Vec<u64> = (0..50).map(|_| rng.random()).collect();
        let b: Vec<u64> = (0..50).map(|_| back.random()).collect();
        assert_eq!(a, b);
        let mut bad = rng_snapshot(&rng);
        bad.seed.pop();
        assert!(rng_restore(&bad).is_err());
    }

    #[test]
    fn a_snapshot_of_another_shape_is_refused() {
        let s = Scenario::new(builtin("paper-two-guards").unwrap()).unwrap();
        let one = Scenario::new(builtin("paper-one-guard").unwrap()).unwrap();
        let m = Match::new(Game::new(s), vec![Controller::Straight; 3]);
        let e = Match::restore(one, &m.snapshot()).unwrap_err();
        assert!(matches!(e, RestoreError::Shape(_)), "{e}");
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

        /// A match snapshotted at a random step and restored plays the same trajectory, bit for
        /// bit, as the uninterrupted one, learners' weights included.
        #[test]
        fn a_restored_match_plays_on_bit_for_bit(
            scenario in prop::sample::select(vec![
                "paper-two-guards", "paper-one-guard", "equal-speeds", "four-guards-two-invaders",
            ]),
            kinds in prop::collection::vec(
                prop::sample::select(vec![Kind::Facl, Kind::Apollonius, Kind::Straight, Kind::Human]),
                1..5,
            ),
            teacher in prop::sample::select(vec![0.0, 0.5]),
            seed in 0u64..1000,
            cut in 0u64..400,
        ) {
            check(scenario, &kinds, teacher, seed, cut, 400);
        }
    }
}
