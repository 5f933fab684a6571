//! Sharded ticking: a few loops (one per core) tick every session they hold from one timer,
//! instead of one timer and one task per session. A session's actor is placed on a shard when
//! it is created and stays there; each shard tick, the shard takes each of its actors' pending
//! commands and answers (the optimal payoff, the storage writer's commit), then ticks it.
//! Commands wait at most one tick (10 ms); the game's 100 Hz and lifecycle are the actor's own,
//! as before.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use super::actor::Actor;

/// The shards of a node.
pub(super) struct Shards {
    senders: Vec<mpsc::UnboundedSender<Actor>>,
    next: AtomicUsize,
}

impl Shards {
    /// Starts `n` shard loops ticking every `tick`; they end with `shutdown`.
    pub(super) fn start(
        n: usize,
        tick: Duration,
        shutdown: CancellationToken,
        tracker: &TaskTracker,
    ) -> Self {
        let senders = (0..n.max(1))
            .map(|_| {
                let (tx, rx) = mpsc::unbounded_channel();
                // Outside tokio's cooperative budget: a shard writes to hundreds of sockets in
                // one poll, and past the budget (128 operations) every write would report
                // "not ready" and go to the connection's writer task. The shard still waits on
                // its timer every tick.
                tracker.spawn(tokio::task::unconstrained(run(rx, tick, shutdown.clone())));
                tx
            })
            .collect();
        Self {
            senders,
            next: AtomicUsize::new(0),
        }
    }

    /// Hands a new session's actor to a shard (in turn: sessions are alike in cost).
    pub(super) fn place(&self, actor: Actor) {
        let k = self.next.fetch_add(1, Ordering::Relaxed) % self.senders.len();
        if let Err(mpsc::error::SendError(mut actor)) = self.senders[k].send(actor) {
            // The shard ended (the server is stopping): the session ends with it.
            actor.stop();
        }
    }
}

/// One shard: its actors, one timer.
async fn run(mut rx: mpsc::UnboundedReceiver<Actor>, tick: Duration, shutdown: CancellationToken) {
    let mut actors: Vec<Actor> = Vec::new();
    // Burst: a tick that comes late is made up at once, so game time keeps pace with real
    // time; after a stall of more than a second the sessions resume instead of racing.
    let mut interval = tokio::time::interval(tick);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let ticks = metrics::counter!("territory_ticks_total");
    let late_ticks = metrics::counter!("territory_ticks_late_total");
    let skipped = metrics::counter!("territory_ticks_skipped_total");
    loop {
        tokio::select! {
            biased;
            _ = shutdown.cancelled() => break,
            a = rx.recv() => match a {
                Some(mut a) => {
                    a.start();
                    actors.push(a);
                }
                None => break,
            },
            due = interval.tick() => {
                let late = due.elapsed();
                if late > tick * 100 {
                    skipped.increment((late.as_nanos() / tick.as_nanos().max(1)) as u64 * actors.len() as u64);
                    interval.reset();
                } else if late > tick {
                    late_ticks.increment(actors.len() as u64);
                }
                ticks.increment(actors.len() as u64);
                actors.retain_mut(|a| {
                    let alive = a.poll_tick();
                    if !alive {
                        a.stop();
                    }
                    alive
                });
                // Making up missed ticks: let the subscribers' writers run between them, or a
                // burst would outrun the feeds' capacity and they would skip states.
                if late > tick {
                    tokio::task::yield_now().await;
                }
            }
        }
    }
    for a in &mut actors {
        a.stop();
    }
}
