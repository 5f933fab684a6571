//! Where a game starts: the one word set of sessions (`CreateSession.start`), training plans
//! (`TrainPlan.starts_from`, `territory train --train-starts-from`), evaluations (`territory eval
//! --starts-from`, the panel's `from`) and the Python environments (`start`). Each context takes
//! the words that mean something there ([`Start::SESSION`], [`Start::TRAINING`],
//! [`Start::EVALUATION`]) and refuses the others naming what it takes ([`Start::within`]).

wire_words! {
/// Where a game starts. `Default` is a session's (the scenario's start); training and
/// evaluation default to the regions ([`Start::regions`]).
#[derive(Default)]
pub enum Start as "snake_case" {
    /// The scenario's test start (the paper's), every game. Sessions and environments only:
    /// the default of a session.
    #[default]
    Scenario,
    /// Each player uniformly in its training region: the paper's training starts, and the
    /// default of training and evaluation.
    Regions,
    /// Across the whole arena: each invader far from the territory, each guard between the
    /// territory and an invader (the rule is documented in the core's `train::eval`).
    Arena,
    /// Training only: a curriculum from the regions to the arena. Epoch e of E starts each
    /// player the share e / (E - 1) of the way from a region start to an arena start (both
    /// drawn), so the first epoch starts in the training regions and the last across the arena.
    Widening,
    /// Training only: a mixture, each training episode from the regions or across the arena
    /// by a fair coin (drawn from the trial's generator).
    Mixed,
}
}

impl Start {
    /// What a session (and a Python environment) may start from.
    pub const SESSION: &'static [Start] = &[Start::Scenario, Start::Regions, Start::Arena];
    /// What training episodes may start from.
    pub const TRAINING: &'static [Start] =
        &[Start::Regions, Start::Arena, Start::Widening, Start::Mixed];
    /// What an evaluation's starts may be drawn from.
    pub const EVALUATION: &'static [Start] = &[Start::Regions, Start::Arena];

    /// Training's and evaluation's default: the training regions.
    pub fn regions() -> Self {
        Start::Regions
    }

    /// `self` when `context` (e.g. "a session") takes it, else an error naming what it takes.
    pub fn within(self, context: &str, allowed: &[Start]) -> Result<Self, String> {
        if allowed.contains(&self) {
            return Ok(self);
        }
        Err(refusal(context, allowed, self.as_str()))
    }

    /// A word of `allowed`, for a command line (clap) or a query parameter: the word parsed
    /// and checked in one step; a refusal names the context's words, not every start's.
    pub fn parse_within(word: &str, context: &str, allowed: &[Start]) -> Result<Self, String> {
        match word.parse::<Start>() {
            Ok(start) => start.within(context, allowed),
            Err(_) => Err(refusal(context, allowed, &format!("{word:?}"))),
        }
    }
}

/// "`context` starts from a, b or c, not `given`".
fn refusal(context: &str, allowed: &[Start], given: &str) -> String {
    let words: Vec<&str> = allowed.iter().map(|s| s.as_str()).collect();
    let list = match words.split_last() {
        Some((last, [])) => (*last).to_owned(),
        Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
        None => String::new(),
    };
    format!("{context} starts from {list}, not {given}")
}

#[cfg(test)]
mod tests {
    use super::Start;

    #[test]
    fn each_context_takes_its_words_and_names_them_in_a_refusal() {
        assert_eq!(
            Start::parse_within("widening", "training", Start::TRAINING),
            Ok(Start::Widening)
        );
        assert_eq!(
            Start::parse_within("widening", "a session", Start::SESSION),
            Err("a session starts from scenario, regions or arena, not widening".into())
        );
        assert_eq!(
            Start::parse_within("scenario", "an evaluation", Start::EVALUATION),
            Err("an evaluation starts from regions or arena, not scenario".into())
        );
        assert_eq!(
            Start::parse_within("everywhere", "training", Start::TRAINING),
            Err(
                "training starts from regions, arena, widening or mixed, not \"everywhere\"".into()
            )
        );
        for context in [Start::SESSION, Start::TRAINING, Start::EVALUATION] {
            assert!(context.contains(&Start::Regions) && context.contains(&Start::Arena));
        }
    }
}
