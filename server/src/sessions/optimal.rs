//! The optimal payoff of a session's game (every slot Apollonius from the test starts), which
//! `ended` reports beside the payoff played. It is computed off the request path and off the
//! async workers: on the blocking pool, a few at a time, cancelled when its session ends first,
//! and cached per scenario (a session always starts from its scenario's test starts), so the
//! lobby's scenarios cost one episode per server lifetime.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use tokio::sync::{Semaphore, oneshot};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::game::{Game, Scenario};
use crate::policies::optimal_episode_cancellable;
use crate::train::test_starts;

/// Scenarios whose payoff is remembered, at most (the oldest is forgotten first).
const CACHE: usize = 256;

/// The cache and the workers' permits.
pub struct OptimalPayoffs {
    cache: Mutex<(HashMap<String, f64>, VecDeque<String>)>,
    permits: Arc<Semaphore>,
}

impl OptimalPayoffs {
    /// At most `workers` episodes are computed at once.
    pub fn new(workers: usize) -> Arc<Self> {
        Arc::new(Self {
            cache: Mutex::new((HashMap::new(), VecDeque::new())),
            permits: Arc::new(Semaphore::new(workers.max(1))),
        })
    }

    fn key(scenario: &Scenario) -> String {
        serde_json::to_string(scenario.spec()).unwrap_or_default()
    }

    fn cached(&self, key: &str) -> Option<f64> {
        self.cache
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .0
            .get(key)
            .copied()
    }

    fn remember(&self, key: String, payoff: f64) {
        let mut c = self.cache.lock().unwrap_or_else(|e| e.into_inner());
        if c.0.insert(key.clone(), payoff).is_none() {
            c.1.push_back(key);
            while c.1.len() > CACHE {
                if let Some(old) = c.1.pop_front() {
                    c.0.remove(&old);
                }
            }
        }
    }

    /// The payoff of optimal play in `scenario`: at once from the cache, else once a worker
    /// has computed it. Nothing arrives if `cancel` fires first (the worker stops within
    /// [`crate::policies::CANCEL_CHECK_STEPS`] steps).
    pub fn compute(
        self: &Arc<Self>,
        scenario: &Scenario,
        cancel: CancellationToken,
        tracker: &TaskTracker,
    ) -> oneshot::Receiver<f64> {
        let (tx, rx) = oneshot::channel();
        let key = Self::key(scenario);
        if let Some(v) = self.cached(&key) {
            let _ = tx.send(v);
            return rx;
        }
        let me = self.clone();
        let scenario = scenario.clone();
        tracker.spawn(async move {
            let permit = tokio::select! {
                _ = cancel.cancelled() => return,
                p = me.permits.clone().acquire_owned() => match p {
                    Ok(p) => p,
                    Err(_) => return,
                },
            };
            // Another session may have filled the cache while this one queued.
            if let Some(v) = me.cached(&key) {
                let _ = tx.send(v);
                return;
            }
            let stop = Arc::new(AtomicBool::new(false));
            let flag = stop.clone();
            let work = tokio::task::spawn_blocking(move || {
                // The permit is held until the episode has really stopped.
                let _permit = permit;
                let game = Game::new(scenario);
                optimal_episode_cancellable(&game, &test_starts(game.scenario()), None, &flag)
                    .ok()
                    .map(|s| s.payoff)
            });
            let payoff = tokio::select! {
                _ = cancel.cancelled() => {
                    stop.store(true, Ordering::Relaxed);
                    None
                }
                r = work => r.ok().flatten(),
            };
            if let Some(v) = payoff {
                me.remember(key, v);
                let _ = tx.send(v);
            }
        });
        rx
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::game::builtin;

    #[tokio::test]
    async fn computed_once_then_cached_and_cancellable() {
        let o = OptimalPayoffs::new(1);
        let tracker = TaskTracker::new();
        let s = Scenario::new(builtin("paper-two-guards").unwrap()).unwrap();
        let v = o
            .compute(&s, CancellationToken::new(), &tracker)
            .await
            .unwrap();
        assert!((v - 5.17).abs() < 0.05, "{v}");
        // Cached: answered at once, even with a cancelled token.
        let cancelled = CancellationToken::new();
        cancelled.cancel();
        assert_eq!(o.compute(&s, cancelled.clone(), &tracker).await.unwrap(), v);
        // Not cached and cancelled: nothing arrives, and the worker is free again.
        let mut long = s.spec().clone();
        long.time_limit = 1000.0;
        long.capture_radius = 0.0;
        for p in &mut long.players {
            p.speed = 1e-3;
        }
        let long = Scenario::new(long).unwrap();
        assert!(o.compute(&long, cancelled, &tracker).await.is_err());
        let other = Scenario::new(builtin("paper-one-guard").unwrap()).unwrap();
        assert!(
            o.compute(&other, CancellationToken::new(), &tracker)
                .await
                .is_ok()
        );
    }
}
