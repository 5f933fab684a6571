//! A node among others: its name and public address, its heartbeat in the store, and the
//! publication of the sessions it owns, so that any node can list them, say where each lives,
//! and report them `lost` once their owner stops renewing them.
//!
//! Placement: a session starts on the node that created it (a front door that spreads requests
//! round-robin spreads sessions with them) and moves when that node stops (`sessions::resume`).
//! Its id names no node; its `ws_url` is on its current node's `--public-url`.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use proto::api::{NodeInfo, NodeKind, SessionInfo, SessionStatus};
use tokio_util::sync::CancellationToken;

use crate::jobs::Jobs;
use crate::node::{NodeId, ws_url};
use crate::sessions::Sessions;
use crate::storage::{NodeBeat, SessionRow, StorageError, Store};

/// How often a node beats and publishes its sessions.
pub const BEAT_EVERY: Duration = Duration::from_secs(1);

/// The default node name: the host name and a short random suffix, so two processes on one
/// host differ.
pub fn default_node_name() -> String {
    let host = std::fs::read_to_string("/etc/hostname")
        .ok()
        .map(|h| h.trim().to_owned())
        .filter(|h| !h.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "node".into());
    let host: String = host
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || *c == '-')
        .take(40)
        .collect();
    format!("{host}-{}", &crate::ids::new_token()[..4])
}

/// Node names are path segments (`/n/{node}/`) and id suffixes: 1 to 63 letters, digits, `-`
/// or `_`.
pub fn check_node_name(name: &str) -> Result<(), String> {
    if name.is_empty()
        || name.len() > 63
        || !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(format!(
            "node name {name:?}: use 1 to 63 letters, digits, '-' or '_'"
        ));
    }
    Ok(())
}

/// The part of a session that other nodes see change: status, players connected, spectators,
/// games. Tick and time are published with it, not on every tick.
fn published_key(i: &SessionInfo) -> String {
    let connected: Vec<Option<bool>> = i.slots.iter().map(|s| s.connected).collect();
    format!("{:?}{connected:?}{}{}", i.status, i.spectators, i.games)
}

/// Beats every [`BEAT_EVERY`] until `shutdown`: registers the node, publishes its sessions
/// (those that changed, and a renewal of all), and prunes sessions lost for an hour.
pub async fn beat(
    store: Arc<dyn Store>,
    node: NodeId,
    kind: NodeKind,
    sessions: Option<Arc<Sessions>>,
    jobs: Arc<Jobs>,
    session_lease: Duration,
    shutdown: CancellationToken,
) {
    let mut published: HashMap<String, String> = HashMap::new();
    let mut tick = tokio::time::interval(BEAT_EVERY);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut beats = 0u64;
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = tick.tick() => {}
        }
        let infos = sessions.as_ref().map(|s| s.list()).unwrap_or_default();
        let beat = NodeBeat {
            name: node.name.clone(),
            kind: kind.as_str().to_owned(),
            url: (kind == NodeKind::Node).then(|| node.public_url.clone()),
            incarnation: node.incarnation.clone(),
            sessions: infos.len() as u64,
            running_trials: jobs.running() as u64,
            draining: sessions.as_ref().is_some_and(|s| s.is_draining()),
        };
        let t0 = std::time::Instant::now();
        if let Err(e) = store.heartbeat(&beat).await {
            tracing::warn!(error = %e, "heartbeat failed");
        }
        metrics::histogram!("territory_store_seconds", "op" => "heartbeat")
            .record(t0.elapsed().as_secs_f64());
        if let Some(s) = &sessions {
            let one = &s.publishing;
            publish(&*store, &node, &infos, &mut published, session_lease, one).await;
        }
        beats += 1;
        if beats.is_multiple_of(60)
            && let Err(e) = store.prune_sessions(Duration::from_secs(3600)).await
        {
            tracing::warn!(error = %e, "pruning lost sessions failed");
        }
    }
    // A node that stops cleanly takes its sessions with it: they end, they are not lost.
    if sessions.is_some() {
        let _ = store
            .publish_sessions(&node.name, &[], &[], Duration::ZERO)
            .await;
    }
}

async fn publish(
    store: &dyn Store,
    node: &NodeId,
    infos: &[SessionInfo],
    published: &mut HashMap<String, String>,
    lease: Duration,
    one: &tokio::sync::Mutex<()>,
) {
    let changed: Vec<SessionRow> = infos
        .iter()
        .filter(|i| published.get(&i.id) != Some(&published_key(i)))
        .map(|i| SessionRow {
            info: i.clone(),
            url: node.public_url.clone(),
        })
        .collect();
    let live: Vec<String> = infos.iter().map(|i| i.id.clone()).collect();
    let t0 = std::time::Instant::now();
    let published_now = {
        let _one = one.lock().await;
        store
            .publish_sessions(&node.name, &changed, &live, lease)
            .await
    };
    match published_now {
        Ok(()) => {
            published.retain(|id, _| live.contains(id));
            for r in &changed {
                published.insert(r.info.id.clone(), published_key(&r.info));
            }
        }
        Err(e) => tracing::warn!(error = %e, "publishing sessions failed"),
    }
    metrics::histogram!("territory_store_seconds", "op" => "publish_sessions")
        .record(t0.elapsed().as_secs_f64());
}

/// A session another node published, as this node reports it: `lost` once its lease expired.
pub fn remote_view(row: SessionRow, lost: bool) -> SessionInfo {
    let mut info = row.info;
    if lost {
        info.status = SessionStatus::Lost;
    }
    info.ws_url = ws_url(&row.url, &info.id);
    info
}

/// Every registered node, as `GET /api/nodes` reports it: alive while its heartbeat is younger
/// than `alive_within`.
pub async fn nodes(
    store: &dyn Store,
    alive_within: Duration,
) -> crate::storage::Result<Vec<NodeInfo>> {
    store
        .nodes()
        .await?
        .into_iter()
        .map(|n| {
            let kind = n.beat.kind.parse().map_err(|_| StorageError::Unknown {
                column: "nodes.kind",
                value: n.beat.kind.clone(),
            })?;
            Ok(NodeInfo {
                name: n.beat.name,
                kind,
                url: n.beat.url,
                sessions: n.beat.sessions,
                running_trials: n.beat.running_trials,
                last_heartbeat_ms: n.heartbeat_ms,
                started_ms: n.started_ms,
                alive: n.age_ms < alive_within.as_millis() as i64,
                draining: n.beat.draining,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ws_urls_follow_the_public_url_and_its_prefix() {
        assert_eq!(
            ws_url("http://127.0.0.1:8080", "s-1.a"),
            "ws://127.0.0.1:8080/api/sessions/s-1.a/ws"
        );
        assert_eq!(
            ws_url("https://example.org/n/node2/", "s-2.node2"),
            "wss://example.org/n/node2/api/sessions/s-2.node2/ws"
        );
    }

    #[test]
    fn node_names_are_path_segments() {
        assert!(check_node_name("territory-node-0").is_ok());
        assert!(check_node_name("a_b").is_ok());
        for bad in ["", "a/b", "a.b", "ü", &"x".repeat(64)] {
            assert!(check_node_name(bad).is_err(), "{bad}");
        }
    }
}
