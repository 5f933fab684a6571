//! Sharded ticking: a few loops (one per core) tick every session they hold from one timer,
//! instead of one timer and one task per session. A session's actor is placed on a shard when
//! it is created and stays there; each shard tick, the shard takes each of its actors' pending
//! commands and answers (the optimal payoff, the storage writer's commit), then ticks it.
//! Commands wait at most one tick (10 ms); the game's 100 Hz and lifecycle are the actor's own,
//! as before.
//!
//! Sessions faster than real time with machines only tick apart, on the machine shard: one
//! thread of its own at the lowest scheduling priority, so that the shards of games with a
//! person in them (and the HTTP workers) take the cores first. Its sessions share a budget of
//! player-steps a second, in all and per address ([`paces`]): past it each is slowed in
//! proportion, never allowed to slow the others.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use super::actor::Actor;

/// The shards of a node.
pub(super) struct Shards {
    senders: Vec<mpsc::UnboundedSender<Actor>>,
    machine: mpsc::UnboundedSender<Actor>,
    next: AtomicUsize,
}

/// Player-steps a second the machine shard's sessions may take: in all, and per address; and
/// the priority its thread runs at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct MachineBudget {
    pub per_second: u64,
    pub per_address: u64,
    pub nice: i32,
}

impl Shards {
    /// Starts `n` shard loops ticking every `tick`; they end with `shutdown`.
    pub(super) fn start(
        n: usize,
        tick: Duration,
        budget: MachineBudget,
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
                tracker.spawn(tokio::task::unconstrained(run(
                    rx,
                    tick,
                    None,
                    shutdown.clone(),
                )));
                tx
            })
            .collect();
        let (machine, rx) = mpsc::unbounded_channel();
        let stop = shutdown.clone();
        let spawned = std::thread::Builder::new()
            .name("territory-machines".into())
            .spawn(move || {
                super::priority::lower(budget.nice);
                match tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                {
                    Ok(rt) => rt.block_on(run(rx, tick, Some(budget), stop)),
                    Err(e) => tracing::error!(error = %e, "the machine shard could not start"),
                }
            });
        if let Err(e) = spawned {
            tracing::error!(error = %e, "the machine shard's thread could not start");
        }
        Self {
            senders,
            machine,
            next: AtomicUsize::new(0),
        }
    }

    /// Hands a new session's actor to a shard: a session faster than real time with machines
    /// only to the machine shard, any other to the live shards in turn (they are alike in
    /// cost).
    pub(super) fn place(&self, actor: Actor) {
        let sender = if actor.handle.is_fast_machine() {
            &self.machine
        } else {
            let k = self.next.fetch_add(1, Ordering::Relaxed) % self.senders.len();
            &self.senders[k]
        };
        if let Err(mpsc::error::SendError(mut actor)) = sender.send(actor) {
            // The shard ended (the server is stopping): the session ends with it.
            actor.stop();
        }
    }
}

/// The share of its speed each session of the machine shard may run at this tick: with
/// `demand[i] = (player-steps a tick, address)`, the budget a tick (`per_second` over `ticks`
/// a second) shared in proportion in all, and again among each address's sessions; a session
/// gets the smaller share. Pure: the shard feeds it every tick.
pub(super) fn paces(
    demand: &[(f64, std::net::IpAddr)],
    budget: MachineBudget,
    ticks_per_second: f64,
) -> Vec<f64> {
    let share = |asked: f64, per_second: u64| {
        let allowed = per_second as f64 / ticks_per_second;
        if asked <= allowed {
            1.0
        } else {
            allowed / asked
        }
    };
    let total: f64 = demand.iter().map(|(d, _)| d).sum();
    let all = share(total, budget.per_second);
    let mut by_address: std::collections::HashMap<std::net::IpAddr, f64> = Default::default();
    for (d, a) in demand {
        *by_address.entry(*a).or_default() += d;
    }
    demand
        .iter()
        .map(|(_, a)| all.min(share(by_address[a], budget.per_address)))
        .collect()
}

/// One shard: its actors, one timer; with a budget, the machine shard.
async fn run(
    mut rx: mpsc::UnboundedReceiver<Actor>,
    tick: Duration,
    budget: Option<MachineBudget>,
    shutdown: CancellationToken,
) {
    let ticks_per_second = 1.0 / tick.as_secs_f64().max(1e-6);
    let mut demand: Vec<(f64, std::net::IpAddr)> = Vec::new();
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
                if let Some(budget) = budget {
                    demand.clear();
                    demand.extend(actors.iter().map(|a| (a.demand(), a.handle.address)));
                    for (a, pace) in actors.iter_mut().zip(paces(&demand, budget, ticks_per_second)) {
                        a.set_pace(pace);
                    }
                }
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
        a.close();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ip(k: u8) -> std::net::IpAddr {
        std::net::IpAddr::from([127, 0, 0, k])
    }

    #[test]
    fn sessions_within_the_budget_run_at_their_speed() {
        let budget = MachineBudget {
            per_second: 400_000,
            per_address: 200_000,
            nice: 19,
        };
        // Two sessions of 3 players at speed 100: 600 player-steps a tick, 60,000 a second.
        let p = paces(&[(300.0, ip(1)), (300.0, ip(2))], budget, 100.0);
        assert_eq!(p, [1.0, 1.0]);
    }

    #[test]
    fn an_address_over_its_budget_is_slowed_and_no_one_else() {
        let budget = MachineBudget {
            per_second: 400_000,
            per_address: 200_000,
            nice: 19,
        };
        // The probe: 20 sessions of 16 players at speed 100 from one address (1600 player-steps
        // a tick each, 3.2 million a second), beside one small session of another address.
        let mut demand = vec![(1600.0, ip(1)); 20];
        demand.push((300.0, ip(2)));
        let p = paces(&demand, budget, 100.0);
        // The heavy address gets its 2,000 player-steps a tick in all, in equal shares.
        let heavy: f64 = demand[..20].iter().zip(&p).map(|((d, _), s)| d * s).sum();
        assert!((heavy - 2000.0).abs() < 1e-6, "{heavy}");
        assert!(p[..20].iter().all(|&s| (s - p[0]).abs() < 1e-12));
        // The other address is within both budgets: (32,000 + 300) a tick is over the total
        // of 4,000, so it shares the total's slowing, not the heavy address's.
        let total: f64 = demand.iter().zip(&p).map(|((d, _), s)| d * s).sum();
        assert!(total <= 4000.0 + 1e-6, "{total}");
        assert!(p[20] > p[0], "{} vs {}", p[20], p[0]);
    }

    #[test]
    fn sessions_that_ask_for_nothing_cost_nothing() {
        let budget = MachineBudget {
            per_second: 1,
            per_address: 1,
            nice: 19,
        };
        assert_eq!(paces(&[(0.0, ip(1))], budget, 100.0), [1.0]);
        assert!(paces(&[], budget, 100.0).is_empty());
    }
}
