//! The scenario: the whole setup of one game, as a user writes it in JSON.
//!
//! Every field has the paper's value as its default, so `{}` is not a valid scenario (it has no
//! players) but a file that lists only the players is. `territory scenario show NAME` prints a
//! complete one to start from. This module only describes the shape; the server's `game` module
//! validates it and refuses impossible values with a message that names the field.

use serde::{Deserialize, Serialize};

/// A complete game setup: arena, territory, rules, players, rewards and learning settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct ScenarioSpec {
    /// Short identifier, for listings and file names.
    #[serde(default = "default_name")]
    pub name: String,
    /// One sentence on what the scenario is for.
    #[serde(default)]
    pub description: String,
    /// The rectangular playing area.
    #[serde(default)]
    pub arena: ArenaSpec,
    /// What happens to a step that would leave the arena.
    #[serde(default)]
    pub arena_rule: ArenaRule,
    /// The circular territory the invaders try to reach.
    #[serde(default)]
    pub territory: TerritorySpec,
    /// A guard captures an invader within this distance (R_C).
    #[serde(default = "default_capture_radius")]
    pub capture_radius: f64,
    /// Sampling time in seconds: one step of the game (RK2) and one tick of a live session.
    #[serde(default = "default_dt")]
    pub dt: f64,
    /// Game time in seconds after which the episode is truncated.
    #[serde(default = "default_time_limit")]
    pub time_limit: f64,
    /// Proportional heading gain K of eq. (31): omega = K * wrap(U - theta).
    #[serde(default = "default_steering_gain")]
    pub steering_gain: f64,
    /// The players, guards and invaders, in slot order.
    pub players: Vec<PlayerSpec>,
    /// Instantaneous reward weights, eqs. (23) and (26)-(27).
    #[serde(default)]
    pub rewards: RewardSpec,
    /// Fuzzy controller and actor-critic settings (section 3 and 5 of the paper).
    #[serde(default)]
    pub facl: FaclSpec,
    /// How the Apollonius optimal policy builds its dominance regions.
    #[serde(default)]
    pub apollonius: ApolloniusSpec,
}

fn default_name() -> String {
    "custom".to_owned()
}
fn default_capture_radius() -> f64 {
    2.0
}
fn default_dt() -> f64 {
    0.01
}
fn default_time_limit() -> f64 {
    60.0
}
fn default_steering_gain() -> f64 {
    1.0
}

/// An axis-aligned rectangle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct ArenaSpec {
    pub x_min: f64,
    pub x_max: f64,
    pub y_min: f64,
    pub y_max: f64,
}

impl Default for ArenaSpec {
    fn default() -> Self {
        Self {
            x_min: 0.0,
            x_max: 30.0,
            y_min: 0.0,
            y_max: 30.0,
        }
    }
}

/// The arena rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum ArenaRule {
    /// The paper's rule: a step that would leave the arena leaves the position unchanged (the
    /// heading still turns).
    #[default]
    Stay,
    /// Each coordinate is clamped to the arena, so a player slides along a wall.
    Slide,
}

/// The circular territory.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct TerritorySpec {
    pub center: [f64; 2],
    pub radius: f64,
}

impl Default for TerritorySpec {
    fn default() -> Self {
        Self {
            center: [22.0, 8.0],
            radius: 3.0,
        }
    }
}

wire_words! {
/// Whether a player defends or attacks the territory.
pub enum Role as "snake_case" {
    Guard,
    Invader,
}
}

/// A position and heading (radians from the global x axis).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub heading: f64,
}

/// One player slot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(from = "PlayerSpecFile")]
pub struct PlayerSpec {
    pub role: Role,
    /// Constant linear speed, units per second.
    pub speed: f64,
    /// Where the test episode (and a live session) starts.
    pub start: Pose,
    /// Where training episodes start, drawn uniformly. Optional in a file: it defaults to the
    /// start position with a uniform heading, so a hand-written scenario for `eval` or a live
    /// session needs none.
    pub training_region: RegionSpec,
}

/// [`PlayerSpec`] as a file may write it.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PlayerSpecFile {
    role: Role,
    speed: f64,
    start: Pose,
    #[serde(default)]
    training_region: Option<RegionSpec>,
}

