//! Fuzzy actor-critic learning (section 3.2, Algorithm 1).
//!
//! The actor and the critic share one rule base: the actor's output is U = sum(phi W) (eq. 12),
//! the critic's V = sum(phi zeta) (eq. 15). While learning, the played heading is U' = U + N with
//! N ~ N(0, sigma^2); after each step the TD error Delta = r + gamma V(x') - V(x) (eq. 16) moves
//! W by beta sign(N Delta) phi (eqs. 17, 19) and zeta by alpha Delta phi (eqs. 18, 19), over the
//! rules that fired in x only.
//!
//! At a step that ends the player's episode by capture or arrival the TD target is r alone
//! (V(x') = 0, [`TerminalValue::Zero`], our default, since the paper is silent): nothing follows
//! the end, so its value is zero. A truncation by the time limit bootstraps with V(x') as usual,
//! because running out of time is not a consequence of the state. sign(0) is 0, so a step without
//! exploration or with a zero TD error leaves the actor unchanged.
//!
//! Pure code: randomness comes in as `&mut impl Rng`; no I/O, no clock.

use proto::{AnglePartition, FrameLengths, InputPartition, PlayerPolicy, Role, TerminalValue};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::fuzzy::{Activation, Partition, RuleBase};
use crate::game::Scenario;
use crate::game::observe::{SCALED_RANGE, Sight};

/// The learning rates and exploration of one epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rates {
    /// Critic rate alpha.
    pub alpha: f64,
    /// Actor rate beta.
    pub beta: f64,
    /// Exploration standard deviation sigma.
    pub sigma: f64,
    /// Discount gamma.
    pub gamma: f64,
    pub terminal: TerminalValue,
}

impl Rates {
    /// No learning and no exploration: for episodes of fixed controllers.
    pub fn frozen() -> Self {
        Self {
            alpha: 0.0,
            beta: 0.0,
            sigma: 0.0,
            gamma: 0.0,
            terminal: Default::default(),
        }
    }

    /// The rates of epoch `k` (0-based) of a scenario: beta = beta_decay^k beta_0 and so on.
    pub fn for_epoch(scenario: &Scenario, k: usize) -> Self {
        let f = &scenario.spec().facl;
        let k = k as i32;
        Self {
            alpha: f.alpha_decay.powi(k) * f.alpha0,
            beta: f.beta_decay.powi(k) * f.beta0,
            sigma: (f.sigma_decay.powi(k) * f.sigma0_sq).sqrt(),
            gamma: f.gamma,
            terminal: f.terminal_value,
        }
    }
}

/// How a step ended for a learning player.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepEnd {
    /// The episode goes on.
    Continue,
    /// The player's episode ended by capture or arrival.
    Terminal,
    /// The time limit cut the episode.
    Truncated,
}

/// "a guard", "an invader".
fn a(role: &str) -> String {
    if role.starts_with(['a', 'e', 'i', 'o', 'u']) {
        format!("an {role}")
    } else {
        format!("a {role}")
    }
}

/// A policy file entry that does not fit the player it was given to.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolicyMismatch {
    /// The policy was learned for the other role.
    #[error("the policy is for {}, but slot {slot} is {}", a(found), a(wanted))]
    Role {
        slot: usize,
        wanted: &'static str,
        found: &'static str,
    },
    /// The policy's inputs are partitioned differently from the scenario's controller.
    #[error("the policy's inputs {found:?} do not match this scenario's {wanted:?}")]
    Inputs {
        wanted: Vec<InputPartition>,
        found: Vec<InputPartition>,
    },
    /// The weight vectors do not have one entry per rule.
    #[error("the policy has {actor} actor and {critic} critic weights for {rules} rules")]
    Length {
        rules: usize,
        actor: usize,
        critic: usize,
    },
    /// A weight is NaN or infinite.
    #[error("the policy has a non-finite weight")]
    NonFinite,
    /// The inputs define more rules than any scenario may have.
    #[error("the policy's inputs define more than {max} rules")]
    TooLarge { max: usize },
    /// An input's partition cannot be: too few sets, or a range that is not a positive number.
    #[error("the policy's input {input} has too few sets or a range that is not positive")]
    Partition { input: usize },
    /// The teacher's weight is not in [0, 1].
    #[error("the policy's teacher weight must be from 0 to 1")]
    Teacher,
}

