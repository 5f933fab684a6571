//! `path=value` overrides of a JSON document, as `territory train --set facl.beta0=0.1` and the
//! job API's `overrides` take them.
//!
//! The path is dotted, with numeric segments for array elements (`players.2.speed`); the value
//! is JSON (`0.1`, `"slide"`, `[1, 2]`), or taken as a string when it does not parse. The result
//! is re-read into the target type, so an override can only produce a document that type
//! accepts, and an unknown field is refused by `deny_unknown_fields` like any other.

use serde::{Serialize, de::DeserializeOwned};
use serde_json::Value;

/// An override that could not be applied.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OverrideError {
    /// The `path=value` text, or the path.
    pub what: String,
    /// Why it was refused.
    pub reason: String,
}

impl std::fmt::Display for OverrideError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "override {}: {}", self.what, self.reason)
    }
}

impl std::error::Error for OverrideError {}

/// Splits `path=value` into the path and the JSON value.
pub fn parse_override(text: &str) -> Result<(String, Value), OverrideError> {
    let Some((path, value)) = text.split_once('=') else {
        return Err(OverrideError {
            what: text.to_owned(),
            reason: "expected PATH=VALUE".into(),
        });
    };
    let value = serde_json::from_str(value).unwrap_or_else(|_| Value::String(value.to_owned()));
    Ok((path.trim().to_owned(), value))
}

/// Applies every `(path, value)` to `doc` and reads the result back as a `T`.
pub fn apply_overrides<T: Serialize + DeserializeOwned>(
    doc: &T,
    overrides: &[(String, Value)],
) -> Result<T, OverrideError> {
    let mut json = serde_json::to_value(doc).map_err(|e| OverrideError {
        what: String::new(),
        reason: e.to_string(),
    })?;
    for (path, value) in overrides {
        let fail = |reason: String| OverrideError {
            what: path.clone(),
            reason,
        };
        let mut node = &mut json;
        let segments: Vec<&str> = path.split('.').collect();
        for (k, seg) in segments.iter().enumerate() {
            let last = k + 1 == segments.len();
            node = match node {
                Value::Object(map) => {
                    if last {
                        map.insert((*seg).to_owned(), value.clone());
                        break;
                    }
                    map.entry((*seg).to_owned())
                        .or_insert_with(|| Value::Object(Default::default()))
                }
                Value::Array(items) => {
                    let i: usize = seg
                        .parse()
                        .map_err(|_| fail(format!("`{seg}` is not an array index")))?;
                    let len = items.len();
                    let slot = items
                        .get_mut(i)
                        .ok_or_else(|| fail(format!("index {i} is past the end ({len} items)")))?;
                    if last {
                        *slot = value.clone();
                        break;
                    }
                    slot
                }
                _ => {
                    return Err(fail(format!(
                        "`{seg}` is inside a value that is not an object or array"
                    )));
                }
            };
        }
    }
    serde_json::from_value(json).map_err(|e| OverrideError {
        what: "the result".into(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{ArenaRule, ScenarioSpec};

    fn spec() -> ScenarioSpec {
        serde_json::from_str(
            r#"{"players":[{"role":"invader","speed":1.3,"start":{"x":5,"y":25,"heading":0},
            "training_region":{"x":[6,11],"y":[22,27]}}]}"#,
        )
        .unwrap()
    }

    #[test]
    fn overrides_set_nested_fields_and_array_elements() {
        let o = [
            parse_override("facl.beta0=0.2").unwrap(),
            parse_override("players.0.speed=2").unwrap(),
            parse_override("arena_rule=slide").unwrap(),
        ];
        let s = apply_overrides(&spec(), &o).unwrap();
        assert_eq!(s.facl.beta0, 0.2);
        assert_eq!(s.players[0].speed, 2.0);
        assert_eq!(s.arena_rule, ArenaRule::Slide);
    }

    #[test]
    fn bad_overrides_are_refused_with_the_path() {
        assert!(parse_override("facl.beta0").is_err());
        let e =
            apply_overrides(&spec(), &[parse_override("players.3.speed=1").unwrap()]).unwrap_err();
        assert_eq!(e.what, "players.3.speed");
        let e =
            apply_overrides(&spec(), &[parse_override("facl.nonsense=1").unwrap()]).unwrap_err();
        assert!(e.reason.contains("nonsense"), "{e}");
    }
}
