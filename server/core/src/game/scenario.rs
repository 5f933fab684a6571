//! Validation of a [`ScenarioSpec`] into a [`Scenario`] the simulation can trust.
//!
//! Every check names the JSON field it refuses (`players[1].speed`), so a user editing a copy of
//! `territory scenario show` output can find the mistake. Nothing here touches I/O.

use proto::api::ScenarioRef;
use proto::{ArenaSpec, PlayerSpec, Role, ScenarioSpec};

/// At most this many players in one game: enough for any experiment the rule bases can afford,
/// small enough that a hostile scenario cannot ask the server for unbounded work per step.
pub const MAX_PLAYERS: usize = 64;
/// At most this many steps in one episode (time_limit / dt), so an episode is bounded. This is
/// the ceiling for the CLI; a server applies its own, smaller budget with
/// [`Scenario::check_episode_steps`].
pub const MAX_STEPS: u64 = 10_000_000;
/// Arena coordinates lie in [-MAX_COORD, MAX_COORD]: far beyond any experiment, small enough that
/// distances and squared distances stay exact to many digits in f64.
pub const MAX_COORD: f64 = 1e6;
/// The fastest a player may move, in units per second.
pub const MAX_SPEED: f64 = 1e3;
/// One step may carry a player at most this fraction of the arena's smaller side: faster, and
/// the arena rule refuses nearly every step, so the player sits still.
pub const MAX_STEP_FRACTION: f64 = 0.1;
/// An invader may observe at most this many guards: its rule base grows as 49^K.
pub const MAX_OBSERVED_GUARDS: usize = 3;
/// The largest rule base a scenario may ask for (two f64 vectors of this length per player).
pub const MAX_RULES: usize = 1 << 24;

/// A scenario that was refused, with the field at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct InvalidScenario {
    /// JSON path of the offending field, e.g. `players[1].start.x`.
    pub field: String,
    /// What is wrong with it and what would be accepted.
    pub reason: String,
}

fn bad(field: impl Into<String>, reason: impl Into<String>) -> InvalidScenario {
    InvalidScenario {
        field: field.into(),
        reason: reason.into(),
    }
}

/// A validated scenario: the spec plus the slot lists the simulation uses every step.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    spec: ScenarioSpec,
    guards: Vec<usize>,
    invaders: Vec<usize>,
    max_steps: u64,
}

