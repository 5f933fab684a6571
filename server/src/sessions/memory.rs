//! What a live session holds in memory, counted in bytes at its admission, and the budget that
//! admits it: a share per address and a machine total. A session's cost is known before it
//! starts (its controllers' rule bases, the bound on its recording) and does not grow after, so
//! counting it at the door bounds what every session together may hold. Pure: the registry
//! feeds it the sessions it holds.

use crate::policies::Controller;

/// What a session holds besides its controllers and its recording: its handle, actor, game,
/// the planner's and the frames' buffers, its channels. An upper bound: the RSS a session of
/// Apollonius players adds, measured by `tests/tests/hostile.rs` over a hundred of them, is
/// under a third of it.
pub const BASE_BYTES: u64 = 64 * 1024;

/// The bytes a session of `controllers` (one per slot, policies loaded) holds at most, with
/// its games of at most `steps` steps recorded in `max_points` player-frames.
pub fn session_bytes(controllers: &[Controller], steps: u64, max_points: usize) -> u64 {
    let rules: u64 = controllers.iter().map(|c| c.heap_bytes() as u64).sum();
    BASE_BYTES
        + rules
        + super::recording::Recording::max_bytes(controllers.len(), max_points, steps)
}

/// What [`session_bytes`] will be, from the scenario and the slots alone, before any policy is
/// read: a FACL slot is counted at its scenario's rule base (a stored policy it names may see
/// the game otherwise and hold more or fewer rules; the count after loading is the exact one).
/// A request refused here costs no policy read.
pub fn door_bytes(
    scenario: &crate::game::Scenario,
    slots: &[proto::api::Controller],
    max_points: usize,
) -> u64 {
    let rules: u64 = slots
        .iter()
        .enumerate()
        .filter(|(_, c)| matches!(c, proto::api::Controller::Facl { .. }))
        .map(|(slot, _)| {
            (std::mem::size_of::<crate::facl::FaclAgent>()
                + crate::facl::new_heap_bytes(scenario, slot)) as u64
        })
        .sum();
    BASE_BYTES
        + rules
        + super::recording::Recording::max_bytes(slots.len(), max_points, scenario.max_steps())
}

/// The sessions' memory budget: bytes in all, and held by one address.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MemoryBudget {
    pub total: u64,
    pub per_address: u64,
}

/// Why a session's memory does not fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MemoryOver {
    /// Its address already holds `used` of its `limit`.
    Address { used: u64, limit: u64 },
    /// The node's sessions already hold `used` of its `limit`.
    Total { used: u64, limit: u64 },
}

/// Whether a session costing `cost` fits beside what its address (`of_address`) and every
/// session (`total`) hold already. The address's share is checked first: a client over it is
/// told what it may free, not that the machine is full.
pub fn admit(
    cost: u64,
    of_address: u64,
    total: u64,
    budget: MemoryBudget,
) -> Result<(), MemoryOver> {
    if of_address.saturating_add(cost) > budget.per_address {
        return Err(MemoryOver::Address {
            used: of_address,
            limit: budget.per_address,
        });
    }
    if total.saturating_add(cost) > budget.total {
        return Err(MemoryOver::Total {
            used: total,
            limit: budget.total,
        });
    }
    Ok(())
}

/// `n` bytes for a person: `1.3 MiB`.
pub fn mib(n: u64) -> String {
    format!("{:.1} MiB", n as f64 / (1024.0 * 1024.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::facl::{FaclAgent, FaclPolicy};
    use crate::game::{Scenario, builtin};

    const MB: u64 = 1024 * 1024;

    fn paper() -> Scenario {
        Scenario::new(builtin("paper-two-guards").unwrap()).unwrap()
    }

    #[test]
    fn a_session_costs_its_rule_bases_its_recording_and_a_base() {
        let s = paper();
        // The paper's three learners: 490 + 490 + 24,010 rules of 16 bytes.
        let learners: Vec<Controller> = (0..3)
            .map(|slot| Controller::facl(FaclAgent::new(FaclPolicy::zeros(&s, slot)), true))
            .collect();
        let machines: Vec<Controller> = (0..3).map(|_| Controller::Apollonius).collect();
        let steps = s.max_steps();
        let learning = session_bytes(&learners, steps, 60_000);
        let optimal = session_bytes(&machines, steps, 60_000);
        let rules = (490 + 490 + 24_010) * 16;
        let agents = 3 * std::mem::size_of::<FaclAgent>() as u64;
        assert!(
            (learning - optimal).abs_diff(rules + agents) < 1024,
            "{learning} - {optimal} against {rules} + {agents}"
        );
        // A 6,000-step game of 3 players fits in 60,000 player-frames at full resolution:
        // 6,001 frames held in 24 blocks of 256, and the ended game's record.
        let recording = 24 * 256 * 3 * 16 + 6_001 * (24 + 3 * 16);
        assert_eq!(optimal, BASE_BYTES + recording);
    }

    #[test]
    fn the_door_s_count_is_the_count_of_the_session_it_admits() {
        let s = paper();
        let slots: Vec<proto::api::Controller> = (0..3)
            .map(|_| proto::api::Controller::Facl {
                policy: None,
                learn: None,
            })
            .collect();
        let learners: Vec<Controller> = (0..3)
            .map(|slot| Controller::facl(FaclAgent::new(FaclPolicy::zeros(&s, slot)), true))
            .collect();
        assert_eq!(
            door_bytes(&s, &slots, 60_000),
            session_bytes(&learners, s.max_steps(), 60_000)
        );
    }

    #[test]
    fn a_long_game_s_recording_is_bounded_by_its_points() {
        // 100,000 steps of 16 players in 60,000 player-frames: 3,750 frames at most.
        let bound = super::super::recording::Recording::max_bytes(16, 60_000, 100_000);
        let frames = 3_750u64;
        assert_eq!(
            bound,
            frames.div_ceil(256) * 256 * 16 * 16 + frames * (24 + 16 * 16)
        );
        assert!(bound < 2 * MB);
    }

    #[test]
    fn an_address_is_held_to_its_share_and_the_node_to_its_total() {
        let budget = MemoryBudget {
            total: 1024 * MB,
            per_address: 256 * MB,
        };
        assert_eq!(admit(10 * MB, 246 * MB, 500 * MB, budget), Ok(()));
        assert_eq!(
            admit(10 * MB + 1, 246 * MB, 500 * MB, budget),
            Err(MemoryOver::Address {
                used: 246 * MB,
                limit: 256 * MB
            })
        );
        // Another address fits while the machine has room, and not once it is full.
        assert_eq!(admit(10 * MB, 0, 1014 * MB, budget), Ok(()));
        assert_eq!(
            admit(10 * MB, 0, 1015 * MB, budget),
            Err(MemoryOver::Total {
                used: 1015 * MB,
                limit: 1024 * MB
            })
        );
        // Nothing overflows, however much is asked.
        assert!(admit(u64::MAX, u64::MAX, u64::MAX, budget).is_err());
    }
}