impl From<PlayerSpecFile> for PlayerSpec {
    fn from(f: PlayerSpecFile) -> Self {
        let training_region = f.training_region.unwrap_or(RegionSpec {
            x: [f.start.x, f.start.x],
            y: [f.start.y, f.start.y],
            heading: default_heading_range(),
        });
        Self {
            role: f.role,
            speed: f.speed,
            start: f.start,
            training_region,
        }
    }
}

/// A rectangle of start positions and an interval of start headings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct RegionSpec {
    pub x: [f64; 2],
    pub y: [f64; 2],
    /// Start headings are drawn uniformly from this interval (radians).
    #[serde(default = "default_heading_range")]
    pub heading: [f64; 2],
}

fn default_heading_range() -> [f64; 2] {
    [-std::f64::consts::PI, std::f64::consts::PI]
}

/// Reward weights.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct RewardSpec {
    /// D of eq. (23): weight of the invader's progress toward the territory.
    #[serde(default = "default_d")]
    pub invader_territory: f64,
    /// J of eq. (23): weight of the invader's distance gained from each observed guard.
    #[serde(default = "default_j")]
    pub invader_guard: f64,
    /// P of eqs. (26)-(27): weight of the guard's progress toward the invader.
    #[serde(default = "default_p")]
    pub guard_invader: f64,
    /// M of eqs. (26)-(27): weight of the guard's progress toward the territory.
    #[serde(default = "default_m")]
    pub guard_territory: f64,
}

fn default_d() -> f64 {
    3.0
}
fn default_j() -> f64 {
    1.0
}
fn default_p() -> f64 {
    1.1
}
fn default_m() -> f64 {
    1.0
}

impl Default for RewardSpec {
    fn default() -> Self {
        Self {
            invader_territory: default_d(),
            invader_guard: default_j(),
            guard_invader: default_p(),
            guard_territory: default_m(),
        }
    }
}

/// How the angle input's fuzzy sets are laid out on [-pi, pi].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum AnglePartition {
    /// The sets are spread evenly around the circle; the set next to -pi is the one next to +pi.
    #[default]
    Wrapping,
    /// The other reading of the text: centres at both ends, so -pi and +pi are two sets.
    Ends,
}

/// What a guard's fuzzy controller observes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum GuardInputs {
    /// The paper's three (eq. 4): the angle of its line of sight to the territory's centre and
    /// the offset to the nearest invader. The distance to the territory is not among them.
    #[default]
    Paper,
    /// The paper's three and the distance to the territory's centre, second (fuzzified on
    /// [0, offset_range] with offset_sets sets): with it, a guard's inputs fix where it, the
    /// invader and the territory are.
    Distance,
}

/// In which frame a fuzzy controller observes the game and steers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Frame {
    /// The paper's: world-frame angles and offsets, and a world-frame heading.
    #[default]
    World,
    /// The territory's: centred on the territory, its x-axis toward the invader the player
    /// guards against (for an invader: toward itself), reflected so that the observing guard
    /// (for an invader: the first guard it observes) lies on the positive side. The inputs are
    /// distances to the territory and angles from the invader's bearing; the heading the
    /// controller chooses is in that frame and is turned (and reflected) back before it is
    /// applied. The game is the same under rotation about the territory and under reflection
    /// across the territory-invader line, and so is such a player (walls aside).
    Territory,
}

/// How the territory frame gives the guards' distances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum FrameLengths {
    /// As they are, on [0, the farthest corner of the arena from the territory's centre].
    #[default]
    Raw,
    /// Divided by the invader's distance to the territory, on [0, 2]; the invader's own
    /// distance stays raw.
    Scaled,
}

/// What a controller in the territory frame observes, as a policy file records it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct TerritoryFrame {
    /// Whether guards' distances are raw or scaled by the invader's.
    #[serde(default)]
    pub lengths: FrameLengths,
    /// Whether a guard also observes its nearest fellow guard (its distance to the territory
    /// and its signed angle from the invader's bearing), to coordinate.
    #[serde(default)]
    pub mates: bool,
}

/// What the TD target uses for the value of the next state when a step ends the episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum TerminalValue {
    /// V(x_{t+1}) = 0 at capture or arrival (the state after the end is worth nothing); the time
    /// limit still bootstraps, since truncation is not an outcome of the player's actions.
    #[default]
    Zero,
    /// Always bootstrap with the critic's estimate of the final state.
    Bootstrap,
}