/// Why a scenario reference with its overrides does not make a scenario.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ResolveError {
    /// A name that is no built-in scenario.
    #[error("no built-in scenario called {0:?}; built-in: {names}", names = builtin_names())]
    UnknownName(String),
    /// An override that does not parse or does not apply.
    #[error(transparent)]
    Override(#[from] proto::overrides::OverrideError),
    /// The scenario, overrides applied, is impossible.
    #[error("the scenario is not valid: {0}")]
    Invalid(#[from] InvalidScenario),
}

fn builtin_names() -> String {
    let names: Vec<&str> = super::BUILTIN.iter().map(|(n, _)| *n).collect();
    names.join(", ")
}

impl Scenario {
    /// Checks every field of `spec` and refuses the first impossible one.
    pub fn new(spec: ScenarioSpec) -> Result<Self, InvalidScenario> {
        validate(&spec)?;
        let guards = slots(&spec, Role::Guard);
        let invaders = slots(&spec, Role::Invader);
        let max_steps = (spec.time_limit / spec.dt).round() as u64;
        Ok(Self {
            spec,
            guards,
            invaders,
            max_steps,
        })
    }

    /// The scenario a reference names (a built-in name or a whole document) with its
    /// `path=value` overrides applied, checked. The CLI, the job API, the session API and the
    /// Python binding all build their scenarios here.
    pub fn resolve(scenario: &ScenarioRef, overrides: &[String]) -> Result<Self, ResolveError> {
        let spec = match scenario {
            ScenarioRef::Name(name) => {
                super::builtin(name).ok_or_else(|| ResolveError::UnknownName(name.clone()))?
            }
            ScenarioRef::Spec(spec) => (**spec).clone(),
        };
        if overrides.is_empty() {
            return Ok(Self::new(spec)?);
        }
        let edits = overrides
            .iter()
            .map(|o| proto::overrides::parse_override(o))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self::new(proto::overrides::apply_overrides(
            &spec, &edits,
        )?)?)
    }

    pub fn spec(&self) -> &ScenarioSpec {
        &self.spec
    }

    pub fn name(&self) -> &str {
        &self.spec.name
    }

    /// Slots of the guards, in slot order.
    pub fn guards(&self) -> &[usize] {
        &self.guards
    }

    /// Slots of the invaders, in slot order.
    pub fn invaders(&self) -> &[usize] {
        &self.invaders
    }

    pub fn players(&self) -> &[PlayerSpec] {
        &self.spec.players
    }

    /// The number of steps after which an episode is truncated.
    pub fn max_steps(&self) -> u64 {
        self.max_steps
    }

    /// Refuses the scenario when one episode may take more than `budget` steps (a server's bound
    /// on the work one request can ask for), naming `time_limit`.
    pub fn check_episode_steps(&self, budget: u64) -> Result<(), InvalidScenario> {
        if self.max_steps > budget {
            return Err(bad(
                "time_limit",
                format!(
                    "time_limit / dt = {} steps per episode; this server allows at most {budget}",
                    self.max_steps
                ),
            ));
        }
        Ok(())
    }

    /// Refuses the scenario when it has more than `max` players (a server's bound), naming
    /// `players`.
    pub fn check_players(&self, max: usize) -> Result<(), InvalidScenario> {
        if self.spec.players.len() > max {
            return Err(bad(
                "players",
                format!(
                    "{} players; this server allows at most {max}",
                    self.spec.players.len()
                ),
            ));
        }
        Ok(())
    }

    /// The largest rule base a FACL player of this scenario has (its actor and its critic hold
    /// one weight per rule).
    pub fn max_rule_base(&self) -> usize {
        let (guard, invader) = rule_bases(&self.spec);
        let has = |r: Role| self.spec.players.iter().any(|p| p.role == r);
        let g = if has(Role::Guard) { guard } else { 0.0 };
        let i = if has(Role::Invader) { invader } else { 0.0 };
        g.max(i) as usize
    }

    /// Refuses the scenario when a player's rule base would have more than `max` rules (a
    /// server's bound on the memory, disk and time one request may ask for), naming
    /// `facl.offset_sets`.
    pub fn check_rules(&self, max: usize) -> Result<(), InvalidScenario> {
        let rules = self.max_rule_base();
        if rules > max {
            let f = &self.spec.facl;
            return Err(bad(
                "facl.offset_sets",
                format!(
                    "with {} offset sets and {} angle sets a player's rule base has {rules} rules; this server allows at most {max}",
                    f.offset_sets, f.angle_sets
                ),
            ));
        }
        Ok(())
    }

    /// The same scenario with its test start moved to `starts` (one per player, in slot
    /// order; the poses a draw of [`crate::train::eval`] gives, inside the arena): a session's
    /// drawn start, recorded as a scenario records its own.
    pub fn with_starts(&self, starts: &[proto::Pose]) -> Self {
        let mut s = self.clone();
        for (p, start) in s.spec.players.iter_mut().zip(starts) {
            p.start = *start;
        }
        s
    }

    /// The distance from the territory's centre to the arena's farthest corner: the range of
    /// the territory frame's distances, which then cover the whole arena.
    pub fn farthest_from_territory(&self) -> f64 {
        farthest_corner(&self.spec)
    }

    /// How many guards an invader observes in this scenario (K, capped by the guards present).
    pub fn observed_guards(&self) -> usize {
        self.spec
            .facl
            .invader_observed_guards
            .min(self.guards.len())
    }

    /// The scenario with one player slot removed (for example the paper's "guard 2 absent").
    pub fn without_player(&self, slot: usize) -> Result<Self, InvalidScenario> {
        let mut spec = self.spec.clone();
        if slot >= spec.players.len() {
            return Err(bad("players", format!("there is no player slot {slot}")));
        }
        spec.players.remove(slot);
        Self::new(spec)
    }
}

