//! The composition root of the server: storage, jobs, sessions and HTTP wired together, started
//! on a listener, stopped by an injected shutdown future (mini-redis's `server::run`).

use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use proto::api::NodeKind;
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::http::{AppState, HttpConfig, app};
use crate::jobs::{JobConfig, Jobs};
use crate::node::NodeId;
use crate::sessions::{SessionConfig, Sessions};
use crate::storage::{Retention, Store};

/// Everything the server is configured with.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    pub data_dir: PathBuf,
    /// `postgres://...`: the shared store of a cluster; `None`: SQLite under `data_dir`.
    pub database: Option<String>,
    /// This node's name (default: the host name and a random suffix).
    pub node: Option<String>,
    /// The base URL clients reach this node at (default: `http://` and the bound address).
    pub public_url: Option<String>,
    /// How long a session stays listed after its owner's last renewal, before it is `lost`.
    pub session_lease: Duration,
    pub http: HttpConfig,
    pub sessions: SessionConfig,
    pub jobs: JobConfig,
    /// Keep default guards: the shipped ladder, or (with `train_default_guards`, or for a
    /// binary without a ladder) a pair trained on a first start.
    pub bootstrap: bool,
    pub train_default_guards: bool,
    /// How long shutdown waits for sessions and jobs to finish.
    pub grace: Duration,
    /// Which finished games are kept, and how often the others are deleted.
    pub retention: Retention,
    /// Bytes the stored policies may take before the oldest unused uploads and saved slots
    /// are deleted (at each `prune_every`).
    pub policies_max_bytes: u64,
    pub prune_every: Duration,
    /// Free bytes the data directory keeps in reserve: client writes are refused (507) below.
    pub min_free: u64,
}

impl ServerConfig {
    pub fn new(data_dir: PathBuf) -> Self {
        Self {
            data_dir,
            database: None,
            node: None,
            public_url: None,
            session_lease: Duration::from_secs(5),
            http: HttpConfig::default(),
            sessions: SessionConfig::default(),
            jobs: JobConfig::default(),
            bootstrap: true,
            train_default_guards: false,
            grace: Duration::from_secs(8),
            retention: Retention {
                keep: 10_000,
                max_age_ms: 30 * 24 * 3600 * 1000,
                max_bytes: 1024 * 1024 * 1024,
            },
            policies_max_bytes: 1 << 30,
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
            max_rules: s.budget.max_rules,
            max_sessions_per_address: s.max_sessions_per_address,
            machine_player_steps_per_second: s.machine_steps_per_second,
            machine_player_steps_per_second_per_address: s.machine_steps_per_second_per_address,
            max_event_streams_per_address: h.max_event_streams_per_address,
            games_max_bytes: self.retention.max_bytes,
            policies_max_bytes: self.policies_max_bytes,
            max_recording_points: s.max_recording_points,
            max_label_chars: j.max_label_chars,
            max_overrides: j.max_overrides,
            operator_token: h.admin_token_hash.is_some(),
            job_queue_per_address: j.queue_per_address,
            policy_bytes_per_hour: h.policy_bytes_per_hour,
            session_memory_bytes: s.memory.total,
            session_memory_per_address_bytes: s.memory.per_address,
        }
    }
}

/// A running server.
pub struct Server {
    pub addr: SocketAddr,
    pub state: AppState,
    running: Running,
}

