//! Observations (eqs. 4-6) and instantaneous rewards (eqs. 20-27).
//!
//! A guard observes `[theta_GT, x_I - x_G, y_I - y_G]`: the angle of its line of sight to the
//! territory centre and the offset to the nearest active invader; with `facl.guard_inputs =
//! distance`, `[theta_GT, d_GT, x_I - x_G, y_I - y_G]`, its distance to the territory centre
//! second. An invader observes
//! `[theta_IT, x_G1 - x_I, y_G1 - y_I, ...]`: the angle to the territory centre and the offsets to
//! its K nearest guards, listed in slot order (with K at least the number of guards, as in the
//! paper, that is guard 1 then guard 2 whatever their distances, so the inputs never swap).
//!
//! Rewards use the positions before and after a step and the targets observed before it, so a
//! guard is rewarded for closing on the invader it was looking at. Distances to the territory are
//! to its centre C_T, as in eqs. (20) and (25). Buffers are fixed arrays: nothing here allocates
//! per step.

use super::{PlayerState, Scenario, Vec2};
use crate::game::MAX_OBSERVED_GUARDS;
use proto::{GuardInputs, Role};

/// The most inputs any controller has: the angle plus two offsets per observed guard.
pub const MAX_INPUTS: usize = 1 + 2 * MAX_OBSERVED_GUARDS;

#[derive(Debug, Clone, Copy, Default)]
struct Targets {
    slots: [usize; MAX_OBSERVED_GUARDS],
    len: usize,
}

impl Targets {
    fn as_slice(&self) -> &[usize] {
        &self.slots[..self.len]
    }
}

/// Per-slot observation buffers and the targets each slot observed.
#[derive(Debug, Clone)]
pub struct Observer {
    obs: Vec<[f64; MAX_INPUTS]>,
    lens: Vec<usize>,
    targets: Vec<Targets>,
    prev_targets: Vec<Targets>,
    prev_pos: Vec<Vec2>,
    k: usize,
    /// Which guards observe their distance to the territory too (the scenario's
    /// `facl.guard_inputs`, or their controller's inputs: [`Observer::observe_distance`]).
    distance: Vec<bool>,
}

impl Observer {
    pub fn new(scenario: &Scenario) -> Self {
        let n = scenario.players().len();
        let k = scenario.observed_guards();
        let guard_distance = scenario.spec().facl.guard_inputs == GuardInputs::Distance;
        let distance: Vec<bool> = scenario
            .players()
            .iter()
            .map(|p| p.role == Role::Guard && guard_distance)
            .collect();
        let lens = scenario
            .players()
            .iter()
            .zip(&distance)
            .map(|(p, &d)| match p.role {
                Role::Guard => 3 + usize::from(d),
                Role::Invader => 1 + 2 * k,
            })
            .collect();
        Self {
            obs: vec![[0.0; MAX_INPUTS]; n],
            lens,
            targets: vec![Targets::default(); n],
            prev_targets: vec![Targets::default(); n],
            prev_pos: vec![Vec2::zeros(); n],
            k,
            distance,
        }
    }

    /// Whether the guard in `slot` observes its distance to the territory (its controller's
    /// inputs say); an invader's inputs do not change. Takes effect at the next
    /// [`Observer::refresh`].
    pub fn observe_distance(&mut self, scenario: &Scenario, slot: usize, on: bool) {
        if scenario.players()[slot].role == Role::Guard {
            self.distance[slot] = on;
            self.lens[slot] = 3 + usize::from(on);
        }
    }

    pub fn observation(&self, slot: usize) -> &[f64] {
        &self.obs[slot][..self.lens[slot]]
    }

    /// Keeps the positions and targets of the step about to be taken, for the rewards.
    pub fn remember(&mut self, players: &[PlayerState]) {
        for (p, s) in self.prev_pos.iter_mut().zip(players) {
            *p = s.pos;
        }
        self.prev_targets.copy_from_slice(&self.targets);
    }