fn slots(spec: &ScenarioSpec, role: Role) -> Vec<usize> {
    spec.players
        .iter()
        .enumerate()
        .filter(|(_, p)| p.role == role)
        .map(|(i, _)| i)
        .collect()
}

fn finite(field: &str, v: f64) -> Result<f64, InvalidScenario> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(bad(field, format!("must be a finite number, got {v}")))
    }
}

fn positive(field: &str, v: f64) -> Result<f64, InvalidScenario> {
    finite(field, v)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(bad(field, format!("must be positive, got {v}")))
    }
}

fn non_negative(field: &str, v: f64) -> Result<f64, InvalidScenario> {
    finite(field, v)?;
    if v >= 0.0 {
        Ok(v)
    } else {
        Err(bad(field, format!("must not be negative, got {v}")))
    }
}

fn unit_interval(field: &str, v: f64) -> Result<f64, InvalidScenario> {
    finite(field, v)?;
    if (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(bad(field, format!("must lie in [0, 1], got {v}")))
    }
}

fn inside(arena: &ArenaSpec, x: f64, y: f64) -> bool {
    (arena.x_min..=arena.x_max).contains(&x) && (arena.y_min..=arena.y_max).contains(&y)
}

fn half_side(field: &str, v: f64, side: f64) -> Result<f64, InvalidScenario> {
    if v <= side / 2.0 {
        Ok(v)
    } else {
        Err(bad(
            field,
            format!(
                "must be at most half the arena's smaller side ({}), got {v}",
                side / 2.0
            ),
        ))
    }
}

fn coordinate(field: &str, v: f64) -> Result<f64, InvalidScenario> {
    finite(field, v)?;
    if v.abs() <= MAX_COORD {
        Ok(v)
    } else {
        Err(bad(
            field,
            format!("must lie in [-{MAX_COORD:e}, {MAX_COORD:e}], got {v}"),
        ))
    }
}

/// The checks of a spec, each part in turn: the first fault found is the one reported.
fn validate(s: &ScenarioSpec) -> Result<(), InvalidScenario> {
    validate_arena(&s.arena)?;
    validate_territory(s)?;
    validate_timing(s)?;
    validate_players(s)?;
    validate_rewards(&s.rewards)?;
    validate_facl(&s.facl)?;
    validate_rule_bases(s)
}

/// The arena: finite, bounded coordinates, each maximum above its minimum.
fn validate_arena(a: &ArenaSpec) -> Result<(), InvalidScenario> {
    for (f, v) in [
        ("arena.x_min", a.x_min),
        ("arena.x_max", a.x_max),
        ("arena.y_min", a.y_min),
        ("arena.y_max", a.y_max),
    ] {
        coordinate(f, v)?;
    }
    if a.x_min >= a.x_max {
        return Err(bad(
            "arena.x_max",
            format!("must exceed arena.x_min ({})", a.x_min),
        ));
    }
    if a.y_min >= a.y_max {
        return Err(bad(
            "arena.y_max",
            format!("must exceed arena.y_min ({})", a.y_min),
        ));
    }
    Ok(())
}

/// The territory inside the arena, and its radius and the capture radius within half the
/// arena's smaller side.
fn validate_territory(s: &ScenarioSpec) -> Result<(), InvalidScenario> {
    let (a, t) = (&s.arena, &s.territory);
    finite("territory.center[0]", t.center[0])?;
    finite("territory.center[1]", t.center[1])?;
    if !inside(a, t.center[0], t.center[1]) {
        return Err(bad("territory.center", "must lie inside the arena"));
    }
    positive("territory.radius", t.radius)?;
    // Radii are bounded by the arena: a territory wider than half the arena, or a capture
    // radius that spans it, decides every game at its first step.
    let side = (a.x_max - a.x_min).min(a.y_max - a.y_min);
    half_side("territory.radius", t.radius, side)?;
    non_negative("capture_radius", s.capture_radius)?;
    half_side("capture_radius", s.capture_radius, side)?;
    Ok(())
}