/// A policy file that has no policy for a slot, or is not a policy file this build reads.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoPolicyFor {
    /// The file is of another format or version.
    #[error(
        "the file has format {format:?} version {version}; this build reads {:?} version {}",
        proto::policy::POLICY_FORMAT,
        proto::policy::POLICY_VERSION
    )]
    Format { format: String, version: u32 },
    /// The file holds no policy of the slot's role.
    #[error("the file holds no {role} policy for slot {slot}")]
    Role { slot: usize, role: &'static str },
}

/// The entry of a policy file that plays `slot`: the k-th player of a role gets the file's k-th
/// policy of that role, cycling, so that one learned guard can play every guard slot. The one
/// rule for the CLI's files and the Python package's.
pub fn entry_for_slot<'a>(
    file: &'a proto::PolicyFile,
    scenario: &Scenario,
    slot: usize,
) -> Result<&'a proto::PlayerPolicy, NoPolicyFor> {
    if file.format != proto::policy::POLICY_FORMAT || file.version != proto::policy::POLICY_VERSION
    {
        return Err(NoPolicyFor::Format {
            format: file.format.clone(),
            version: file.version,
        });
    }
    let role = scenario.players()[slot].role;
    let entries: Vec<_> = file.players.iter().filter(|p| p.role == role).collect();
    if entries.is_empty() {
        return Err(NoPolicyFor::Role {
            slot,
            role: role.as_str(),
        });
    }
    let k = scenario.players()[..slot]
        .iter()
        .filter(|p| p.role == role)
        .count();
    Ok(entries[k % entries.len()])
}

/// The inputs of a new controller of a player in a scenario, as a policy file records them.
pub fn input_layout(scenario: &Scenario, slot: usize) -> Vec<InputPartition> {
    let role = scenario.players()[slot].role;
    layout_for(scenario, slot, Sight::of_scenario(scenario, role))
}

/// The rules of a rule base over `inputs`: the product of their sets (`None` past `usize`).
pub fn rules_of(inputs: &[InputPartition]) -> Option<usize> {
    inputs
        .iter()
        .map(|i| match i {
            InputPartition::Angle { sets, .. }
            | InputPartition::Offset { sets, .. }
            | InputPartition::Distance { sets, .. }
            | InputPartition::Bearing { sets } => *sets,
        })
        .try_fold(1usize, |n, k| n.checked_mul(k))
}

/// Rules of a new controller of `slot` ([`FaclPolicy::rule_count`]), without making it.
pub fn new_rules(scenario: &Scenario, slot: usize) -> usize {
    rules_of(&input_layout(scenario, slot)).unwrap_or(usize::MAX)
}

/// What [`FaclPolicy::heap_bytes`] of a new controller of `slot` is, without making it.
pub fn new_heap_bytes(scenario: &Scenario, slot: usize) -> usize {
    let layout = input_layout(scenario, slot);
    let rules = rules_of(&layout).unwrap_or(usize::MAX);
    rules
        .saturating_mul(std::mem::size_of::<[f64; 2]>())
        .saturating_add(std::mem::size_of_val(layout.as_slice()))
}

