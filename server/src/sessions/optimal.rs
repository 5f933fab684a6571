//! The optimal payoff of a session's game (every slot Apollonius from the test starts), which
//! `ended` reports beside the payoff played. It is computed off the request path and off the
//! async workers: on the blocking pool, a few at a time, cancelled when its session ends first,
//! and cached per scenario (a session always starts from its scenario's test starts), so the
//! lobby's scenarios cost one episode per server lifetime. The sessions faster than real time
//! with machines only have theirs computed on a thread of their own at the lowest priority
//! ([`Lane::Machines`]), one at a time, so that they never take a core from a game with a
//! person in it.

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

/// The cache, the workers' permits, and the machine lane's queue.
pub struct OptimalPayoffs {
    cache: Mutex<(HashMap<String, f64>, VecDeque<String>)>,
    permits: Arc<Semaphore>,
    machines: Mutex<Option<std::sync::mpsc::Sender<Queued>>>,
    /// The machine lane's priority (nice).
    nice: i32,
}

/// Where an episode is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lane {
    /// The blocking pool, a few at a time: sessions that play in real time.
    Live,
    /// One thread at the lowest priority: sessions faster than real time, machines only.
    Machines,
}

/// An episode waiting for the machine lane.
struct Queued {
    scenario: Scenario,
    key: String,
    cancel: CancellationToken,
    stop: Arc<AtomicBool>,
    tx: oneshot::Sender<f64>,
}

impl OptimalPayoffs {
    /// At most `workers` episodes are computed at once on the blocking pool; the machine lane
    /// runs at `nice`.
    pub fn new(workers: usize, nice: i32) -> Arc<Self> {
        Arc::new(Self {
            cache: Mutex::new((HashMap::new(), VecDeque::new())),
            permits: Arc::new(Semaphore::new(workers.max(1))),
            machines: Mutex::new(None),
            nice,
        })
    }

    /// Queues an episode on the machine lane, starting its thread on first use (again if it
    /// ended).
    fn queue_machine(self: &Arc<Self>, q: Queued) {
        let mut lane = self.machines.lock().unwrap_or_else(|e| e.into_inner());
        let q = match lane.as_ref() {
            Some(tx) => match tx.send(q) {
                Ok(()) => return,
                Err(std::sync::mpsc::SendError(q)) => q,
            },
            None => q,
        };
        let (tx, rx) = std::sync::mpsc::channel::<Queued>();
        let me = Arc::downgrade(self);
        let nice = self.nice;
        let started = std::thread::Builder::new()
            .name("territory-optimal".into())
            .spawn(move || {
                super::priority::lower(nice);
                while let Ok(q) = rx.recv() {
                    if q.cancel.is_cancelled() {
                        continue;
                    }
                    let Some(me) = me.upgrade() else { return };
                    if let Some(v) = me.cached(&q.key) {
                        let _ = q.tx.send(v);
                        continue;
                    }
                    let game = Game::new(q.scenario);
                    let payoff = optimal_episode_cancellable(
                        &game,
                        &test_starts(game.scenario()),
                        None,
                        &q.stop,
                    )
                    .ok()
                    .map(|s| s.payoff);
                    if let Some(v) = payoff {
                        me.remember(q.key, v);
                        let _ = q.tx.send(v);
                    }
                }
            });
        match started {
            Ok(_) => {
                let _ = tx.send(q);
                *lane = Some(tx);
            }
            Err(e) => {
                tracing::error!(error = %e, "the optimal payoffs' machine lane could not start")
            }
        }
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
        lane: Lane,
        cancel: CancellationToken,
        tracker: &TaskTracker,
    ) -> oneshot::Receiver<f64> {
        let (tx, rx) = oneshot::channel();
        let key = Self::key(scenario);
        if let Some(v) = self.cached(&key) {
            let _ = tx.send(v);
            return rx;
        }
        if lane == Lane::Machines {
            let stop = Arc::new(AtomicBool::new(false));
            let flag = stop.clone();
            let watch = cancel.clone();
            // The episode stops within a thousand steps of its session's end.
            tracker.spawn(async move {
                watch.cancelled().await;
                flag.store(true, Ordering::Relaxed);
            });
            self.queue_machine(Queued {
                scenario: scenario.clone(),
                key,
                cancel,
                stop,
                tx,
            });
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

    /// `s` with players that hardly move and no capture: an episode of 10^5 steps.
    fn endless(s: &Scenario) -> Scenario {
        let mut long = s.spec().clone();
        long.time_limit = 1000.0;
        long.capture_radius = 0.0;
        for p in &mut long.players {
            p.speed = 1e-3;
        }
        Scenario::new(long).unwrap()
    }

    #[tokio::test]
    async fn computed_once_then_cached_and_cancellable() {
        let o = OptimalPayoffs::new(1, 19);
        let tracker = TaskTracker::new();
        let s = Scenario::new(builtin("paper-two-guards").unwrap()).unwrap();
        let v = o
            .compute(&s, Lane::Live, CancellationToken::new(), &tracker)
            .await
            .unwrap();
        assert!((v - 5.17).abs() < 0.05, "{v}");
        // Cached: answered at once, even with a cancelled token.
        let cancelled = CancellationToken::new();
        cancelled.cancel();
        assert_eq!(
            o.compute(&s, Lane::Live, cancelled.clone(), &tracker)
                .await
                .unwrap(),
            v
        );
        // Not cached and cancelled: nothing arrives, and the worker is free again.
        let long = endless(&s);
        for lane in [Lane::Live, Lane::Machines] {
            assert!(
                o.compute(&long, lane, cancelled.clone(), &tracker)
                    .await
                    .is_err()
            );
        }
        let other = Scenario::new(builtin("paper-one-guard").unwrap()).unwrap();
        assert!(
            o.compute(&other, Lane::Live, CancellationToken::new(), &tracker)
                .await
                .is_ok()
        );
    }

    #[tokio::test]
    async fn the_machine_lane_computes_the_same_payoff_and_stops_when_cancelled() {
        let o = OptimalPayoffs::new(1, 19);
        let tracker = TaskTracker::new();
        let s = Scenario::new(builtin("paper-two-guards").unwrap()).unwrap();
        let v = o
            .compute(&s, Lane::Machines, CancellationToken::new(), &tracker)
            .await
            .unwrap();
        assert!((v - 5.17).abs() < 0.05, "{v}");
        // A long episode cancelled while it runs gives nothing, and the lane goes on.
        let long = endless(&s);
        let cancel = CancellationToken::new();
        let rx = o.compute(&long, Lane::Machines, cancel.clone(), &tracker);
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        cancel.cancel();
        assert!(rx.await.is_err());
        let other = Scenario::new(builtin("paper-one-guard").unwrap()).unwrap();
        assert!(
            o.compute(&other, Lane::Machines, CancellationToken::new(), &tracker)
                .await
                .is_ok()
        );
    }
}
