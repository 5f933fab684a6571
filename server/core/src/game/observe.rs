//! Observations (eqs. 4-6) and instantaneous rewards (eqs. 20-27).
//!
//! In the paper's world frame a guard observes `[theta_GT, x_I - x_G, y_I - y_G]`: the angle of
//! its line of sight to the territory centre and the offset to the nearest active invader; with
//! `facl.guard_inputs = distance`, `[theta_GT, d_GT, x_I - x_G, y_I - y_G]`, its distance to the
//! territory centre second. An invader observes
//! `[theta_IT, x_G1 - x_I, y_G1 - y_I, ...]`: the angle to the territory centre and the offsets to
//! its K nearest guards, listed in slot order (with K at least the number of guards, as in the
//! paper, that is guard 1 then guard 2 whatever their distances, so the inputs never swap).
//!
//! In the territory frame ([`Sight::Territory`], `facl.frame = territory`) the origin is the
//! territory's centre C, the x-axis points at the invader the player guards against (for an
//! invader: at itself), and the frame is reflected so that the observing guard (for an invader:
//! the first guard it observes) lies on the positive side. A guard observes
//! `[d_G, phi_G, d_I]` (its distance to C, its unsigned angle from the invader's bearing, the
//! invader's distance to C), with mates `[.., d_M, phi_M]` for its nearest fellow guard M (the
//! angle signed in the reflected frame); an invader `[d_I, d_G1, phi_G1, d_G2, phi_G2, ...]`.
//! With scaled lengths every guard distance is divided by d_I. The heading a controller chooses
//! is in its frame: [`Observer::to_world`] turns it back. Rotating the whole configuration about
//! C, or reflecting it across a line through C, leaves every such observation unchanged.
//!
//! Rewards use the positions before and after a step and the targets observed before it, so a
//! guard is rewarded for closing on the invader it was looking at. Distances to the territory are
//! to its centre C_T, as in eqs. (20) and (25). Buffers are fixed arrays: nothing here allocates
//! per step.

use super::{PlayerState, Scenario, Vec2, wrap_angle};
use crate::game::MAX_OBSERVED_GUARDS;
use proto::{Frame, FrameLengths, GuardInputs, Role, TerritoryFrame};

/// The most inputs any controller has: the angle plus two offsets per observed guard.
pub const MAX_INPUTS: usize = 1 + 2 * MAX_OBSERVED_GUARDS;

/// The range of a scaled length (a guard's distance over the invader's).
pub const SCALED_RANGE: f64 = 2.0;

/// What a controller observes, and in which frame it steers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sight {
    /// The paper's world frame; a guard with `distance` observes its distance to C too.
    World { distance: bool },
    /// The territory's frame.
    Territory(TerritoryFrame),
}

impl Sight {
    /// What a new controller of a `role` observes in `scenario` (its `facl` settings).
    pub fn of_scenario(scenario: &Scenario, role: Role) -> Self {
        let f = &scenario.spec().facl;
        match f.frame {
            Frame::World => Sight::World {
                distance: role == Role::Guard && f.guard_inputs == GuardInputs::Distance,
            },
            Frame::Territory => Sight::Territory(TerritoryFrame {
                lengths: f.frame_lengths,
                mates: f.frame_mates,
            }),
        }
    }

    /// How many inputs a controller of `role` has, observing `k` guards if an invader.
    pub fn inputs(self, role: Role, k: usize) -> usize {
        match (self, role) {
            (Sight::World { distance }, Role::Guard) => 3 + usize::from(distance),
            (Sight::Territory(t), Role::Guard) => 3 + 2 * usize::from(t.mates),
            (_, Role::Invader) => 1 + 2 * k,
        }
    }
}