/// Fuzzy controller and actor-critic settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct FaclSpec {
    /// Discount factor gamma.
    #[serde(default = "default_gamma")]
    pub gamma: f64,
    /// Critic learning rate alpha_0.
    #[serde(default = "default_alpha")]
    pub alpha0: f64,
    /// Actor learning rate beta_0.
    #[serde(default = "default_beta")]
    pub beta0: f64,
    /// Exploration noise variance sigma_0^2.
    #[serde(default = "default_sigma_sq")]
    pub sigma0_sq: f64,
    /// After epoch k, alpha = alpha_decay^k alpha_0.
    #[serde(default = "default_alpha_decay")]
    pub alpha_decay: f64,
    /// After epoch k, beta = beta_decay^k beta_0.
    #[serde(default = "default_beta_decay")]
    pub beta_decay: f64,
    /// After epoch k, sigma^2 = sigma_decay^k sigma_0^2.
    #[serde(default = "default_sigma_decay")]
    pub sigma_decay: f64,
    /// Number of triangular sets on the angle input.
    #[serde(default = "default_angle_sets")]
    pub angle_sets: usize,
    /// Layout of the angle sets.
    #[serde(default)]
    pub angle_partition: AnglePartition,
    /// Number of triangular sets on each offset input.
    #[serde(default = "default_offset_sets")]
    pub offset_sets: usize,
    /// Offsets are fuzzified on [-offset_range, offset_range]; values outside are clamped.
    #[serde(default = "default_offset_range")]
    pub offset_range: f64,
    /// What a guard observes in the world frame (the territory frame has its own inputs).
    #[serde(default)]
    pub guard_inputs: GuardInputs,
    /// The frame every new controller observes and steers in.
    #[serde(default)]
    pub frame: Frame,
    /// In the territory frame: raw or scaled distances.
    #[serde(default)]
    pub frame_lengths: FrameLengths,
    /// In the territory frame: whether a guard observes its nearest fellow guard too.
    #[serde(default)]
    pub frame_mates: bool,
    /// How many of the nearest guards an invader observes (2 for the paper's 5-input invader).
    #[serde(default = "default_observed_guards")]
    pub invader_observed_guards: usize,
    /// The TD target at a terminal step.
    #[serde(default)]
    pub terminal_value: TerminalValue,
}

fn default_gamma() -> f64 {
    0.5
}
fn default_alpha() -> f64 {
    0.1
}
fn default_beta() -> f64 {
    0.05
}
fn default_sigma_sq() -> f64 {
    1.0
}
fn default_alpha_decay() -> f64 {
    0.999
}
fn default_beta_decay() -> f64 {
    0.994
}
fn default_sigma_decay() -> f64 {
    0.994
}
fn default_angle_sets() -> usize {
    10
}
fn default_offset_sets() -> usize {
    7
}
fn default_offset_range() -> f64 {
    30.0
}
fn default_observed_guards() -> usize {
    2
}

impl Default for FaclSpec {
    fn default() -> Self {
        Self {
            gamma: default_gamma(),
            alpha0: default_alpha(),
            beta0: default_beta(),
            sigma0_sq: default_sigma_sq(),
            alpha_decay: default_alpha_decay(),
            beta_decay: default_beta_decay(),
            sigma_decay: default_sigma_decay(),
            angle_sets: default_angle_sets(),
            angle_partition: AnglePartition::default(),
            offset_sets: default_offset_sets(),
            offset_range: default_offset_range(),
            guard_inputs: GuardInputs::default(),
            frame: Frame::default(),
            frame_lengths: FrameLengths::default(),
            frame_mates: false,
            invader_observed_guards: default_observed_guards(),
            terminal_value: TerminalValue::default(),
        }
    }
}

/// The boundary of a guard's capture region used by the optimal policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum ApolloniusBoundary {
    /// The guard captures at P when |GP| - R_C <= lambda |IP| (a Cartesian oval): the capture
    /// radius belongs in the dominance condition.
    #[default]
    Oval,
    /// The textbook Apollonius circle |GP| = lambda |IP| of eqs. (29)-(30), ignoring R_C.
    Circle,
}

/// Optimal-policy settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct ApolloniusSpec {
    #[serde(default)]
    pub boundary: ApolloniusBoundary,
}