impl Server {
    /// Opens storage, marks jobs that an earlier run left unfinished as interrupted, and serves
    /// on `listener` until [`Server::stop`] (or `shutdown`) fires.
    pub async fn start(
        cfg: ServerConfig,
        listener: TcpListener,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> anyhow::Result<Self> {
        let base = Base::start(&cfg, &listener).await?;
        let (node, storage, token, tracker, jobs) = (
            base.node.clone(),
            base.store.clone(),
            base.token.clone(),
            base.tracker.clone(),
            base.jobs.clone(),
        );
        let writer = crate::storage::StoreWriter::start(
            storage.clone(),
            cfg.sessions.store_queue,
            cfg.sessions.store_delay,
            token.clone(),
            &tracker,
        );
        let sessions = Sessions::new(
            storage.clone(),
            node.clone(),
            writer,
            cfg.sessions.clone(),
            token.clone(),
            tracker.clone(),
        );
        let bootstrap: Arc<tokio::sync::Notify> = Default::default();
        let library = Arc::new(crate::library::Library::new(
            storage.clone(),
            cfg.http.library_limits(),
            cfg.http.admin_token_hash.clone(),
            bootstrap.clone(),
        ));
        let state = AppState {
            storage: storage.clone(),
            sessions: sessions.clone(),
            jobs: jobs.clone(),
            cfg: Arc::new(cfg.http.clone()),
            shutdown: token.clone(),
            connections: Default::default(),
            library,
            limits: Arc::new(cfg.limits()),
            session_lease: cfg.session_lease,
            event_streams: Default::default(),
            bootstrap,
        };
        let shipped = shipped_ladder(&cfg);
        if let Some(ladder) = shipped {
            // Before the first request: a fresh server serves its learned guards at once.
            if let Err(e) = crate::jobs::shipped::install(&*storage, ladder).await {
                tracing::error!(error = %format!("{e:#}"), "the shipped guards could not be installed yet");
            }
        }
        base.node_tasks(&cfg, &sessions, &state, shipped);
        tracing::info!(
            node = node.name,
            url = node.public_url,
            store = storage.engine(),
            "node started"
        );
        let router = app(state.clone());
        // A stop asked for from outside (SIGTERM) drains first: the games in progress may end,
        // the rest are handed over.
        let drain = cfg.sessions.drain;
        let shutdown = async move {
            shutdown.await;
            sessions.drain(drain).await;
        };
        let (addr, _, running) = base.serve(listener, router, &cfg, shutdown);
        Ok(Self {
            addr,
            state,
            running,
        })
    }

    /// Stops accepting, closes every socket (code 1001), hands running trials back to the
    /// queue, and waits (up to the grace period) for it all. Its sessions are not handed over:
    /// their last checkpoints stay, as after a crash.
    pub async fn stop(self) {
        self.running.stop().await;
    }

    /// Drains as on SIGTERM (the games in progress may end within the drain, the rest are
    /// handed over), then stops.
    pub async fn drain_and_stop(self) {
        let drain = self.state.sessions.config().drain;
        self.state.sessions.drain(drain).await;
        self.running.stop().await;
    }

    /// Waits until the server has stopped (after the shutdown future fired).
    pub async fn wait(self) {
        self.running.wait().await;
    }
}

/// How often a node looks for sessions to adopt: a player whose game was handed over waits
/// about half of it, on average, on top of the hand-off itself.
const ADOPT_POLL: Duration = Duration::from_millis(50);

/// What a started node or worker waits on to stop.
struct Running {
    shutdown: CancellationToken,
    tracker: TaskTracker,
    serving: tokio::task::JoinHandle<()>,
    grace: Duration,
}

impl Running {
    async fn stop(self) {
        self.shutdown.cancel();
        self.wait().await;
    }

    /// Waits for the shutdown, then (up to the grace period) for the listener and every task.
    /// Trials that could not hand themselves back in time are claimed again once their lease
    /// runs out.
    async fn wait(self) {
        self.shutdown.cancelled().await;
        self.tracker.close();
        let _ = tokio::time::timeout(self.grace, async {
            let _ = self.serving.await;
            self.tracker.wait().await;
        })
        .await;
    }
}

/// The ladder of default guards this node keeps: the shipped one, unless the operator asked
/// for trained guards (or this build's ladder cannot be read: then it trains, and says why).
fn shipped_ladder(cfg: &ServerConfig) -> Option<&'static crate::jobs::shipped::Shipped> {
    if !cfg.bootstrap || cfg.train_default_guards {
        return None;
    }
    crate::jobs::shipped::shipped()
        .map_err(|e| tracing::error!(error = %format!("{e:#}"), "training default guards instead"))
        .ok()
}

/// What a node and a worker both start with: their name and address, the store (migrated,
/// what an earlier run under this name held freed), and the trial runner.
struct Base {
    addr: SocketAddr,
    node: NodeId,
    store: Arc<dyn Store>,
    first_start: bool,
    token: CancellationToken,
    tracker: TaskTracker,
    jobs: Arc<Jobs>,
}

impl Base {
    async fn start(cfg: &ServerConfig, listener: &TcpListener) -> anyhow::Result<Self> {
        let addr = listener.local_addr()?;
        let node = node_id(cfg, addr)?;
        let (store, first_start) = open_store(cfg, &node.name).await?;
        crate::metrics::install();
        let token = CancellationToken::new();
        let tracker = TaskTracker::new();
        let jobs = Jobs::start(
            store.clone(),
            cfg.jobs.clone(),
            node.name.clone(),
            token.clone(),
            &tracker,
        );
        Ok(Self {
            addr,
            node,
            store,
            first_start,
            token,
            tracker,
            jobs,
        })
    }

