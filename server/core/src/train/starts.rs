//! Where each game of a session starts: the scenario's test start, or a start drawn for each
//! game (rematches included) from the training regions or across the arena, by the rules
//! `territory eval --starts-from` uses ([`super::eval`]); sessions and the Python environments draw with it. Pure: a seeded generator, no clock.

use proto::Pose;
use proto::Start;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::eval::start_from;
use crate::game::{Game, Scenario};

/// The draws of one session.
#[derive(Debug, Clone)]
pub struct Starts {
    from: Start,
    rng: ChaCha8Rng,
    /// A game to draw on (the draws redraw a start whose game would be over at once).
    scratch: Game,
}

impl Starts {
    pub fn new(scenario: &Scenario, from: Start, seed: u64) -> Self {
        Self {
            from,
            rng: ChaCha8Rng::seed_from_u64(seed),
            scratch: Game::new(scenario.clone()),
        }
    }

    /// Where its generator stands (a snapshot of a session's next draws).
    pub fn rng(&self) -> &ChaCha8Rng {
        &self.rng
    }

    /// The draws of a session restored from a snapshot: from `rng` on.
    pub fn restored(scenario: &Scenario, from: Start, rng: ChaCha8Rng) -> Self {
        Self {
            from,
            rng,
            scratch: Game::new(scenario.clone()),
        }
    }

    /// Draws the next starts from `from`, on the same generator.
    pub fn draw_from(&mut self, from: Start) {
        self.from = from;
    }

    /// Where the draws are: the start they draw from, the generator's seed and its position
    /// (what [`Starts::resume`] takes to draw on exactly as these would).
    pub fn position(&self) -> (Start, [u8; 32], u128) {
        (self.from, self.rng.get_seed(), self.rng.get_word_pos())
    }

    /// Draws on from a [`Starts::position`] (of these draws or of a copy of them).
    pub fn resume(&mut self, from: Start, seed: [u8; 32], word_pos: u128) {
        self.from = from;
        self.rng = ChaCha8Rng::from_seed(seed);
        self.rng.set_word_pos(word_pos);
    }

    /// The next game's start, one pose per player in slot order.
    pub fn draw(&mut self) -> Vec<Pose> {
        let mut out = Vec::with_capacity(self.scratch.players().len());
        start_from(&mut self.scratch, &mut self.rng, self.from, 1.0, &mut out);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::game::builtin;

    fn paper() -> Scenario {
        Scenario::new(builtin("paper-two-guards").unwrap()).unwrap()
    }

    #[test]
    fn drawn_starts_differ_game_to_game_and_a_seed_repeats_them() {
        let s = paper();
        for from in [Start::Regions, Start::Arena] {
            let mut a = Starts::new(&s, from, 5);
            let mut b = Starts::new(&s, from, 5);
            let (a1, a2) = (a.draw(), a.draw());
            assert_ne!(a1, a2, "{from:?}");
            assert_eq!((a1, a2), (b.draw(), b.draw()), "{from:?}");
            assert_ne!(
                Starts::new(&s, from, 6).draw(),
                Starts::new(&s, from, 5).draw()
            );
        }
        let mut test = Starts::new(&s, Start::Scenario, 5);
        let want: Vec<Pose> = s.players().iter().map(|p| p.start).collect();
        assert_eq!((test.draw(), test.draw()), (want.clone(), want));
    }

    #[test]
    fn resumed_draws_go_on_as_the_original_s() {
        let s = paper();
        let mut a = Starts::new(&s, Start::Arena, 9);
        a.draw();
        let (from, seed, pos) = a.position();
        let mut b = Starts::new(&s, Start::Regions, 1);
        b.resume(from, seed, pos);
        assert_eq!((a.draw(), a.draw()), (b.draw(), b.draw()));
    }
}
