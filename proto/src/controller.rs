//! Who plays a slot: the controller a request names and the one word that labels it. A leaf:
//! sessions, jobs, training summaries, evaluations and the CLI all take these words from here.

use serde::{Deserialize, Serialize};
use strum::VariantArray;

/// Who plays a slot: the one vocabulary of sessions (`slots`), jobs (`guards`, `invader`,
/// `slots`) and the CLI (whose text forms [`Controller::from_str`] parses).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Controller {
    /// A WebSocket client holding the slot's token steers it (sessions only).
    Human,
    /// The Apollonius optimal policy.
    Apollonius,
    /// Straight for the territory (invader) or the nearest invader (guard).
    Straight,
    /// A FACL controller: a stored policy (`policy`, a policy id; a file on the CLI), or zero
    /// weights without one. With `learn` it keeps learning (online FACL, exploring) while it
    /// plays; `learn` defaults to true without a policy and to false with one.
    Facl {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        policy: Option<String>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        learn: Option<bool>,
    },
}

impl Controller {
    /// Whether a FACL controller learns (false for every other kind).
    pub fn learns(&self) -> bool {
        match self {
            Controller::Facl { policy, learn } => learn.unwrap_or(policy.is_none()),
            _ => false,
        }
    }

    /// The stored policy (or file) a FACL controller starts from.
    pub fn policy(&self) -> Option<&str> {
        match self {
            Controller::Facl { policy, .. } => policy.as_deref(),
            _ => None,
        }
    }

    /// What plays the slot, in one word.
    pub fn label(&self) -> ControllerLabel {
        match self {
            Controller::Human => ControllerLabel::Human,
            Controller::Apollonius => ControllerLabel::Apollonius,
            Controller::Straight => ControllerLabel::Straight,
            Controller::Facl { .. } if self.learns() => ControllerLabel::FaclLearning,
            Controller::Facl { .. } => ControllerLabel::FaclFrozen,
        }
    }
}

wire_words! {
/// What plays a slot, in one word: how training summaries, sessions, stored games, the CLI's
/// results and the browser name a slot's controller. A FACL controller is `facl-learning` while
/// it learns (from zero weights or from a policy) and `facl-frozen` when it only plays its
/// policy.
pub enum ControllerLabel as "kebab-case" {
    Human,
    Apollonius,
    Straight,
    /// Records written before the labels were one vocabulary said `facl (continued)`.
    #[serde(alias = "facl (continued)")]
    FaclLearning,
    #[serde(alias = "facl (frozen)")]
    FaclFrozen,
}
}

impl ControllerLabel {
    /// A stored label, where the bare word `facl` of older records means `bare`: a learner in
    /// training summaries, a frozen policy in sessions and games.
    fn stored(word: &str, bare: Self) -> Result<Self, String> {
        match word {
            "facl" => Ok(bare),
            "facl (continued)" => Ok(Self::FaclLearning),
            "facl (frozen)" => Ok(Self::FaclFrozen),
            _ => word.parse().map_err(|_| {
                let words: Vec<&str> = Self::VARIANTS.iter().map(|l| l.as_str()).collect();
                format!(
                    "unknown controller label {word:?}: one of {}",
                    words.join(", ")
                )
            }),
        }
    }
}

/// Reads a label where an older record's `facl` meant a frozen policy (sessions, games).
pub(crate) fn label_or_frozen<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<ControllerLabel, D::Error> {
    let word = String::deserialize(d)?;
    ControllerLabel::stored(&word, ControllerLabel::FaclFrozen).map_err(serde::de::Error::custom)
}

/// Reads labels where an older record's `facl` meant a learner (training summaries).
pub(crate) fn labels_or_learning<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<Vec<ControllerLabel>, D::Error> {
    Vec::<String>::deserialize(d)?
        .iter()
        .map(|w| ControllerLabel::stored(w, ControllerLabel::FaclLearning))
        .collect::<Result<_, _>>()
        .map_err(serde::de::Error::custom)
}

impl std::str::FromStr for Controller {
    type Err = String;

    /// The text forms: `human`, `apollonius` (or `optimal`), `straight`, `facl` (zero weights,
    /// learning), `facl:REF` (the policy REF, learning from it where the context learns),
    /// `frozen:REF` (the policy REF, never learning).
    fn from_str(s: &str) -> Result<Self, String> {
        let facl = |policy: &str, learn| Controller::Facl {
            policy: Some(policy.to_owned()),
            learn: Some(learn),
        };
        match s {
            "human" => Ok(Controller::Human),
            "apollonius" | "optimal" => Ok(Controller::Apollonius),
            "straight" => Ok(Controller::Straight),
            "facl" => Ok(Controller::Facl {
                policy: None,
                learn: Some(true),
            }),
            _ => match s.split_once(':') {
                Some(("facl", r)) if !r.is_empty() => Ok(facl(r, true)),
                Some(("frozen", r)) if !r.is_empty() => Ok(facl(r, false)),
                _ => Err(format!(
                    "unknown controller {s:?}: use human, apollonius, straight, facl, facl:POLICY or frozen:POLICY"
                )),
            },
        }
    }
}