/// The inputs of a controller of `slot` that observes as `sight` says, partitioned with the
/// scenario's settings (see `game::observe` for what each input is).
fn layout_for(scenario: &Scenario, slot: usize, sight: Sight) -> Vec<InputPartition> {
    let f = &scenario.spec().facl;
    let role = scenario.players()[slot].role;
    let angle = InputPartition::Angle {
        sets: f.angle_sets,
        layout: f.angle_partition,
    };
    match sight {
        Sight::World { distance } => {
            let offset = InputPartition::Offset {
                sets: f.offset_sets,
                range: f.offset_range,
            };
            let (distance, offsets) = match role {
                Role::Guard => (distance, 1),
                Role::Invader => (false, scenario.observed_guards()),
            };
            let distance = distance.then_some(InputPartition::Distance {
                sets: f.offset_sets,
                range: f.offset_range,
            });
            std::iter::once(angle)
                .chain(distance)
                .chain(std::iter::repeat_n(offset, 2 * offsets))
                .collect()
        }
        Sight::Territory(t) => {
            // Distances cover the whole arena: up to its farthest corner from the territory.
            let far = InputPartition::Distance {
                sets: f.offset_sets,
                range: scenario.farthest_from_territory(),
            };
            let length = match t.lengths {
                FrameLengths::Raw => far,
                FrameLengths::Scaled => InputPartition::Distance {
                    sets: f.offset_sets,
                    range: SCALED_RANGE,
                },
            };
            // The unsigned angle at the same resolution as the signed one.
            let bearing = InputPartition::Bearing {
                sets: f.angle_sets / 2 + 1,
            };
            let signed = InputPartition::Angle {
                sets: f.angle_sets,
                layout: AnglePartition::Wrapping,
            };
            match role {
                Role::Guard => {
                    let mut v = vec![length, bearing, far];
                    if t.mates {
                        v.extend([length, signed]);
                    }
                    v
                }
                Role::Invader => std::iter::once(far)
                    .chain(
                        (0..scenario.observed_guards())
                            .flat_map(|j| [length, if j == 0 { bearing } else { signed }]),
                    )
                    .collect(),
            }
        }
    }
}

/// Whether two layouts have the same kinds of input in the same order, whatever their sets and
/// ranges (a territory-frame policy brings its own partitions).
fn same_kinds(a: &[InputPartition], b: &[InputPartition]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| std::mem::discriminant(x) == std::mem::discriminant(y))
}

/// A fuzzy controller's learned parameters: the rule base, the actor W and the critic zeta.
///
/// W and zeta are stored interleaved, `[W^l, zeta^l]` per rule, so the firing rules' actor and
/// critic consequents share cache lines: a step touches 32 lines of the invader's 24010 rules,
/// not 64.
#[derive(Debug, Clone, PartialEq)]
pub struct FaclPolicy {
    role: Role,
    sight: Sight,
    layout: Vec<InputPartition>,
    rules: RuleBase,
    params: Vec<[f64; 2]>,
    /// The initial weight of the teacher it was trained with, if any.
    teacher: Option<f64>,
}

impl FaclPolicy {
    /// W = 0 and zeta = 0 for the controller of `slot` (Algorithm 2, line 3).
    pub fn zeros(scenario: &Scenario, slot: usize) -> Self {
        let role = scenario.players()[slot].role;
        let sight = Sight::of_scenario(scenario, role);
        Self::zeros_with(role, sight, layout_for(scenario, slot, sight))
    }

    fn zeros_with(role: Role, sight: Sight, layout: Vec<InputPartition>) -> Self {
        let rules = RuleBase::new(layout.iter().map(|&p| Partition::from_proto(p)).collect());
        let n = rules.rules();
        Self {
            role,
            sight,
            layout,
            rules,
            params: vec![[0.0; 2]; n],
            teacher: None,
        }
    }

    /// Rules of its rule base (one actor and one critic weight each).
    pub fn rule_count(&self) -> usize {
        self.params.len()
    }

    /// Bytes it holds on the heap: its actor and critic (16 bytes a rule) and its input layout
    /// (the rule base's few precomputed constants per input are left out).
    pub fn heap_bytes(&self) -> usize {
        std::mem::size_of_val(self.params.as_slice())
            + std::mem::size_of_val(self.layout.as_slice())
    }