    /// Beats in the store as a `kind` (`node` or `worker`), publishing `sessions` when it
    /// hosts them, until the shutdown.
    fn beat(&self, kind: NodeKind, sessions: Option<Arc<Sessions>>, lease: Duration) {
        self.tracker.spawn(crate::cluster::beat(
            self.store.clone(),
            self.node.clone(),
            kind,
            sessions,
            self.jobs.clone(),
            lease,
            self.token.clone(),
        ));
    }

    /// A node's tasks beside its listener: its heartbeat and sessions' publication, the
    /// adoption of orphaned sessions, retention, and (when asked) the default guards' upkeep.
    fn node_tasks(
        &self,
        cfg: &ServerConfig,
        sessions: &Arc<Sessions>,
        state: &AppState,
        shipped: Option<&'static crate::jobs::shipped::Shipped>,
    ) {
        let (storage, token, tracker) = (&self.store, &self.token, &self.tracker);
        self.beat(NodeKind::Node, Some(sessions.clone()), cfg.session_lease);
        // Orphans are looked for every ADOPT_POLL (one indexed read of the store each time).
        tracker.spawn(
            sessions
                .clone()
                .adopt_orphans(cfg.session_lease, ADOPT_POLL),
        );
        tracker.spawn(retention(
            storage.clone(),
            cfg.retention,
            cfg.policies_max_bytes,
            cfg.prune_every,
            token.clone(),
        ));
        if cfg.bootstrap {
            tracker.spawn(crate::jobs::bootstrap::keep_default_guards(
                storage.clone(),
                self.jobs.clone(),
                self.first_start,
                shipped,
                state.bootstrap.clone(),
                token.clone(),
            ));
        }
    }