/// The range of each input a controller of `role` observes with `sight` in `scenario`, as
/// `(low, high)`: what an observation space declares. Every player stays in the arena (its
/// start is inside and a step never leaves it), so an offset is bounded by the arena's sides and
/// a distance to the territory's centre by its farthest corner; angles are on [-pi, pi] (an
/// unsigned one on [0, pi]). A scaled length (over the invader's distance, which tends to 0 at
/// the territory) and the mate of a guard alone (infinitely far) are unbounded.
pub fn input_bounds(scenario: &Scenario, role: Role, sight: Sight) -> (Vec<f64>, Vec<f64>) {
    use std::f64::consts::PI;
    let a = scenario.spec().arena;
    let (w, h) = (a.x_max - a.x_min, a.y_max - a.y_min);
    let far = scenario.farthest_from_territory();
    let k = scenario.observed_guards();
    let mut b: Vec<(f64, f64)> = Vec::with_capacity(MAX_INPUTS);
    match (sight, role) {
        (Sight::World { distance }, Role::Guard) => {
            b.push((-PI, PI));
            if distance {
                b.push((0.0, far));
            }
            b.extend([(-w, w), (-h, h)]);
        }
        (Sight::World { .. }, Role::Invader) => {
            b.push((-PI, PI));
            for _ in 0..k {
                b.extend([(-w, w), (-h, h)]);
            }
        }
        (Sight::Territory(t), role) => {
            let length = match t.lengths {
                FrameLengths::Raw => far,
                FrameLengths::Scaled => f64::INFINITY,
            };
            match role {
                Role::Guard => {
                    b.extend([(0.0, length), (0.0, PI), (0.0, far)]);
                    if t.mates {
                        b.extend([(0.0, f64::INFINITY), (-PI, PI)]);
                    }
                }
                Role::Invader => {
                    b.push((0.0, far));
                    for _ in 0..k {
                        b.extend([(0.0, length), (-PI, PI)]);
                    }
                }
            }
        }
    }
    debug_assert_eq!(b.len(), sight.inputs(role, k));
    b.into_iter().unzip()
}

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
    /// What each slot observes (the scenario's `facl` settings, or its controller's inputs:
    /// [`Observer::observe_as`]).
    sights: Vec<Sight>,
    /// Each slot's frame at the last refresh: its x-axis angle and its reflection (1 or -1).
    turns: Vec<(f64, f64)>,
}

impl Observer {
    pub fn new(scenario: &Scenario) -> Self {
        let n = scenario.players().len();
        let k = scenario.observed_guards();
        let sights: Vec<Sight> = scenario
            .players()
            .iter()
            .map(|p| Sight::of_scenario(scenario, p.role))
            .collect();
        let lens = scenario
            .players()
            .iter()
            .zip(&sights)
            .map(|(p, s)| s.inputs(p.role, k))
            .collect();
        Self {
            obs: vec![[0.0; MAX_INPUTS]; n],
            lens,
            targets: vec![Targets::default(); n],
            prev_targets: vec![Targets::default(); n],
            prev_pos: vec![Vec2::zeros(); n],
            k,
            sights,
            turns: vec![(0.0, 1.0); n],
        }
    }

    /// What `slot` observes from now on (its controller's inputs say). Takes effect at the next
    /// [`Observer::refresh`].
    pub fn observe_as(&mut self, scenario: &Scenario, slot: usize, sight: Sight) {
        let role = scenario.players()[slot].role;
        self.sights[slot] = sight;
        self.lens[slot] = sight.inputs(role, self.k);
    }

    /// What `slot` observes.
    pub fn sight(&self, slot: usize) -> Sight {
        self.sights[slot]
    }

    /// The world heading of the heading `u` chosen in `slot`'s frame (itself in the world
    /// frame).
    #[inline]
    pub fn to_world(&self, slot: usize, u: f64) -> f64 {
        let (psi, s) = self.turns[slot];
        psi + s * u
    }