    /// The checks a policy passes whatever it is played in: one actor and one critic weight per
    /// rule its inputs define (at most [`crate::game::MAX_RULES`]), every weight finite. An
    /// upload for a scenario this server does not know is held to these; [`Self::from_proto`]
    /// adds the slot's role and the scenario's partitions.
    pub fn check_body(p: &PlayerPolicy) -> Result<(), PolicyMismatch> {
        let rules = rules_of(&p.inputs)
            .filter(|&n| n <= crate::game::MAX_RULES)
            .ok_or(PolicyMismatch::TooLarge {
                max: crate::game::MAX_RULES,
            })?;
        if p.actor.len() != rules || p.critic.len() != rules {
            return Err(PolicyMismatch::Length {
                rules,
                actor: p.actor.len(),
                critic: p.critic.len(),
            });
        }
        if !p.actor.iter().chain(&p.critic).all(|w| w.is_finite()) {
            return Err(PolicyMismatch::NonFinite);
        }
        for (k, i) in p.inputs.iter().enumerate() {
            let fits = match *i {
                InputPartition::Angle {
                    sets,
                    layout: AnglePartition::Wrapping,
                } => sets >= 1,
                InputPartition::Angle { sets, .. } | InputPartition::Bearing { sets } => sets >= 2,
                InputPartition::Offset { sets, range }
                | InputPartition::Distance { sets, range } => {
                    sets >= 2 && range.is_finite() && range > 0.0
                }
            };
            if !fits {
                return Err(PolicyMismatch::Partition { input: k });
            }
        }
        if p.teacher.is_some_and(|w| !(0.0..=1.0).contains(&w)) {
            return Err(PolicyMismatch::Teacher);
        }
        Ok(())
    }

    /// A policy read from a file, checked against the controller of `slot`. A guard's
    /// world-frame policy may have the distance input or not, whatever the scenario gives new
    /// learners; a territory-frame policy plays in any scenario whose slot has its kinds of
    /// input (an invader's, as many observed guards), with its own partitions. The game observes
    /// for each what it takes ([`crate::policies::Match`]).
    pub fn from_proto(
        scenario: &Scenario,
        slot: usize,
        p: &PlayerPolicy,
    ) -> Result<Self, PolicyMismatch> {
        let role = scenario.players()[slot].role;
        if p.role != role {
            return Err(PolicyMismatch::Role {
                slot,
                wanted: role.as_str(),
                found: p.role.as_str(),
            });
        }
        let mut policy = match p.frame {
            Some(t) => {
                let sight = Sight::Territory(t);
                let wanted = layout_for(scenario, slot, sight);
                if !same_kinds(&p.inputs, &wanted) {
                    return Err(PolicyMismatch::Inputs {
                        wanted,
                        found: p.inputs.clone(),
                    });
                }
                Self::check_body(p)?;
                Self::zeros_with(role, sight, p.inputs.clone())
            }
            None => {
                let distance = role == Role::Guard
                    && p.inputs
                        .iter()
                        .any(|i| matches!(i, InputPartition::Distance { .. }));
                let sight = Sight::World { distance };
                let layout = layout_for(scenario, slot, sight);
                if !same_layout(&p.inputs, &layout) {
                    return Err(PolicyMismatch::Inputs {
                        wanted: input_layout(scenario, slot),
                        found: p.inputs.clone(),
                    });
                }
                // The layout is the scenario's: the body's own checks are the rest.
                Self::check_body(p)?;
                Self::zeros_with(role, sight, layout)
            }
        };
        for (q, (&w, &z)) in policy.params.iter_mut().zip(p.actor.iter().zip(&p.critic)) {
            *q = [w, z];
        }
        policy.teacher = p.teacher;
        Ok(policy)
    }

    /// The file form of this policy for `slot`.
    pub fn to_proto(&self, slot: usize) -> PlayerPolicy {
        PlayerPolicy {
            slot,
            role: self.role,
            inputs: self.layout.clone(),
            frame: match self.sight {
                Sight::Territory(t) => Some(t),
                Sight::World { .. } => None,
            },
            teacher: self.teacher,
            actor: self.params.iter().map(|p| p[0]).collect(),
            critic: self.params.iter().map(|p| p[1]).collect(),
        }
    }

