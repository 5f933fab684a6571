//! The end of a game as pure code told its events, like [`super::lifecycle`]: a finished game
//! waits for the optimal payoff from its start, is handed to the storage writer, and its
//! `ended` message goes out once the writer answered (or at once, with the reason, when it is
//! not stored). The actor tells it what happened and does what it says; nothing here waits.

use proto::api::GameInfo;

use super::recording::Recording;

/// Where the end of the last game stands.
#[derive(Debug, Default)]
pub enum Ending {
    /// No finished game is waiting for its `ended` message.
    #[default]
    Idle,
    /// The game is over; the optimal payoff from its start is not known yet.
    Optimal {
        info: GameInfo,
        recording: Recording,
    },
    /// Handed to the storage writer, whose answer is awaited.
    Storing { info: GameInfo },
}

/// What the actor does next.
#[derive(Debug)]
pub enum Do {
    Nothing,
    /// Hand the game to the storage writer (then tell [`Ending::queued`]).
    Store {
        info: GameInfo,
        recording: Recording,
    },
    /// Publish the game's `ended`: stored as `game`, or not, for the reason given.
    Publish {
        info: GameInfo,
        game: Option<String>,
        not_stored: Option<String>,
    },
}

impl Ending {
    /// Whether a finished game's `ended` is not out yet (until then, it has not ended for its
    /// players: no rematch).
    pub fn pending(&self) -> bool {
        !matches!(self, Ending::Idle)
    }

    /// The game `info` is over, recorded as `recording`; `optimal` is the payoff of optimal
    /// play from its start when already known.
    pub fn over(&mut self, info: GameInfo, recording: Recording, optimal: Option<f64>) -> Do {
        *self = Ending::Optimal { info, recording };
        match optimal {
            Some(v) => self.optimal(v),
            None => Do::Nothing,
        }
    }

    /// The optimal payoff from the game's start is known.
    pub fn optimal(&mut self, v: f64) -> Do {
        match std::mem::take(self) {
            Ending::Optimal {
                mut info,
                recording,
            } => {
                info.optimal_payoff = v;
                Do::Store { info, recording }
            }
            other => {
                *self = other;
                Do::Nothing
            }
        }
    }

    /// The game handed over by [`Do::Store`] was queued (`Ok`), or not, for the reason given.
    pub fn queued(&mut self, info: GameInfo, queued: Result<(), String>) -> Do {
        match queued {
            Ok(()) => {
                *self = Ending::Storing { info };
                Do::Nothing
            }
            Err(reason) => {
                *self = Ending::Idle;
                Do::Publish {
                    info,
                    game: None,
                    not_stored: Some(reason),
                }
            }
        }
    }

    /// The storage writer answered: stored, or not, for the reason given.
    pub fn stored(&mut self, stored: Result<(), String>) -> Do {
        match std::mem::take(self) {
            Ending::Storing { info } => {
                let (game, not_stored) = match stored {
                    Ok(()) => (Some(info.id.clone()), None),
                    Err(reason) => (None, Some(reason)),
                };
                Do::Publish {
                    info,
                    game,
                    not_stored,
                }
            }
            other => {
                *self = other;
                Do::Nothing
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::Outcome;

    fn info() -> GameInfo {
        GameInfo {
            id: "g-1".into(),
            session: "s-1".into(),
            scenario: "paper-two-guards".into(),
            players: vec![],
            outcome: Outcome::Captured,
            payoff: 4.0,
            optimal_payoff: 0.0,
            time: 12.0,
            steps: 1200,
            finished_ms: 0,
        }
    }

    fn rec() -> Recording {
        let mut r = Recording::new(1, 100);
        r.frame([[1.0, 2.0, 0.0, 1.0]].into_iter());
        r
    }

    #[test]
    fn a_game_waits_for_its_optimal_payoff_then_is_stored_then_announced() {
        let mut e = Ending::default();
        assert!(!e.pending());
        assert!(matches!(e.over(info(), rec(), None), Do::Nothing));
        assert!(e.pending());
        // A storage answer before anything was stored changes nothing.
        assert!(matches!(e.stored(Ok(())), Do::Nothing));
        let Do::Store { info, recording } = e.optimal(5.17) else {
            panic!("the game is stored once its optimal payoff is known")
        };
        assert_eq!(info.optimal_payoff, 5.17);
        assert_eq!(recording.frames().len(), 1);
        // A second optimal payoff (a late answer) does nothing.
        assert!(matches!(e.queued(info, Ok(())), Do::Nothing));
        assert!(matches!(e.optimal(1.0), Do::Nothing));
        assert!(e.pending());
        let Do::Publish {
            info,
            game,
            not_stored,
        } = e.stored(Ok(()))
        else {
            panic!("stored: announced")
        };
        assert_eq!((game.as_deref(), not_stored), (Some("g-1"), None));
        assert_eq!(info.optimal_payoff, 5.17);
        assert!(!e.pending());
    }

    #[test]
    fn a_game_with_its_optimal_payoff_known_is_stored_at_once() {
        let mut e = Ending::default();
        assert!(matches!(e.over(info(), rec(), Some(3.0)), Do::Store { .. }));
    }

    #[test]
    fn a_game_not_stored_is_announced_with_the_reason() {
        let mut e = Ending::default();
        let Do::Store { info, .. } = e.over(info(), rec(), Some(3.0)) else {
            panic!()
        };
        let Do::Publish {
            game, not_stored, ..
        } = e.queued(info, Err("over budget".into()))
        else {
            panic!()
        };
        assert_eq!((game, not_stored.as_deref()), (None, Some("over budget")));
        assert!(!e.pending());
        let mut e = Ending::default();
        let Do::Store { info, .. } = e.over(self::info(), rec(), Some(3.0)) else {
            panic!()
        };
        e.queued(info, Ok(()));
        let Do::Publish {
            game, not_stored, ..
        } = e.stored(Err("disk full".into()))
        else {
            panic!()
        };
        assert_eq!((game, not_stored.as_deref()), (None, Some("disk full")));
    }
}
