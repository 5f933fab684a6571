//! The one storage writer of live sessions: a bounded queue in front of the group commit, so a
//! session's actor hands over a finished game or a policy to save and goes on ticking. Each
//! write answers on its own channel once it is committed; a full queue refuses at once (counted,
//! never waited on).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use proto::PlayerPolicy;
use proto::api::{GameRecord, PolicyInfo};
use tokio::sync::{mpsc, oneshot};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use super::{StorageError, Store};

/// What the writer stores.
enum Write {
    Game(Arc<GameRecord>, oneshot::Sender<Result<(), StorageError>>),
    Policy(
        Box<(PolicyInfo, PlayerPolicy)>,
        oneshot::Sender<Result<(), StorageError>>,
    ),
}

/// The queue was full: the write was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the storage queue is full ({0} writes waiting)")]
pub struct QueueFull(pub usize);

/// The sender side, held by the sessions.
pub struct StoreWriter {
    tx: mpsc::Sender<Write>,
    capacity: usize,
    full: AtomicU64,
    /// The last write that failed: when, and why (for `/health`).
    failed: Arc<LastFailure>,
}

/// The last failed write of the writer.
pub type LastFailure = std::sync::Mutex<Option<(std::time::Instant, String)>>;

/// At most this many writes are handed to one blocking call (games among them share one
/// transaction, [`Store::put_games`]).
const BATCH: usize = 64;

impl StoreWriter {
    /// Starts the writer task. `delay` slows every write, to let tests see that nothing waits
    /// on storage; `None` in service.
    pub fn start(
        storage: Arc<dyn Store>,
        capacity: usize,
        delay: Option<Duration>,
        shutdown: CancellationToken,
        tracker: &TaskTracker,
    ) -> Arc<Self> {
        let (tx, rx) = mpsc::channel(capacity.max(1));
        let failed = Arc::new(LastFailure::default());
        tracker.spawn(run(storage, rx, delay, shutdown, failed.clone()));
        Arc::new(Self {
            tx,
            capacity: capacity.max(1),
            full: AtomicU64::new(0),
            failed,
        })
    }

    fn submit(&self, w: Write) -> Result<(), QueueFull> {
        self.tx.try_send(w).map_err(|_| {
            self.full.fetch_add(1, Ordering::Relaxed);
            QueueFull(self.capacity)
        })
    }

    /// Queues a finished game; the receiver answers once it is committed.
    pub fn game(
        &self,
        record: GameRecord,
    ) -> Result<oneshot::Receiver<Result<(), StorageError>>, QueueFull> {
        let (tx, rx) = oneshot::channel();
        self.submit(Write::Game(Arc::new(record), tx))?;
        Ok(rx)
    }

    /// Queues a policy; the receiver answers once it is committed.
    pub fn policy(
        &self,
        info: PolicyInfo,
        body: PlayerPolicy,
    ) -> Result<oneshot::Receiver<Result<(), StorageError>>, QueueFull> {
        let (tx, rx) = oneshot::channel();
        self.submit(Write::Policy(Box::new((info, body)), tx))?;
        Ok(rx)
    }

    /// Writes refused because the queue was full, since the start.
    pub fn refused(&self) -> u64 {
        self.full.load(Ordering::Relaxed)
    }

    /// Writes waiting now.
    pub fn waiting(&self) -> usize {
        self.capacity - self.tx.capacity()
    }

    /// Why the last write failed, when it failed within `within` of `now`.
    pub fn recent_failure(&self, now: std::time::Instant, within: Duration) -> Option<String> {
        let f = self.failed.lock().unwrap_or_else(|e| e.into_inner());
        f.as_ref()
            .filter(|(at, _)| now.saturating_duration_since(*at) < within)
            .map(|(_, why)| why.clone())
    }
}

fn note_failure(failed: &LastFailure, outcome: &Result<(), StorageError>) {
    if let Err(e) = outcome {
        *failed.lock().unwrap_or_else(|e| e.into_inner()) =
            Some((std::time::Instant::now(), e.to_string()));
    }
}

async fn run(
    storage: Arc<dyn Store>,
    mut rx: mpsc::Receiver<Write>,
    delay: Option<Duration>,
    shutdown: CancellationToken,
    failed: Arc<LastFailure>,
) {
    let mut batch = Vec::with_capacity(BATCH);
    loop {
        // On shutdown, what is already queued is still written: it was reported as ending.
        let n = tokio::select! {
            n = rx.recv_many(&mut batch, BATCH) => n,
            _ = shutdown.cancelled() => {
                rx.close();
                rx.recv_many(&mut batch, usize::MAX).await
            }
        };
        if n == 0 {
            return;
        }
        if let Some(d) = delay {
            tokio::time::sleep(d).await;
        }
        // Every game of the batch in one transaction: one commit for all of them.
        let (mut games, mut replies) = (Vec::new(), Vec::new());
        for w in std::mem::take(&mut batch) {
            match w {
                Write::Game(record, reply) => {
                    games.push(record);
                    replies.push(reply);
                }
                Write::Policy(item, reply) => {
                    let outcome = storage.put_policies(std::slice::from_ref(&*item)).await;
                    note_failure(&failed, &outcome);
                    let _ = reply.send(outcome);
                }
            }
        }
        if !games.is_empty() {
            for (reply, outcome) in replies.into_iter().zip(storage.put_games(games).await) {
                note_failure(&failed, &outcome);
                let _ = reply.send(outcome);
            }
        }
        if shutdown.is_cancelled() && rx.is_closed() && rx.is_empty() {
            return;
        }
    }
}
