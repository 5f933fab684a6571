//! The composition root of the server: storage, jobs, sessions and HTTP wired together, started
//! on a listener, stopped by an injected shutdown future (mini-redis's `server::run`).

use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::http::{AppState, HttpConfig, app};
use crate::ids::now_ms;
use crate::jobs::{JobConfig, Jobs};
use crate::sessions::{SessionConfig, Sessions};
use crate::storage::{Retention, Storage};

/// Everything the server is configured with.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    pub data_dir: PathBuf,
    pub http: HttpConfig,
    pub sessions: SessionConfig,
    pub jobs: JobConfig,
    /// Train the default guard pair on a first start.
    pub bootstrap: bool,
    /// How long shutdown waits for sessions and jobs to finish.
    pub grace: Duration,
    /// Which finished games are kept, and how often the others are deleted.
    pub retention: Retention,
    pub prune_every: Duration,
    /// Free bytes the data directory keeps in reserve: client writes are refused (507) below.
    pub min_free: u64,
}

impl ServerConfig {
    pub fn new(data_dir: PathBuf) -> Self {
        Self {
            data_dir,
            http: HttpConfig::default(),
            sessions: SessionConfig::default(),
            jobs: JobConfig::default(),
            bootstrap: true,
            grace: Duration::from_secs(8),
            retention: Retention {
                keep: 10_000,
                max_age_ms: 30 * 24 * 3600 * 1000,
            },
            prune_every: Duration::from_secs(60),
            min_free: crate::storage::DEFAULT_MIN_FREE,
        }
    }
}

impl ServerConfig {
    /// Every budget, as `/health` reports it.
    pub fn limits(&self) -> proto::api::Limits {
        let (h, s, j) = (&self.http, &self.sessions, &self.jobs);
        proto::api::Limits {
            max_episode_steps: s.budget.max_episode_steps,
            max_players: s.budget.max_players,
            max_job_player_steps: j.max_player_steps,
            max_sessions: s.max_sessions,
            rematches_per_second: s.rematch_rate,
            rematch_burst: s.rematch_burst,
            machine_games_per_minute: s.machine_games_per_minute,
            games_kept: self.retention.keep,
            games_max_age_days: self.retention.max_age_ms as f64 / 86_400_000.0,
            max_policy_players: h.max_policy_players,
            policies_per_hour: h.policies_per_hour,
            min_free_bytes: self.min_free,
            rest_rate: h.rest_rate,
            rest_burst: h.rest_burst,
            max_body_bytes: h.max_body,
            max_policy_body_bytes: h.max_policy_body,
            max_http_connections: h.max_http_connections,
            max_http_connections_per_address: h.max_http_connections_per_address,
            max_ws_connections: h.max_connections,
            max_ws_connections_per_address: h.max_connections_per_address,
            head_timeout_secs: h.head_timeout.as_secs_f64(),
            keepalive_timeout_secs: h.keepalive_timeout.as_secs_f64(),
            request_timeout_secs: h.request_timeout.as_secs_f64(),
            job_queue: j.queue,
        }
    }
}

/// A running server.
pub struct Server {
    pub addr: SocketAddr,
    pub state: AppState,
    shutdown: CancellationToken,
    tracker: TaskTracker,
    serving: tokio::task::JoinHandle<()>,
    grace: Duration,
}

