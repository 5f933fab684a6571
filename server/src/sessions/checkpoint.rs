//! Checkpoints and hand-offs of live sessions: each actor takes its snapshot on its shard (every
//! `--checkpoint-secs`, when something changed) and hands it here; one task writes them to the
//! store, in batches, serialized off the shards. A checkpoint carries the recording's frames
//! since the last one, so its cost per second is the game's new state, not the game so far; a
//! frozen FACL slot is its stored policy's id, not its weights. A write the store fences (another
//! node adopted the session) ends the session here: it lives on where it was adopted.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use proto::snapshot::SessionSnapshot;
use tokio::sync::{mpsc, oneshot};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use super::SessionHandle;
use crate::storage::{CheckpointRow, Store};

/// One actor's snapshot on its way to the store.
pub(super) struct Taken {
    pub(super) handle: Arc<SessionHandle>,
    pub(super) snapshot: Box<SessionSnapshot>,
    /// The recording's frames in `snapshot` start at this frame (0: they replace the stored).
    pub(super) first: u64,
    /// A hand-off: answered once written (whether the store took it).
    pub(super) handed: Option<oneshot::Sender<bool>>,
}

/// The checkpoints' queue, shared by the actors.
#[derive(Clone)]
pub(super) struct Sink {
    tx: mpsc::Sender<Taken>,
    store: Arc<dyn Store>,
    tracker: TaskTracker,
    stats: Arc<Stats>,
}

/// What checkpointing cost so far (for `/health`, `territory-load` and the metrics).
#[derive(Debug, Default)]
pub struct Stats {
    written: AtomicU64,
    bytes: AtomicU64,
    skipped: AtomicU64,
    fenced: AtomicU64,
    /// Microseconds spent serializing them.
    encode_us: AtomicU64,
}

impl Stats {
    pub fn totals(&self) -> proto::api::CheckpointTotals {
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        proto::api::CheckpointTotals {
            written: get(&self.written),
            bytes: get(&self.bytes),
            skipped: get(&self.skipped),
            fenced: get(&self.fenced),
            encode_us: get(&self.encode_us),
        }
    }
}

/// Checkpoints waiting at most; past it an actor skips one (and sends its frames whole next).
const QUEUE: usize = 4096;
/// Checkpoints written in one call to the store, at most.
const BATCH: usize = 256;

impl Sink {
    pub(super) fn start(
        store: Arc<dyn Store>,
        remove: Arc<dyn Fn(&str) + Send + Sync>,
        shutdown: CancellationToken,
        tracker: &TaskTracker,
    ) -> Self {
        let (tx, rx) = mpsc::channel(QUEUE);
        let stats = Arc::new(Stats::default());
        tracker.spawn(run(store.clone(), rx, remove, stats.clone(), shutdown));
        Self {
            tx,
            store,
            tracker: tracker.clone(),
            stats,
        }
    }

    /// Queues a checkpoint without waiting; false when the queue is full (the actor sends its
    /// frames whole next time).
    pub(super) fn offer(&self, t: Taken) -> bool {
        match self.tx.try_send(t) {
            Ok(()) => true,
            Err(mpsc::error::TrySendError::Full(t) | mpsc::error::TrySendError::Closed(t)) => {
                self.stats.skipped.fetch_add(1, Ordering::Relaxed);
                t.handle.resend.store(true, Ordering::Relaxed);
                false
            }
        }
    }

    /// Queues a hand-off, waiting for room.
    pub(super) async fn hand_off(&self, t: Taken) -> bool {
        self.tx.send(t).await.is_ok()
    }

    /// The session ended here: its checkpoint goes (unless another node holds it now).
    pub(super) fn ended(&self, h: &SessionHandle) {
        let (store, id, node) = (self.store.clone(), h.id.clone(), h.node.clone());
        let epoch = h.epoch;
        self.tracker.spawn(async move {
            if let Err(e) = store.drop_checkpoint(&id, &node, epoch).await {
                tracing::warn!(session = %id, error = %e, "dropping a checkpoint failed");
            }
        });
    }

    pub(super) fn stats(&self) -> &Stats {
        &self.stats
    }
}