    /// A world heading in `slot`'s frame, on [-pi, pi].
    #[inline]
    pub fn to_frame(&self, slot: usize, heading: f64) -> f64 {
        let (psi, s) = self.turns[slot];
        wrap_angle(s * (heading - psi))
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
            let role = scenario.players()[slot].role;
            match role {
                Role::Guard => {
                    if let Some(i) = nearest_active_invader(scenario, players, me) {
                        self.targets[slot] = Targets {
                            slots: [i, 0, 0],
                            len: 1,
                        };
                    }
                }
                Role::Invader => self.targets[slot] = nearest_guards(scenario, players, me, self.k),
            }
            match self.sights[slot] {
                Sight::World { distance } => self.world(slot, role, distance, centre, players),
                Sight::Territory(t) => self.territory(scenario, slot, role, t, centre, players),
            }
        }
    }

    /// The paper's observation of `slot` (eqs. 4-6).
    fn world(&mut self, slot: usize, role: Role, distance: bool, c: Vec2, players: &[PlayerState]) {
        let me = players[slot].pos;
        let to_t = c - me;
        let out = &mut self.obs[slot];
        out[0] = to_t.y.atan2(to_t.x);
        match role {
            Role::Guard => {
                let at = if distance {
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
                for (j, &g) in self.targets[slot].as_slice().iter().enumerate() {
                    let d = players[g].pos - me;
                    out[1 + 2 * j] = d.x;
                    out[2 + 2 * j] = d.y;
                }
            }
        }
    }

    /// The territory frame's observation of `slot` (see the module's documentation).
    fn territory(
        &mut self,
        scenario: &Scenario,
        slot: usize,
        role: Role,
        t: TerritoryFrame,
        c: Vec2,
        players: &[PlayerState],
    ) {
        let me = players[slot].pos;
        // The invader whose bearing is the frame's x-axis.
        let invader = match role {
            Role::Invader => Some(slot),
            Role::Guard => self.targets[slot].as_slice().first().copied(),
        };
        let Some(invader) = invader else {
            // No invader was ever in play: nothing to observe relative to.
            return;
        };
        let a = players[invader].pos - c;
        let psi = a.y.atan2(a.x);
        let d_i = a.norm();
        let scale = match t.lengths {
            FrameLengths::Raw => 1.0,
            FrameLengths::Scaled => 1.0 / d_i.max(1e-9),
        };
        // A point's distance to C and its angle from the invader's bearing, signed.
        let place = |p: Vec2| {
            let b = p - c;
            (b.norm(), wrap_angle(b.y.atan2(b.x) - psi))
        };
        let out = &mut self.obs[slot];
        match role {
            Role::Guard => {
                let (d_g, phi) = place(me);
                let s = if phi < 0.0 { -1.0 } else { 1.0 };
                out[0] = d_g * scale;
                out[1] = phi.abs();
                out[2] = d_i;
                if t.mates {
                    let mate = nearest_other_guard(scenario, players, slot, players[invader].pos);
                    let (d_m, phi_m) = match mate {
                        Some(m) => place(players[m].pos),
                        // Alone: a mate as far away as can be, behind the territory.
                        None => (f64::INFINITY, std::f64::consts::PI),
                    };
                    out[3] = d_m * scale;
                    out[4] = if mate.is_some() { s * phi_m } else { phi_m };
                }
                self.turns[slot] = (psi, s);
            }
            Role::Invader => {
                let mut s = 1.0;
                for (j, &g) in self.targets[slot].as_slice().iter().enumerate() {
                    let (d_g, phi) = place(players[g].pos);
                    if j == 0 && phi < 0.0 {
                        s = -1.0;
                    }
                    out[1 + 2 * j] = d_g * scale;
                    out[2 + 2 * j] = s * phi;
                }
                out[0] = d_i;
                self.turns[slot] = (psi, s);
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

/// The guard other than `slot` nearest to the invader at `invader`.
fn nearest_other_guard(
    scenario: &Scenario,
    players: &[PlayerState],
    slot: usize,
    invader: Vec2,
) -> Option<usize> {
    scenario
        .guards()
        .iter()
        .copied()
        .filter(|&g| g != slot)
        .min_by(|&a, &b| {
            let da = (players[a].pos - invader).norm_squared();
            let db = (players[b].pos - invader).norm_squared();
            da.total_cmp(&db)
        })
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