    /// Recomputes every slot's targets and observation from the current positions.
    pub fn refresh(&mut self, scenario: &Scenario, players: &[PlayerState]) {
        let c = scenario.spec().territory.center;
        let centre = Vec2::new(c[0], c[1]);
        for slot in 0..players.len() {
            let me = players[slot].pos;
            let to_t = centre - me;
            let out = &mut self.obs[slot];
            out[0] = to_t.y.atan2(to_t.x);
            match scenario.players()[slot].role {
                Role::Guard => {
                    if let Some(i) = nearest_active_invader(scenario, players, me) {
                        self.targets[slot] = Targets {
                            slots: [i, 0, 0],
                            len: 1,
                        };
                    }
                    let at = if self.distance[slot] {
                        out[1] = to_t.norm();
                        2
                    } else {
                        1
                    };
                    if let Some(&i) = self.targets[slot].as_slice().first() {
                        let d = players[i].pos - me;
                        out[at] = d.x;
                        out[at + 1] = d.y;
                    }
                }
                Role::Invader => {
                    let t = nearest_guards(scenario, players, me, self.k);
                    for (j, &g) in t.as_slice().iter().enumerate() {
                        let d = players[g].pos - me;
                        out[1 + 2 * j] = d.x;
                        out[2 + 2 * j] = d.y;
                    }
                    self.targets[slot] = t;
                }
            }
        }
    }

    /// The reward of `slot` for the step between `remember` and now.
    pub fn reward(&self, scenario: &Scenario, players: &[PlayerState], slot: usize) -> f64 {
        let spec = scenario.spec();
        let c = Vec2::new(spec.territory.center[0], spec.territory.center[1]);
        let (before, after) = (self.prev_pos[slot], players[slot].pos);
        let r = &spec.rewards;
        match spec.players[slot].role {
            Role::Guard => {
                let toward_t = (before - c).norm() - (after - c).norm();
                let toward_i = match self.prev_targets[slot].as_slice().first() {
                    Some(&i) => {
                        (before - self.prev_pos[i]).norm() - (after - players[i].pos).norm()
                    }
                    None => 0.0,
                };
                r.guard_invader * toward_i + r.guard_territory * toward_t
            }
            Role::Invader => {
                let toward_t = (before - c).norm() - (after - c).norm();
                let away: f64 = self.prev_targets[slot]
                    .as_slice()
                    .iter()
                    .map(|&g| (after - players[g].pos).norm() - (before - self.prev_pos[g]).norm())
                    .sum();
                r.invader_territory * toward_t + r.invader_guard * away
            }
        }
    }
}

fn nearest_active_invader(scenario: &Scenario, players: &[PlayerState], me: Vec2) -> Option<usize> {
    scenario
        .invaders()
        .iter()
        .copied()
        .filter(|&i| players[i].active)
        .min_by(|&a, &b| {
            let da = (players[a].pos - me).norm_squared();
            let db = (players[b].pos - me).norm_squared();
            da.total_cmp(&db)
        })
}

/// The `k` guards nearest to `me`, listed in slot order.
fn nearest_guards(scenario: &Scenario, players: &[PlayerState], me: Vec2, k: usize) -> Targets {
    let guards = scenario.guards();
    let mut t = Targets::default();
    if guards.len() <= k {
        t.slots[..guards.len()].copy_from_slice(guards);
        t.len = guards.len();
        return t;
    }
    // Insertion into a fixed array of the k best by distance; k is at most 3.
    let mut best = [(f64::INFINITY, usize::MAX); MAX_OBSERVED_GUARDS];
    for &g in guards {
        let d = (players[g].pos - me).norm_squared();
        let mut j = k;
        while j > 0 && d < best[j - 1].0 {
            if j < k {
                best[j] = best[j - 1];
            }
            j -= 1;
        }
        if j < k {
            best[j] = (d, g);
        }
    }
    let mut chosen: [usize; MAX_OBSERVED_GUARDS] = [0; MAX_OBSERVED_GUARDS];
    for (c, b) in chosen.iter_mut().zip(&best[..k]) {
        *c = b.1;
    }
    chosen[..k].sort_unstable();
    t.slots = chosen;
    t.len = k;
    t
}