/// The time step, the time limit (at most `MAX_STEPS` steps) and a steering gain the heading
/// loop settles under.
fn validate_timing(s: &ScenarioSpec) -> Result<(), InvalidScenario> {
    positive("dt", s.dt)?;
    positive("time_limit", s.time_limit)?;
    if s.dt > s.time_limit {
        return Err(bad("dt", "must not exceed time_limit"));
    }
    let steps = s.time_limit / s.dt;
    if steps > MAX_STEPS as f64 {
        return Err(bad(
            "time_limit",
            format!("asks for {steps:.0} steps of dt; at most {MAX_STEPS} are allowed"),
        ));
    }
    positive("steering_gain", s.steering_gain)?;
    if s.steering_gain * s.dt > 1.0 {
        return Err(bad(
            "steering_gain",
            format!(
                "steering_gain * dt must be at most 1 for the heading loop to settle, got {}",
                s.steering_gain * s.dt
            ),
        ));
    }
    Ok(())
}

/// At most `MAX_PLAYERS` players, an invader among them, each player valid.
fn validate_players(s: &ScenarioSpec) -> Result<(), InvalidScenario> {
    if s.players.len() > MAX_PLAYERS {
        return Err(bad(
            "players",
            format!("at most {MAX_PLAYERS} players, got {}", s.players.len()),
        ));
    }
    if !s.players.iter().any(|p| p.role == Role::Invader) {
        return Err(bad(
            "players",
            "needs at least one player with role \"invader\"",
        ));
    }
    for (i, p) in s.players.iter().enumerate() {
        validate_player(s, i, p)?;
    }
    Ok(())
}

/// Every reward finite.
fn validate_rewards(r: &proto::RewardSpec) -> Result<(), InvalidScenario> {
    finite("rewards.invader_territory", r.invader_territory)?;
    finite("rewards.invader_guard", r.invader_guard)?;
    finite("rewards.guard_invader", r.guard_invader)?;
    finite("rewards.guard_territory", r.guard_territory)?;
    Ok(())
}

/// The learning rates and their decays, the partitions, and the inputs that fit the frame.
fn validate_facl(f: &proto::FaclSpec) -> Result<(), InvalidScenario> {
    unit_interval("facl.gamma", f.gamma)?;
    unit_interval("facl.alpha0", f.alpha0)?;
    unit_interval("facl.beta0", f.beta0)?;
    non_negative("facl.sigma0_sq", f.sigma0_sq)?;
    unit_interval("facl.alpha_decay", f.alpha_decay)?;
    unit_interval("facl.beta_decay", f.beta_decay)?;
    unit_interval("facl.sigma_decay", f.sigma_decay)?;
    if !(3..=64).contains(&f.angle_sets) {
        return Err(bad(
            "facl.angle_sets",
            format!("must be 3 to 64, got {}", f.angle_sets),
        ));
    }
    if !(2..=64).contains(&f.offset_sets) {
        return Err(bad(
            "facl.offset_sets",
            format!("must be 2 to 64, got {}", f.offset_sets),
        ));
    }
    positive("facl.offset_range", f.offset_range)?;
    if f.offset_range > 2.0 * MAX_COORD {
        return Err(bad(
            "facl.offset_range",
            format!(
                "must be at most {:e}, got {}",
                2.0 * MAX_COORD,
                f.offset_range
            ),
        ));
    }
    if f.frame == proto::Frame::Territory && f.guard_inputs != proto::GuardInputs::Paper {
        return Err(bad(
            "facl.guard_inputs",
            "applies to the world frame only: in the territory frame a guard always observes its distance to the territory",
        ));
    }
    if f.invader_observed_guards > MAX_OBSERVED_GUARDS {
        return Err(bad(
            "facl.invader_observed_guards",
            format!(
                "at most {MAX_OBSERVED_GUARDS}, got {}",
                f.invader_observed_guards
            ),
        ));
    }
    Ok(())
}