async fn run(
    store: Arc<dyn Store>,
    mut rx: mpsc::Receiver<Taken>,
    remove: Arc<dyn Fn(&str) + Send + Sync>,
    stats: Arc<Stats>,
    shutdown: CancellationToken,
) {
    let mut batch: Vec<Taken> = Vec::with_capacity(BATCH);
    loop {
        let n = tokio::select! {
            _ = shutdown.cancelled() => break,
            n = rx.recv_many(&mut batch, BATCH) => n,
        };
        if n == 0 {
            break;
        }
        let t0 = std::time::Instant::now();
        let rows: Vec<CheckpointRow> = batch.iter_mut().map(row).collect();
        stats
            .encode_us
            .fetch_add(t0.elapsed().as_micros() as u64, Ordering::Relaxed);
        let bytes: usize = rows.iter().map(|r| r.body.len() + r.frames.len()).sum();
        let t1 = std::time::Instant::now();
        let held = store.put_checkpoints(&rows).await;
        metrics::histogram!("territory_store_seconds", "op" => "checkpoints")
            .record(t1.elapsed().as_secs_f64());
        match held {
            Ok(held) => {
                stats
                    .written
                    .fetch_add(rows.len() as u64, Ordering::Relaxed);
                stats.bytes.fetch_add(bytes as u64, Ordering::Relaxed);
                for (t, held) in batch.drain(..).zip(held) {
                    settle(t, held, &*remove, &stats);
                }
            }
            Err(e) => {
                tracing::warn!(error = %e, checkpoints = rows.len(), "writing checkpoints failed");
                for t in batch.drain(..) {
                    t.handle.resend.store(true, Ordering::Relaxed);
                    if let Some(reply) = t.handed {
                        let _ = reply.send(false);
                    }
                }
            }
        }
    }
}

/// After the store answered for `t`: a hand-off is told; a fenced session ends here.
fn settle(t: Taken, held: bool, remove: &(dyn Fn(&str) + Send + Sync), stats: &Stats) {
    if let Some(reply) = t.handed {
        let _ = reply.send(held);
    } else if !held {
        stats.fenced.fetch_add(1, Ordering::Relaxed);
        tracing::warn!(session = %t.handle.id, "another node adopted this session; it ends here");
        t.handle.fenced.store(true, Ordering::SeqCst);
        // Its players reconnect and are sent where it went on.
        let _ = t.handle.moved.set(t.handle.ws_url.clone());
        remove(&t.handle.id);
    }
}

/// The store's row of a snapshot: its JSON without the recording's frames, which go as bytes.
fn row(t: &mut Taken) -> CheckpointRow {
    let rows = std::mem::take(&mut t.snapshot.recording.rows);
    let body = serde_json::to_string(&*t.snapshot).unwrap_or_default();
    let mut frames = Vec::with_capacity(rows.len() * 16);
    for r in &rows {
        for v in r {
            frames.extend_from_slice(&v.to_le_bytes());
        }
    }
    CheckpointRow {
        id: t.snapshot.id.clone(),
        node: t.handle.node.clone(),
        epoch: t.handle.epoch,
        tick: t.snapshot.game.step,
        handed: t.handed.is_some(),
        body,
        first: t.first,
        frames,
    }
}

/// The frames of a stored recording, as its rows.
pub(super) fn rows_of(bytes: &[u8]) -> Vec<[f32; 4]> {
    bytes
        .chunks_exact(16)
        .map(|c| {
            let f = |k: usize| f32::from_le_bytes([c[k], c[k + 1], c[k + 2], c[k + 3]]);
            [f(0), f(4), f(8), f(12)]
        })
        .collect()
}

/// When an actor checkpoints: every `every` ticks, when something changed since the last, and
/// which of its frames the store has.
#[derive(Debug)]
pub(super) struct Clock {
    every: u64,
    left: u64,
    /// The recording (its generation) and frames the store holds.
    pub(super) written: (u64, usize),
    last: Option<(usize, u64, proto::api::SessionStatus)>,
}

impl Clock {
    /// Every `every` ticks (0: never).
    pub(super) fn new(every: u64) -> Self {
        Self {
            every,
            left: every,
            written: (u64::MAX, 0),
            last: None,
        }
    }

    /// One tick: whether to checkpoint now, given what the session is at (games, step, status).
    pub(super) fn tick(&mut self, at: (usize, u64, proto::api::SessionStatus)) -> bool {
        if self.every == 0 {
            return false;
        }
        self.left = self.left.saturating_sub(1);
        if self.left > 0 {
            return false;
        }
        self.left = self.every;
        if self.last == Some(at) {
            return false;
        }
        self.last = Some(at);
        true
    }
}

/// Whether the store must be sent the recording whole next time.
pub(super) fn take_resend(flag: &AtomicBool) -> bool {
    flag.swap(false, Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::api::SessionStatus::{Ended, Running};

    #[test]
    fn a_clock_checkpoints_every_so_many_ticks_when_something_changed() {
        let mut c = Clock::new(3);
        let due: Vec<bool> = (0..9u64).map(|k| c.tick((0, k, Running))).collect();
        assert_eq!(
            due,
            [false, false, true, false, false, true, false, false, true]
        );
        // An ended session that does not change is not written again.
        let mut c = Clock::new(1);
        assert!(c.tick((1, 500, Ended)));
        assert!(!c.tick((1, 500, Ended)));
        assert!(c.tick((2, 0, Running)));
        assert!(!Clock::new(0).tick((0, 1, Running)), "0: never");
    }

    #[test]
    fn frames_round_trip_through_their_bytes() {
        let rows = vec![
            [1.5f32, -2.0, 3.25, 1.0],
            [f32::MIN_POSITIVE, 0.0, -0.0, 0.0],
        ];
        let mut bytes = Vec::new();
        for r in &rows {
            for v in r {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        assert_eq!(rows_of(&bytes), rows);
    }
}
