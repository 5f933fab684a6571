//! Ownership by capability, without accounts: whatever a client creates (a session, a job, an
//! uploaded policy) answers an owner token once; what destroys or changes it later (delete,
//! cancel, restart, saving a slot's policy) must present that token, or the operator's, as
//! `Authorization: Bearer`. The server keeps only SHA-256 hashes of tokens and compares them in
//! constant time. What the server made itself has no owner token: only the operator may
//! destroy it. Pure rules: nothing here reads a request or the store.

use sha2::{Digest, Sha256};

/// A new owner token (128 random bits, hex) and the hash the server keeps of it.
pub fn new_token() -> (String, String) {
    let token = crate::ids::new_token();
    let hash = hash(&token);
    (token, hash)
}

/// The hash the server keeps of a token: SHA-256, hex.
pub fn hash(token: &str) -> String {
    Sha256::digest(token.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Who may act on a thing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Who {
    /// The client that created it.
    Owner,
    /// The operator of the server (`--admin-token`).
    Operator,
}

/// Why an action was refused: the same answer (403 `not_owner`) whatever the reason, with a
/// message that says what would be accepted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refused {
    /// No `Authorization: Bearer` was sent.
    #[error(
        "{what} needs the owner token its creation answered, as Authorization: Bearer TOKEN{operator}"
    )]
    NoToken {
        what: String,
        operator: &'static str,
    },
    /// A token was sent that is not the owner's (nor the operator's).
    #[error("the token sent is not the owner token of {what}{operator}")]
    WrongToken {
        what: String,
        operator: &'static str,
    },
    /// The server made it: only the operator may act on it.
    #[error("{what} belongs to the server: only the operator's token may do this")]
    ServerOwned { what: String },
}

/// Whether `presented` (a bearer token) may destroy or change `what`, owned by `owner` (a token
/// hash; `None`: the server's own). `operator` is the hash of the operator's token, when one is
/// configured.
pub fn authorize(
    what: &str,
    owner: Option<&str>,
    presented: Option<&str>,
    operator: Option<&str>,
) -> Result<Who, Refused> {
    let note = if operator.is_some() {
        " (or the operator's)"
    } else {
        ""
    };
    let Some(token) = presented else {
        return Err(match owner {
            Some(_) => Refused::NoToken {
                what: what.to_owned(),
                operator: note,
            },
            None => Refused::ServerOwned {
                what: what.to_owned(),
            },
        });
    };
    let h = hash(token);
    if operator.is_some_and(|op| crate::ids::secrets_equal(&h, op)) {
        return Ok(Who::Operator);
    }
    match owner {
        Some(o) if crate::ids::secrets_equal(&h, o) => Ok(Who::Owner),
        Some(_) => Err(Refused::WrongToken {
            what: what.to_owned(),
            operator: note,
        }),
        None => Err(Refused::ServerOwned {
            what: what.to_owned(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_long_random_and_kept_only_as_hashes() {
        let (a, ha) = new_token();
        let (b, hb) = new_token();
        assert_eq!(a.len(), 32, "128 bits in hex");
        assert_ne!(a, b);
        assert_ne!(ha, hb);
        assert_eq!(ha, hash(&a));
        assert_eq!(ha.len(), 64);
        assert!(!ha.contains(&a));
        // SHA-256 of "abc", the standard's test vector.
        assert_eq!(
            hash("abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn the_owner_and_the_operator_may_act_and_no_one_else() {
        let (tok, owner) = new_token();
        let (op, op_hash) = new_token();
        let what = "job j-1";
        assert_eq!(
            authorize(what, Some(&owner), Some(&tok), Some(&op_hash)),
            Ok(Who::Owner)
        );
        assert_eq!(
            authorize(what, Some(&owner), Some(&op), Some(&op_hash)),
            Ok(Who::Operator)
        );
        assert!(matches!(
            authorize(what, Some(&owner), Some("nope"), Some(&op_hash)),
            Err(Refused::WrongToken { .. })
        ));
        assert!(matches!(
            authorize(what, Some(&owner), None, None),
            Err(Refused::NoToken { .. })
        ));
        // A hash presented as a token is not the token.
        assert!(authorize(what, Some(&owner), Some(&owner), None).is_err());
    }

    #[test]
    fn what_the_server_made_only_the_operator_may_touch() {
        let (op, op_hash) = new_token();
        let what = "the default guards' job";
        assert_eq!(
            authorize(what, None, Some(&op), Some(&op_hash)),
            Ok(Who::Operator)
        );
        assert!(matches!(
            authorize(what, None, Some("anything"), Some(&op_hash)),
            Err(Refused::ServerOwned { .. })
        ));
        assert!(matches!(
            authorize(what, None, None, None),
            Err(Refused::ServerOwned { .. })
        ));
        let msg = authorize(what, None, None, None).unwrap_err().to_string();
        assert!(msg.contains("operator"), "{msg}");
    }
}