/// Rule bases no larger than `MAX_RULES`, the invader's checked first.
fn validate_rule_bases(s: &ScenarioSpec) -> Result<(), InvalidScenario> {
    let (guard, invader) = rule_bases(s);
    if invader > MAX_RULES as f64 {
        return Err(bad(
            "facl",
            format!("the invader's rule base would have {invader:.0} rules; at most {MAX_RULES}"),
        ));
    }
    if guard > MAX_RULES as f64 {
        return Err(bad(
            "facl",
            format!("a guard's rule base would have {guard:.0} rules; at most {MAX_RULES}"),
        ));
    }
    Ok(())
}

/// The rules of a guard's and of an invader's rule base (as f64: a hostile spec may ask for
/// more than any integer holds): one set of each input's partition per rule.
fn rule_bases(s: &ScenarioSpec) -> (f64, f64) {
    let f = &s.facl;
    let guards = s.players.iter().filter(|p| p.role == Role::Guard).count();
    let k = f.invader_observed_guards.min(guards) as i32;
    let (offset, angle) = (f.offset_sets as f64, f.angle_sets as f64);
    match f.frame {
        proto::Frame::World => {
            let invader = offset.powi(2 * k) * angle;
            let distance = i32::from(f.guard_inputs == proto::GuardInputs::Distance);
            let guard = offset.powi(2 + distance) * angle;
            (guard, invader)
        }
        proto::Frame::Territory => {
            // See `facl::layout_for`: distances have offset_sets sets, the unsigned angle
            // angle_sets / 2 + 1, the signed one angle_sets.
            let bearing = (f.angle_sets / 2 + 1) as f64;
            let mates = if f.frame_mates { offset * angle } else { 1.0 };
            let guard = offset * bearing * offset * mates;
            let invader = if k == 0 {
                offset
            } else {
                offset.powi(1 + k) * bearing * angle.powi(k - 1)
            };
            (guard, invader)
        }
    }
}

fn farthest_corner(s: &ScenarioSpec) -> f64 {
    let [cx, cy] = s.territory.center;
    let a = &s.arena;
    (cx - a.x_min)
        .abs()
        .max((a.x_max - cx).abs())
        .hypot((cy - a.y_min).abs().max((a.y_max - cy).abs()))
}

fn validate_player(s: &ScenarioSpec, i: usize, p: &PlayerSpec) -> Result<(), InvalidScenario> {
    let at = |f: &str| format!("players[{i}].{f}");
    positive(&at("speed"), p.speed)?;
    if p.speed > MAX_SPEED {
        return Err(bad(
            at("speed"),
            format!(
                "must be at most {MAX_SPEED} units per second, got {}",
                p.speed
            ),
        ));
    }
    let side = (s.arena.x_max - s.arena.x_min).min(s.arena.y_max - s.arena.y_min);
    if p.speed * s.dt > MAX_STEP_FRACTION * side {
        return Err(bad(
            at("speed"),
            format!(
                "speed * dt = {} per step; at most {MAX_STEP_FRACTION} of the arena's smaller side ({})",
                p.speed * s.dt,
                MAX_STEP_FRACTION * side
            ),
        ));
    }
    finite(&at("start.x"), p.start.x)?;
    finite(&at("start.y"), p.start.y)?;
    finite(&at("start.heading"), p.start.heading)?;
    if !inside(&s.arena, p.start.x, p.start.y) {
        return Err(bad(
            at("start"),
            format!("({}, {}) lies outside the arena", p.start.x, p.start.y),
        ));
    }
    let r = &p.training_region;
    for (name, [lo, hi]) in [("x", r.x), ("y", r.y), ("heading", r.heading)] {
        finite(&at(&format!("training_region.{name}[0]")), lo)?;
        finite(&at(&format!("training_region.{name}[1]")), hi)?;
        if lo > hi {
            return Err(bad(
                at(&format!("training_region.{name}")),
                "must be [min, max] with min <= max",
            ));
        }
    }
    if !inside(&s.arena, r.x[0], r.y[0]) || !inside(&s.arena, r.x[1], r.y[1]) {
        return Err(bad(at("training_region"), "must lie inside the arena"));
    }
    Ok(())
}