    /// Records that it was trained with a teacher of initial weight `w`.
    pub fn set_teacher(&mut self, w: Option<f64>) {
        self.teacher = w;
    }

    pub fn role(&self) -> Role {
        self.role
    }

    /// What it observes, and in which frame it steers.
    pub fn sight(&self) -> Sight {
        self.sight
    }

    pub fn rule_base(&self) -> &RuleBase {
        &self.rules
    }

    /// The actor consequent W^l of rule `l`.
    pub fn actor(&self, l: usize) -> f64 {
        self.params[l][0]
    }

    /// The critic consequent zeta^l of rule `l`.
    pub fn critic(&self, l: usize) -> f64 {
        self.params[l][1]
    }

    /// The `[W^l, zeta^l]` pairs, one per rule.
    pub fn params(&self) -> &[[f64; 2]] {
        &self.params
    }

    /// The greedy heading U(x) of eq. (12).
    pub fn heading(&self, obs: &[f64], scratch: &mut Activation) -> f64 {
        self.rules.activate(obs, scratch);
        scratch.dot_pair(&self.params).0
    }
}

fn same_layout(a: &[InputPartition], b: &[InputPartition]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(x, y)| match (x, y) {
            (
                InputPartition::Angle { sets: s, layout: l },
                InputPartition::Angle { sets: t, layout: m },
            ) => s == t && l == m,
            (
                InputPartition::Offset { sets: s, range: r },
                InputPartition::Offset { sets: t, range: q },
            )
            | (
                InputPartition::Distance { sets: s, range: r },
                InputPartition::Distance { sets: t, range: q },
            ) => s == t && (r - q).abs() <= 1e-12 * r.abs().max(1.0),
            (InputPartition::Bearing { sets: s }, InputPartition::Bearing { sets: t }) => s == t,
            _ => false,
        })
}

/// A FACL player during an episode: its policy plus the trace of the current step.
#[derive(Debug, Clone)]
pub struct FaclAgent {
    policy: FaclPolicy,
    /// The activations of x_t and x_{t+1}; `cur` says which is x_t. Flipping the index instead
    /// of swapping saves copying two 1.5 KiB arrays per step.
    acts: [Activation; 2],
    cur: usize,
    value: f64,
    noise: f64,
}

impl FaclAgent {
    pub fn new(policy: FaclPolicy) -> Self {
        Self {
            policy,
            acts: [Activation::default(); 2],
            cur: 0,
            value: 0.0,
            noise: 0.0,
        }
    }

    pub fn policy(&self) -> &FaclPolicy {
        &self.policy
    }

    pub fn into_policy(self) -> FaclPolicy {
        self.policy
    }

    /// Starts an episode at observation `obs` (Algorithm 1, line 3).
    pub fn begin(&mut self, obs: &[f64]) {
        self.policy.rules.activate(obs, &mut self.acts[self.cur]);
    }

    /// The heading to play now: U + N with N ~ N(0, sigma^2) when `sigma > 0`, else U
    /// (Algorithm 1, lines 4-6). Also estimates V(x) for the coming update.
    #[inline]
    pub fn act(&mut self, sigma: f64, rng: &mut impl Rng) -> f64 {
        let (u, v) = self.acts[self.cur].dot_pair(&self.policy.params);
        self.value = v;
        self.noise = if sigma > 0.0 {
            let z: f64 = StandardNormal.sample(rng);
            sigma * z
        } else {
            0.0
        };
        u + self.noise
    }

    /// A teacher's step: moves the actor's output U(x) toward the heading `a` (the shortest
    /// way round), W^l += rate * wrap(a - U) * phi^l over the firing rules. The exploration
    /// the actor-critic update uses stays its own noise.
    #[inline]
    pub fn imitate(&mut self, a: f64, rate: f64) {
        let (u, _) = self.acts[self.cur].dot_pair(&self.policy.params);
        let step = rate * crate::game::wrap_angle(a - u);
        self.acts[self.cur].add_scaled_pair(&mut self.policy.params, [step, 0.0]);
    }

