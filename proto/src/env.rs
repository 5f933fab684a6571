//! The words of a learning environment's setup (the core's `env`, the Python package's
//! arguments): who plays the other slots, what a learner observes, how it is rewarded, and when
//! its episode ends. Closed sets, so the binding parses them here and nowhere else.

wire_words! {
/// What plays a slot the learners do not: the core's controllers a Python environment names.
pub enum EnvController as "snake_case" {
    /// The Apollonius policy (optimal play).
    Apollonius,
    /// Straight ahead, for an invader toward the territory.
    Straight,
    /// A stored FACL policy's entry for the slot, frozen (with a policy file).
    Policy,
}
}

wire_words! {
/// What a learner observes.
pub enum Observation as "snake_case" {
    /// Its controller's inputs (the scenario's `facl` settings; the paper's by default).
    Inputs,
    /// The whole state: `x, y, heading, active` of every slot.
    State,
}
}

wire_words! {
/// What a learner is rewarded with.
pub enum Rewards as "snake_case" {
    /// The paper's shaped rewards, every step (eqs. 23, 26-27).
    Paper,
    /// The payoff at the end only.
    Payoff,
}
}

wire_words! {
/// When an environment's episode ends (and a batch resets the game).
pub enum EpisodeEnd as "snake_case" {
    /// When the game is over: no invader left, or the time limit.
    Game,
    /// When every learner has stopped (an invader captured or arrived), or the game is over:
    /// one invader's episode in a game of several.
    Learners,
}
}
