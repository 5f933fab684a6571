//! Reading JSON with errors that name the field at fault (`players[0].start.heading: invalid
//! type: string "NaN", expected f64`), for files and request bodies alike.

use serde::de::DeserializeOwned;

/// A JSON document that could not be read as the expected type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JsonError {
    /// Where in the document, as a path like `players[0].start.heading`; `.` for the root.
    pub path: String,
    /// What serde said, with line and column.
    pub message: String,
}

impl std::fmt::Display for JsonError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.path == "." {
            write!(f, "{}", self.message)
        } else {
            write!(f, "{}: {}", self.path, self.message)
        }
    }
}

impl std::error::Error for JsonError {}

/// Parses `text` as a `T`, reporting the path of the first field that does not fit.
pub fn from_json_str<T: DeserializeOwned>(text: &str) -> Result<T, JsonError> {
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de).map_err(|e| JsonError {
        path: e.path().to_string(),
        message: e.into_inner().to_string(),
    })
}

/// As [`from_json_str`] for bytes.
pub fn from_json_slice<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, JsonError> {
    let de = &mut serde_json::Deserializer::from_slice(bytes);
    serde_path_to_error::deserialize(de).map_err(|e| JsonError {
        path: e.path().to_string(),
        message: e.into_inner().to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ScenarioSpec;

    #[test]
    fn errors_name_the_field() {
        let text = r#"{"players":[{"role":"invader","speed":1.3,"start":{"x":5,"y":25,"heading":"NaN"},
            "training_region":{"x":[6,11],"y":[22,27]}}]}"#;
        let e = from_json_str::<ScenarioSpec>(text).unwrap_err();
        assert_eq!(e.path, "players[0].start.heading");
        let e = from_json_str::<ScenarioSpec>("{\"players\": [], \"colour\": 1}").unwrap_err();
        assert!(e.to_string().contains("colour"), "{e}");
    }
}