    /// Learns from the step just taken (Algorithm 1, lines 7-10) and moves to `next_obs`.
    /// Returns the TD error.
    #[inline]
    pub fn learn(&mut self, rates: &Rates, reward: f64, next_obs: &[f64], end: StepEnd) -> f64 {
        let next = 1 - self.cur;
        self.policy.rules.activate(next_obs, &mut self.acts[next]);
        let next_value = match (end, rates.terminal) {
            (StepEnd::Terminal, TerminalValue::Zero) => 0.0,
            _ => self.acts[next].dot_pair(&self.policy.params).1,
        };
        let delta = reward + rates.gamma * next_value - self.value;
        let s = sign(self.noise * delta);
        self.acts[self.cur].add_scaled_pair(
            &mut self.policy.params,
            [rates.beta * s, rates.alpha * delta],
        );
        self.cur = next;
        delta
    }

    /// Moves to `next_obs` without learning (test episodes, frozen players).
    #[inline]
    pub fn observe(&mut self, next_obs: &[f64]) {
        self.policy
            .rules
            .activate(next_obs, &mut self.acts[self.cur]);
    }
}

/// sign(x) with sign(0) = 0 (f64::signum gives 1 for +0).
#[inline]
fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::game::{Scenario, builtin};

    #[test]
    fn a_new_controller_s_bytes_are_known_before_it_is_made() {
        let s = Scenario::new(builtin("paper-two-guards").unwrap()).unwrap();
        for slot in 0..3 {
            assert_eq!(
                new_heap_bytes(&s, slot),
                FaclPolicy::zeros(&s, slot).heap_bytes()
            );
        }
        // The paper's invader: 24,010 rules of an actor and a critic weight each.
        assert!(new_heap_bytes(&s, 2) >= 24_010 * 16);
    }

    #[test]
    fn upload_and_load_refuse_a_body_the_same_way() {
        let sc = Scenario::new(builtin("paper-two-guards").unwrap()).unwrap();
        let good = FaclPolicy::zeros(&sc, 0).to_proto(0);
        assert_eq!(FaclPolicy::check_body(&good), Ok(()));
        let mut short = good.clone();
        short.critic.pop();
        let mut nan = good.clone();
        nan.actor[3] = f64::NAN;
        for bad in [short, nan] {
            // Without a scenario (an upload for one this server does not know) and with one,
            // the same body gets the same refusal.
            let alone = FaclPolicy::check_body(&bad).unwrap_err();
            assert_eq!(FaclPolicy::from_proto(&sc, 0, &bad).unwrap_err(), alone);
        }
        let mut huge = good;
        huge.inputs = vec![
            proto::InputPartition::Offset {
                sets: 1 << 20,
                range: 30.0
            };
            2
        ];
        assert_eq!(
            FaclPolicy::check_body(&huge),
            Err(PolicyMismatch::TooLarge {
                max: crate::game::MAX_RULES
            })
        );
    }

    fn guard_agent() -> (Scenario, FaclAgent) {
        let s = Scenario::new(builtin("paper-two-guards").unwrap()).unwrap();
        let p = FaclPolicy::zeros(&s, 0);
        (s, FaclAgent::new(p))
    }

    #[test]
    fn one_update_matches_hand_computed_numbers() {
        let (_, mut agent) = guard_agent();
        // x = (angle -pi + 0.25 * 36deg, offset -30 + 2.5, offset 0): memberships angle set 0: 0.75,
        // set 1: 0.25; dx set 0: 0.75, set 1: 0.25; dy exactly on set 3 (centre 0): 1 and set 4: 0.
        let width = std::f64::consts::TAU / 10.0;
        let x = [-std::f64::consts::PI + 0.25 * width, -27.5, 0.0];
        // Seed the critic and actor where the firing rules are: rule index = a*49 + b*7 + c.
        agent.policy.params[3] = [0.4, 1.0]; // (0, 0, 3)
        agent.policy.params[49 + 3] = [0.0, 2.0]; // (1, 0, 3)
        agent.begin(&x);
        let rates = Rates {
            alpha: 0.1,
            beta: 0.05,
            sigma: 0.0,
            gamma: 0.5,
            terminal: TerminalValue::Zero,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let u = agent.act(0.0, &mut rng);
        // U = 0.75 * 0.75 * 1 * 0.4 = 0.225; V = 0.5625 * 1 + 0.25 * 0.75 * 2 = 0.9375.
        assert!((u - 0.225).abs() < 1e-12);
        assert!((agent.value - 0.9375).abs() < 1e-12);
        // Pretend exploration was +0.3 so the actor moves with sign(N * Delta).
        agent.noise = 0.3;
        // Next state: the same rules with the same memberships, reward 0.2, not terminal:
        // Delta = 0.2 + 0.5 * 0.9375 - 0.9375 = -0.26875.
        let delta = agent.learn(&rates, 0.2, &x, StepEnd::Continue);
        assert!((delta + 0.26875).abs() < 1e-12);
        // Critic: zeta_l += 0.1 * Delta * phi_l; phi(0,0,3) = 0.5625, phi(1,0,3) = 0.1875,
        // phi(0,1,3) = 0.1875, phi(1,1,3) = 0.0625.
        let p = &agent.policy;
        assert!((p.critic(3) - (1.0 - 0.1 * 0.26875 * 0.5625)).abs() < 1e-12);
        assert!((p.critic(52) - (2.0 - 0.1 * 0.26875 * 0.1875)).abs() < 1e-12);
        assert!((p.critic(10) - (-0.1 * 0.26875 * 0.1875)).abs() < 1e-12);
        // Actor: sign(0.3 * -0.26875) = -1: W_l -= 0.05 * phi_l.
        assert!((p.actor(3) - (0.4 - 0.05 * 0.5625)).abs() < 1e-12);
        assert!((p.actor(59) - (-0.05 * 0.0625)).abs() < 1e-12);
        // Rules on dy set 4 (membership 0) are touched by 0 only.
        assert_eq!(p.critic(4), 0.0);
        // A terminal step with the Zero target ignores the next state's value.
        agent.noise = 0.0;
        let v = agent.acts[agent.cur].dot_pair(&agent.policy.params).1;
        agent.value = v;
        let d = agent.learn(&rates, 1.0, &x, StepEnd::Terminal);
        assert!((d - (1.0 - v)).abs() < 1e-12);
    }

    #[test]
    fn exploration_noise_has_the_requested_spread() {
        let (_, mut agent) = guard_agent();
        agent.begin(&[0.0, 0.0, 0.0]);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|_| agent.act(0.5, &mut rng)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        // Standard error of the mean is 0.5/sqrt(n) = 0.0035 and of the variance about
        // 0.25*sqrt(2/n) = 0.0025: 5 standard errors.
        assert!(mean.abs() < 0.018, "{mean}");
        assert!((var - 0.25).abs() < 0.0125, "{var}");
    }

    #[test]
    fn loaded_policies_must_fit_the_slot() {
        let (s, agent) = guard_agent();
        let mut p = agent.policy().to_proto(0);
        assert!(FaclPolicy::from_proto(&s, 1, &p).is_ok());
        assert!(matches!(
            FaclPolicy::from_proto(&s, 2, &p),
            Err(PolicyMismatch::Role { .. })
        ));
        p.actor.pop();
        assert!(matches!(
            FaclPolicy::from_proto(&s, 0, &p),
            Err(PolicyMismatch::Length { .. })
        ));
        let one = Scenario::new(builtin("paper-one-guard").unwrap()).unwrap();
        let inv = FaclPolicy::zeros(&s, 2).to_proto(2);
        assert!(matches!(
            FaclPolicy::from_proto(&one, 1, &inv),
            Err(PolicyMismatch::Inputs { .. })
        ));
    }
}