    /// Serves `router` on `listener` until `shutdown` fires (or the token is cancelled): every
    /// accepted socket is counted against the connection caps and gets TCP_NODELAY and
    /// deadlines for its request heads. Returns the address, the node and what to wait on.
    fn serve(
        self,
        listener: TcpListener,
        router: axum::Router,
        cfg: &ServerConfig,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> (SocketAddr, NodeId, Running) {
        let stop = self.token.clone();
        tokio::spawn(async move {
            shutdown.await;
            stop.cancel();
        });
        let serving = tokio::spawn(crate::http::listener::serve(
            listener,
            router,
            cfg.http.connection_limits(),
            Arc::new(cfg.http.clients.clone()),
            Default::default(),
            self.token.clone(),
        ));
        let running = Running {
            shutdown: self.token,
            tracker: self.tracker,
            serving,
            grace: cfg.grace,
        };
        (self.addr, self.node, running)
    }
}

/// A worker: a trial runner on the shared store, serving `/health` and `/metrics` only.
pub struct Worker {
    pub addr: SocketAddr,
    pub node: String,
    running: Running,
}

impl Worker {
    pub async fn start(
        cfg: ServerConfig,
        listener: TcpListener,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> anyhow::Result<Self> {
        use axum::routing::get;
        let base = Base::start(&cfg, &listener).await?;
        base.beat(NodeKind::Worker, None, cfg.session_lease);
        tracing::info!(
            node = base.node.name,
            store = base.store.engine(),
            threads = cfg.jobs.threads,
            "worker started"
        );
        let router = axum::Router::new()
            .route(
                "/health",
                get(
                    |axum::extract::State(j): axum::extract::State<Arc<Jobs>>| async move {
                        axum::Json(proto::api::WorkerHealth {
                            status: "ok".into(),
                            kind: NodeKind::Worker,
                            node: j.node().to_owned(),
                            running_trials: j.running(),
                        })
                    },
                ),
            )
            .route(
                "/metrics",
                get(
                    |axum::extract::State(j): axum::extract::State<Arc<Jobs>>| async move {
                        let jobs = j.list().await.unwrap_or_default();
                        crate::metrics::gauges(0, 0, &jobs);
                        crate::metrics::render()
                    },
                ),
            )
            .with_state(base.jobs.clone());
        let (addr, node, running) = base.serve(listener, router, &cfg, shutdown);
        Ok(Self {
            addr,
            node: node.name,
            running,
        })
    }

    /// Stops claiming, hands running trials back to the queue, and waits for it.
    pub async fn stop(self) {
        self.running.stop().await;
    }

    pub async fn wait(self) {
        self.running.wait().await;
    }
}

/// This node's name and public URL, from the configuration or the defaults.
fn node_id(cfg: &ServerConfig, addr: SocketAddr) -> anyhow::Result<NodeId> {
    let name = cfg
        .node
        .clone()
        .unwrap_or_else(crate::cluster::default_node_name);
    crate::cluster::check_node_name(&name).map_err(anyhow::Error::msg)?;
    let url = match &cfg.public_url {
        Some(u) => u.clone(),
        None => {
            // A wildcard bind is reached on loopback from this host.
            let ip = if addr.ip().is_unspecified() {
                std::net::IpAddr::from([127, 0, 0, 1])
            } else {
                addr.ip()
            };
            format!("http://{}", SocketAddr::new(ip, addr.port()))
        }
    };
    if !(url.starts_with("http://") || url.starts_with("https://")) {
        anyhow::bail!("--public-url {url:?}: use an http:// or https:// URL");
    }
    Ok(NodeId::new(name, &url))
}

/// Opens the store (migrating it) and frees what an earlier run of this node held: its leases
/// (claimable again at once, and fenced off from that run) and its sessions (lost). Returns the
/// store and whether this is a first start (nothing ever stored).
pub(crate) async fn open_store(
    cfg: &ServerConfig,
    node: &str,
) -> anyhow::Result<(Arc<dyn Store>, bool)> {
    let store = crate::storage::open(cfg.database.as_deref(), &cfg.data_dir, cfg.min_free)
        .await
        .map_err(|e| anyhow::anyhow!("cannot open the store: {e}"))?;
    let empty = store.is_empty().await?;
    let n = store.expire_node(node).await?;
    if n > 0 {
        tracing::warn!(
            items = n,
            node,
            "work an earlier run of this node held is free to claim again"
        );
    }
    Ok((store, empty))
}

/// Deletes the finished games that `rule` no longer keeps, and the policies past
/// `policies_max` bytes ([`prune_policies`]), now and every `every`.
async fn retention(
    storage: Arc<dyn Store>,
    rule: Retention,
    policies_max: u64,
    every: Duration,
    shutdown: CancellationToken,
) {
    let mut tick = tokio::time::interval(every);
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => return,
            _ = tick.tick() => {}
        }
        match storage.prune_games(rule).await {
            Ok(0) => {}
            Ok(n) => tracing::info!(games = n, "old games deleted (retention)"),
            Err(e) => tracing::warn!(error = %e, "deleting old games failed"),
        }
        match prune_policies(&*storage, policies_max).await {
            Ok(0) => {}
            Ok(n) => tracing::info!(policies = n, "old unused policies deleted (retention)"),
            Err(e) => tracing::warn!(error = %e, "deleting old policies failed"),
        }
    }
}

/// While the stored policies take more than `max_bytes`, deletes the oldest uploads and saved
/// slots that no job, live session or default pair names ([`crate::budget::policies_to_prune`]).
/// Every node of a cluster runs it; a policy two delete is deleted once.
async fn prune_policies(store: &dyn Store, max_bytes: u64) -> crate::storage::Result<usize> {
    if store.totals().await?.policy_bytes <= max_bytes {
        return Ok(0);
    }
    let sizes = store.policy_sizes().await?;
    let mut in_use = std::collections::HashSet::new();
    for req in store.job_requests().await? {
        let named = req
            .slots
            .iter()
            .flatten()
            .chain(&req.guards)
            .chain(&req.invader);
        in_use.extend(named.filter_map(|c| c.policy().map(str::to_owned)));
    }
    for (row, _) in store.sessions().await? {
        in_use.extend(row.info.slots.into_iter().filter_map(|s| s.policy));
    }
    if let Some(d) = store.default_guards().await? {
        in_use.extend(d.policies);
        in_use.extend(d.levels.into_iter().flat_map(|l| l.policies));
    }
    let mut deleted = 0;
    for id in crate::budget::policies_to_prune(&sizes, &in_use, max_bytes) {
        if store.delete_policy(&id).await? {
            deleted += 1;
        }
    }
    Ok(deleted)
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
