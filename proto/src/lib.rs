//! Territory's wire types: everything that crosses the REST API, the WebSocket or a file.
//!
//! This crate knows JSON shapes and nothing else: no game logic, no I/O. Every closed set that
//! crosses the wire (controllers, outcomes, overlay shapes, policy sources, error codes) is an
//! enum here. The core converts between these types and its own in one place per module
//! (`game::scenario` for scenarios, `facl` for policy files, `train` for controllers,
//! summaries and trial records, `policies` for recorded episodes).

/// An enum whose variants are words on the wire: serde and strum rename them by the one rule
/// given (`"snake_case"`, `"kebab-case"`), and `as_str`, `parse` (strum's `FromStr`) and
/// `VARIANTS` come with it; the `words` tests check that serde and strum agree. Extra
/// derives (`Default`) go among the attributes.
macro_rules! wire_words {
    ($(#[$meta:meta])* $vis:vis enum $name:ident as $case:tt { $($body:tt)* }) => {
        $(#[$meta])*
        #[derive(
            Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize,
            strum::IntoStaticStr, strum::VariantArray,
        )]
        #[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
        #[serde(rename_all = $case)]
        #[strum(serialize_all = $case)]
        $vis enum $name { $($body)* }

        impl $name {
            /// The word as the wire writes it.
            pub fn as_str(self) -> &'static str {
                self.into()
            }
        }

        impl std::str::FromStr for $name {
            type Err = String;

            /// The word as the wire writes it; a refusal names every accepted word.
            fn from_str(s: &str) -> Result<Self, String> {
                $crate::parse_word(s)
            }
        }
    };
}

/// The variant of a word set whose word is `word`, or an error naming them all.
pub fn parse_word<T: strum::VariantArray + Copy + Into<&'static str>>(
    word: &str,
) -> Result<T, String> {
    T::VARIANTS
        .iter()
        .copied()
        .find(|v| Into::<&'static str>::into(*v) == word)
        .ok_or_else(|| {
            let words: Vec<&'static str> = T::VARIANTS.iter().map(|v| (*v).into()).collect();
            format!("{word:?} is not one of {}", words.join(", "))
        })
}

pub mod api;
pub mod bench;
pub mod codes;
pub mod controller;
pub mod env;
pub mod eval;
pub mod frame;
pub mod json;
pub mod ladder;
pub mod overrides;
pub mod policy;
pub mod scenario;
pub mod snapshot;
pub mod start;
pub mod train;
pub mod ws;

pub use codes::ErrorCode;
pub use eval::{
    EpisodeResult, EvalReport, Fate, FinalPlayer, PanelReport, PanelRow, StartResult, Unstoppable,
};
pub use policy::{InputPartition, PlayerPolicy, PolicyFile, PolicyOrigin};
pub use scenario::{
    AnglePartition, ApolloniusBoundary, ApolloniusSpec, ArenaRule, ArenaSpec, FaclSpec, Frame,
    FrameLengths, GuardInputs, PlayerSpec, Pose, RegionSpec, RewardSpec, Role, ScenarioSpec,
    TerminalValue, TerritoryFrame, TerritorySpec,
};
pub use start::Start;
pub use train::{
    Opponent, Outcome, OutcomeCounts, TrainPlan, TrainSummary, TrajectoryRecord, TrialRecord,
};

#[cfg(test)]
mod words {
    //! Every enum's words come from one rule: serde's and strum's renames must agree, for every
    //! variant, in both directions.
    use strum::VariantArray;

    fn agree<T>(what: &str)
    where
        T: VariantArray
            + serde::Serialize
            + serde::de::DeserializeOwned
            + PartialEq
            + std::fmt::Debug,
        for<'a> &'static str: From<T>,
        T: Copy,
    {
        for &v in T::VARIANTS {
            let word: &'static str = v.into();
            assert_eq!(serde_json::to_value(v).unwrap(), word, "{what} {v:?}");
            assert_eq!(
                serde_json::from_value::<T>(serde_json::Value::from(word)).unwrap(),
                v,
                "{what} {word}"
            );
        }
    }

    #[test]
    fn serde_and_as_str_say_the_same_word() {
        agree::<crate::api::JobStatus>("JobStatus");
        agree::<crate::api::TrialStatus>("TrialStatus");
        agree::<crate::api::SessionStatus>("SessionStatus");
        agree::<crate::start::Start>("Start");
        agree::<crate::api::ControllerLabel>("ControllerLabel");
        agree::<crate::Outcome>("Outcome");
        agree::<crate::Role>("Role");
        agree::<crate::Fate>("Fate");
        agree::<crate::Opponent>("Opponent");
        agree::<crate::api::NodeKind>("NodeKind");
        agree::<crate::env::EnvController>("EnvController");
        agree::<crate::env::Observation>("Observation");
        agree::<crate::env::Rewards>("Rewards");
        agree::<crate::env::EpisodeEnd>("EpisodeEnd");
    }

    #[test]
    fn older_records_keep_their_meaning() {
        use crate::api::ControllerLabel as L;
        #[derive(serde::Deserialize)]
        struct Summary {
            #[serde(deserialize_with = "crate::controller::labels_or_learning")]
            controllers: Vec<L>,
        }
        let summary = serde_json::from_value::<Summary>(serde_json::json!(
            {"controllers": ["facl", "facl (continued)", "facl (frozen)", "apollonius"]}
        ))
        .unwrap()
        .controllers;
        assert_eq!(
            summary,
            [
                L::FaclLearning,
                L::FaclLearning,
                L::FaclFrozen,
                L::Apollonius
            ]
        );
        let player: crate::api::GamePlayer = serde_json::from_value(
            serde_json::json!({"slot": 0, "role": "guard", "controller": "facl", "policy": "p-1"}),
        )
        .unwrap();
        assert_eq!(player.controller, L::FaclFrozen);
        let refused = serde_json::from_value::<crate::api::GamePlayer>(
            serde_json::json!({"slot": 0, "role": "guard", "controller": "facl-lerning"}),
        )
        .unwrap_err();
        assert!(
            refused.to_string().contains("facl-learning, facl-frozen"),
            "{refused}"
        );
    }
}
