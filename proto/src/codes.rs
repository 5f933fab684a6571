//! Every error code the server sends, over REST (`ErrorBody.code`) and over the WebSocket
//! (`ErrorMessage.code`): one enum, each code once, so the OpenAPI document lists them all.
//! The wire form is the variant's name in snake_case; `as_str` spells the same (tested).

use serde::{Deserialize, Serialize};

macro_rules! codes {
    ($($(#[doc = $doc:literal])* $variant:ident = $text:literal,)*) => {
        /// A machine-readable error code (docs/protocol.md and docs/operations.md say when each
        /// is sent).
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
        #[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
        #[serde(rename_all = "snake_case")]
        pub enum ErrorCode {
            $($(#[doc = $doc])* $variant,)*
        }

        impl ErrorCode {
            /// Every code, in declaration order.
            pub const ALL: &'static [ErrorCode] = &[$(ErrorCode::$variant,)*];

            /// The code as it is written on the wire.
            pub fn as_str(self) -> &'static str {
                match self {
                    $(ErrorCode::$variant => $text,)*
                }
            }
        }
    };
}

codes! {
    /// Unknown id, path, scenario or policy.
    NotFound = "not_found",
    /// A WebSocket upgrade on a node that does not own the session (HTTP 421, with
    /// `owner_url`).
    WrongNode = "wrong_node",
    /// A request that is wrong in a way no other code names.
    BadRequest = "bad_request",
    /// A bug of the server.
    Internal = "internal",
    /// The database failed.
    Storage = "storage",
    InvalidScenario = "invalid_scenario",
    InvalidSlots = "invalid_slots",
    PolicyMismatch = "policy_mismatch",
    InvalidJob = "invalid_job",
    /// A rematch (or a rematch message) before the game ended.
    NotEnded = "not_ended",
    RematchRate = "rematch_rate",
    NotFacl = "not_facl",
    JobFinal = "job_final",
    JobRunning = "job_running",
    QueueFull = "queue_full",
    /// One address already has its share of the job queue waiting (HTTP 429).
    QueueShare = "queue_share",
    TooManySessions = "too_many_sessions",
    StoreBusy = "store_busy",
    /// The node is draining (stopping, its games handed to another node): it takes no new
    /// session (HTTP 503 with Retry-After; its `/health` says `draining`).
    Draining = "draining",
    PolicyQuota = "policy_quota",
    InsufficientStorage = "insufficient_storage",
    /// Too many requests (REST) or messages (WebSocket) from one client.
    RateLimited = "rate_limited",
    TooManyConnections = "too_many_connections",
    TooManyConnectionsFromAddress = "too_many_connections_from_address",
    RequestTimeout = "request_timeout",
    /// A body (REST) or a frame (WebSocket) over its limit.
    TooLarge = "too_large",
    UnsupportedMediaType = "unsupported_media_type",
    MalformedJson = "malformed_json",
    InvalidBody = "invalid_body",
    BadPath = "bad_path",
    BadQuery = "bad_query",
    MethodNotAllowed = "method_not_allowed",
    OriginNotAllowed = "origin_not_allowed",
    BadToken = "bad_token",
    TokenUsed = "token_used",
    TokenExpired = "token_expired",
    SlotTaken = "slot_taken",
    /// A request that destroys or changes what another client created (HTTP 403): it needs the
    /// owner's token (or the operator's) as `Authorization: Bearer`.
    NotOwner = "not_owner",
    /// A `Host` this server does not answer for (HTTP 403; DNS rebinding).
    HostNotAllowed = "host_not_allowed",
    /// A `Host` header that is not a host and port (HTTP 400).
    BadHost = "bad_host",
    /// One address holds as many live sessions as it may (HTTP 429).
    TooManySessionsFromAddress = "too_many_sessions_from_address",
    /// A session would take its address past its share of the sessions' memory (HTTP 429).
    MemoryPerAddress = "memory_per_address",
    /// The live sessions hold as much memory as the server gives them (HTTP 503).
    MemoryFull = "memory_full",
    /// One address holds as many job event streams as it may (HTTP 429).
    TooManyEventStreams = "too_many_event_streams",
    /// An uploaded policy whose rule base is over the server's budget (HTTP 400).
    TooManyRules = "too_many_rules",
    /// A connection refused before HTTP for its PROXY protocol header: missing from a trusted
    /// proxy, malformed, or sent by a peer not trusted to send one (closed, never answered).
    ProxyHeader = "proxy_header",
    /// An error answer without a more precise code.
    Error = "error",
    /// WebSocket: a frame that is not a client message.
    Malformed = "malformed",
    UnknownType = "unknown_type",
    NonFinite = "non_finite",
    NotAPlayer = "not_a_player",
    ProtocolVersion = "protocol_version",
}

impl std::fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl PartialEq<str> for ErrorCode {
    fn eq(&self, other: &str) -> bool {
        self.as_str() == other
    }
}

impl PartialEq<&str> for ErrorCode {
    fn eq(&self, other: &&str) -> bool {
        self.as_str() == *other
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_code_is_written_once_and_reads_back() {
        let mut seen = std::collections::HashSet::new();
        for &c in ErrorCode::ALL {
            assert!(seen.insert(c.as_str()), "{c} twice");
            let json = serde_json::to_string(&c).unwrap();
            assert_eq!(json, format!("\"{}\"", c.as_str()));
            assert_eq!(serde_json::from_str::<ErrorCode>(&json).unwrap(), c);
        }
    }
}
