//! Who this process is among the nodes: its name, the URL clients reach it at, and where a
//! session's socket is on it. Below both the sessions and the cluster, which use it.

/// A node's name and where clients reach it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeId {
    pub name: String,
    /// The base URL clients use for this node, without a trailing slash (may carry a path
    /// prefix, e.g. a proxy's `http://host/n/node1`).
    pub public_url: String,
    /// Random per process start.
    pub incarnation: String,
}

impl NodeId {
    pub fn new(name: String, public_url: &str) -> Self {
        Self {
            name,
            public_url: public_url.trim_end_matches('/').to_owned(),
            incarnation: crate::ids::new_token(),
        }
    }

    /// The absolute WebSocket URL of session `id` on this node.
    pub fn ws_url(&self, id: &str) -> String {
        ws_url(&self.public_url, id)
    }
}

/// The absolute WebSocket URL of session `id` on the node whose base URL is `base`.
pub fn ws_url(base: &str, id: &str) -> String {
    let base = base.trim_end_matches('/');
    let ws = if let Some(rest) = base.strip_prefix("https://") {
        format!("wss://{rest}")
    } else if let Some(rest) = base.strip_prefix("http://") {
        format!("ws://{rest}")
    } else {
        base.to_owned()
    };
    format!("{ws}/api/sessions/{id}/ws")
}