impl Server {
    /// Opens storage, marks jobs that an earlier run left unfinished as interrupted, and serves
    /// on `listener` until [`Server::stop`] (or `shutdown`) fires.
    pub async fn start(
        cfg: ServerConfig,
        listener: TcpListener,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> anyhow::Result<Self> {
        let addr = listener.local_addr()?;
        let (storage, first_start) = open_storage(&cfg).await?;
        let token = CancellationToken::new();
        let tracker = TaskTracker::new();
        let jobs = Jobs::start(storage.clone(), cfg.jobs.clone(), token.clone(), &tracker);
        let writer = crate::storage::StoreWriter::start(
            storage.clone(),
            cfg.sessions.store_queue,
            cfg.sessions.store_delay,
            token.clone(),
            &tracker,
        );
        let sessions = Sessions::new(
            storage.clone(),
            writer,
            cfg.sessions.clone(),
            token.clone(),
            tracker.clone(),
        );
        let state = AppState {
            storage: storage.clone(),
            sessions,
            jobs: jobs.clone(),
            cfg: Arc::new(cfg.http.clone()),
            shutdown: token.clone(),
            connections: Default::default(),
            policy_quota: Arc::new(std::sync::Mutex::new(AppState::policy_quota(&cfg.http))),
            limits: Arc::new(cfg.limits()),
        };
        tracker.spawn(prune_games(
            storage.clone(),
            cfg.retention,
            cfg.prune_every,
            token.clone(),
        ));
        if cfg.bootstrap {
            tracker.spawn(crate::jobs::bootstrap::ensure_default_guards(
                storage.clone(),
                jobs,
                first_start,
                token.clone(),
            ));
        }
        let router = app(state.clone());
        let stop = token.clone();
        tokio::spawn({
            let stop = stop.clone();
            async move {
                shutdown.await;
                stop.cancel();
            }
        });
        // Every accepted socket is counted against the connection caps and gets TCP_NODELAY and
        // deadlines for its request heads.
        let serving = tokio::spawn(crate::http::listener::serve(
            listener,
            router,
            cfg.http.connection_limits(),
            Default::default(),
            stop,
        ));
        Ok(Self {
            addr,
            state,
            shutdown: token,
            tracker,
            serving,
            grace: cfg.grace,
        })
    }

    /// Stops accepting, closes every socket (code 1001), records running jobs as interrupted,
    /// and waits (up to the grace period) for it all.
    pub async fn stop(self) {
        self.shutdown.cancel();
        self.wait().await;
    }

    /// Waits until the server has stopped (after the shutdown future fired).
    pub async fn wait(self) {
        self.shutdown.cancelled().await;
        self.tracker.close();
        let grace = self.grace;
        let _ = tokio::time::timeout(grace, async {
            let _ = self.serving.await;
            self.tracker.wait().await;
        })
        .await;
        // Jobs that could not record themselves in time are marked interrupted at the next start.
    }
}

/// Opens the database, and marks the jobs an earlier run left unfinished as interrupted.
/// Returns the storage and whether this is a first start (nothing ever stored).
async fn open_storage(cfg: &ServerConfig) -> anyhow::Result<(Arc<Storage>, bool)> {
    let data = cfg.data_dir.clone();
    let storage = Arc::new(tokio::task::spawn_blocking(move || Storage::open(&data)).await??);
    storage.set_min_free(cfg.min_free);
    let s = storage.clone();
    let first_start = tokio::task::spawn_blocking(move || -> anyhow::Result<bool> {
        let empty = s.is_empty()?;
        let n = s.interrupt_unfinished(
            "the server stopped while the job was queued or running",
            now_ms(),
        )?;
        if n > 0 {
            tracing::warn!(
                jobs = n,
                "jobs left unfinished by an earlier run are marked interrupted"
            );
        }
        Ok(empty)
    })
    .await??;
    Ok((storage, first_start))
}

/// Deletes the finished games that `rule` no longer keeps, now and every `every`.
async fn prune_games(
    storage: Arc<Storage>,
    rule: Retention,
    every: Duration,
    shutdown: CancellationToken,
) {
    let mut tick = tokio::time::interval(every);
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => return,
            _ = tick.tick() => {}
        }
        let s = storage.clone();
        match tokio::task::spawn_blocking(move || s.prune_games(rule, now_ms())).await {
            Ok(Ok(0)) => {}
            Ok(Ok(n)) => tracing::info!(games = n, "old games deleted (retention)"),
            Ok(Err(e)) => tracing::warn!(error = %e, "deleting old games failed"),
            Err(e) => tracing::warn!(error = %e, "deleting old games failed"),
        }
    }
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
    tracing::info!("shutting down");
}
