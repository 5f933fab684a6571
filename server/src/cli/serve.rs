//! `territory serve` and `territory healthcheck`.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;

use crate::budget::ScenarioBudget;
use crate::http::HttpConfig;
use crate::jobs::JobConfig;
use crate::serve::{Server, ServerConfig, shutdown_signal};
use crate::sessions::SessionConfig;

#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Address to listen on (`0.0.0.0:8080` to accept connections from other machines).
    #[arg(long, env = "TERRITORY_BIND", default_value = "127.0.0.1:8080")]
    pub bind: String,
    /// Data directory: the SQLite database lives here (when no --database is given).
    #[arg(long, env = "TERRITORY_DATA", default_value = "data")]
    pub data: PathBuf,
    /// A PostgreSQL URL (`postgres://user:password@host:port/db`) shared by the nodes of a
    /// cluster; without it, SQLite under --data.
    #[arg(long, env = "TERRITORY_DATABASE")]
    pub database: Option<String>,
    /// This node's name, unique in the cluster (default: the host name and a random suffix).
    #[arg(long, env = "TERRITORY_NODE")]
    pub node: Option<String>,
    /// The base URL clients reach this node at, e.g. a proxy's `http://host/n/node1` (default:
    /// `http://` and the bound address).
    #[arg(long, env = "TERRITORY_PUBLIC_URL")]
    pub public_url: Option<String>,
    /// Seconds a claimed trial's lease lasts (renewed every third of it): a node that dies
    /// loses its trials to another node this long after its last renewal.
    #[arg(long, env = "TERRITORY_LEASE_SECS", default_value_t = 15.0)]
    pub lease_secs: f64,
    /// Seconds a session stays listed after its owner's last renewal, before it is `lost`.
    #[arg(long, env = "TERRITORY_SESSION_LEASE_SECS", default_value_t = 5.0)]
    pub session_lease_secs: f64,
    /// Milliseconds an idle trial runner waits before it looks for work again.
    #[arg(long, env = "TERRITORY_CLAIM_POLL_MS", default_value_t = 500)]
    pub claim_poll_ms: u64,
    /// The browser client's directory (default: `web` beside the working directory or the
    /// source tree the binary was built in).
    #[arg(long, env = "TERRITORY_WEB")]
    pub web: Option<PathBuf>,
    /// Live sessions, at most.
    #[arg(long, env = "TERRITORY_MAX_SESSIONS", default_value_t = 2000)]
    pub max_sessions: usize,
    /// Seconds after which a session nobody is connected to (and that is not running) is removed.
    #[arg(long, env = "TERRITORY_SESSION_IDLE", default_value_t = 300)]
    pub session_idle: u64,
    /// Seconds for which a human slot's last token reclaims it after its connection closed.
    #[arg(long, env = "TERRITORY_RECLAIM", default_value_t = 60)]
    pub reclaim_secs: u64,
    /// Seconds a stopping node (SIGTERM, or `POST /api/admin/drain`) lets its games in progress
    /// run before it hands them over to another node (or to itself, started again); keep it
    /// under the deployment's grace period (the manifests give 30).
    #[arg(long, env = "TERRITORY_DRAIN_SECS", default_value_t = 20.0)]
    pub drain_secs: f64,
    /// Seconds between two checkpoints of a live session to the store (each when it changed),
    /// from which another node resumes it after a crash of this one; 0: none (a drain still
    /// hands sessions over).
    #[arg(long, env = "TERRITORY_CHECKPOINT_SECS", default_value_t = 1.0)]
    pub checkpoint_secs: f64,
    /// Training jobs waiting to run, at most (more are refused with 429).
    #[arg(long, env = "TERRITORY_JOB_QUEUE", default_value_t = 16)]
    pub job_queue: usize,
    /// Of those, queued by one client address, at most (more are refused with 429
    /// `queue_share` while other clients still queue).
    #[arg(long, env = "TERRITORY_JOB_QUEUE_PER_ADDRESS", default_value_t = 4)]
    pub job_queue_per_address: usize,
    /// Trials this node runs at once, one thread each (default: all cores but one, at least
    /// one; 0: this node runs none, leaving them to workers).
    #[arg(long, env = "TERRITORY_JOB_THREADS")]
    pub job_threads: Option<usize>,
    /// Origins allowed to open WebSockets besides pages served by this server (`*` for any);
    /// repeat or separate with commas.
    #[arg(
        long = "allowed-origin",
        env = "TERRITORY_ALLOWED_ORIGINS",
        value_delimiter = ','
    )]
    pub allowed_origins: Vec<String>,
    /// WebSocket connections, at most (more are refused with 503).
    #[arg(long, env = "TERRITORY_MAX_CONNECTIONS", default_value_t = 10_000)]
    pub max_connections: usize,
    /// WebSocket connections from one IP address, at most (more are refused with 429).
    #[arg(
        long,
        env = "TERRITORY_MAX_CONNECTIONS_PER_ADDRESS",
        default_value_t = 256
    )]
    pub max_connections_per_address: usize,
    /// Keep no default guards (neither the shipped ladder nor a trained pair).
    #[arg(long)]
    pub no_bootstrap: bool,
    /// Train the default guard pair on a first start (4 x 2000 epochs, about 32 s of one core)
    /// instead of serving the ladder shipped with the binary.
    #[arg(long, env = "TERRITORY_TRAIN_DEFAULT_GUARDS")]
    pub train_default_guards: bool,
    /// Steps one episode of a session's or a job's scenario may take (time_limit / dt), at most.
    #[arg(long, env = "TERRITORY_MAX_EPISODE_STEPS", default_value_t = 100_000)]
    pub max_episode_steps: u64,
    /// Players in a session's or a job's scenario, at most.
    #[arg(long, env = "TERRITORY_MAX_PLAYERS", default_value_t = 16)]
    pub max_players: usize,
    /// A job's worst case in player-steps (trials x epochs x 2 x steps x players), at most.
    #[arg(
        long,
        env = "TERRITORY_MAX_JOB_PLAYER_STEPS",
        default_value_t = 1_000_000_000
    )]
    pub max_job_player_steps: u64,
    /// Finished games kept: the newest this many.
    #[arg(long, env = "TERRITORY_GAMES_KEEP", default_value_t = 10_000)]
    pub games_keep: u64,
    /// Finished games kept: none older than this many days.
    #[arg(long, env = "TERRITORY_GAMES_MAX_AGE_DAYS", default_value_t = 30.0)]
    pub games_max_age_days: f64,
    /// Seconds between two passes that delete the games no longer kept.
    #[arg(long, env = "TERRITORY_GAMES_PRUNE_SECS", default_value_t = 60.0)]
    pub games_prune_secs: f64,
    /// Games a session without a human slot stores a minute, at most.
    #[arg(long, env = "TERRITORY_MACHINE_GAMES_PER_MINUTE", default_value_t = 6)]
    pub machine_games_per_minute: usize,
    /// Rematches one session may have a second (refused with 429 beyond), and the burst.
    #[arg(long, env = "TERRITORY_REMATCH_RATE", default_value_t = 1.0)]
    pub rematch_rate: f64,
    #[arg(long, env = "TERRITORY_REMATCH_BURST", default_value_t = 5.0)]
    pub rematch_burst: f64,
    /// Player policies in one uploaded file, at most.
    #[arg(long, env = "TERRITORY_MAX_POLICY_PLAYERS", default_value_t = 16)]
    pub max_policy_players: usize,
    /// Policies one address may store an hour (uploads and saved session slots).
    #[arg(long, env = "TERRITORY_POLICIES_PER_HOUR", default_value_t = 200)]
    pub policies_per_hour: u32,
    /// MiB of policies one address may store an hour (uploads, saved session slots and what
    /// its jobs learn; each counted at its bound, 50 bytes a rule and 1 KiB).
    #[arg(long, env = "TERRITORY_POLICY_MB_PER_HOUR", default_value_t = 50)]
    pub policy_mb_per_hour: u64,
    /// MiB the data directory keeps free: client writes are refused (507) below it.
    #[arg(long, env = "TERRITORY_MIN_FREE_MB", default_value_t = 256)]
    pub min_free_mb: u64,
    /// API requests one address may send a second (0: no limit); more are refused with 429.
    #[arg(long, env = "TERRITORY_REST_RATE", default_value_t = 100.0)]
    pub rest_rate: f64,
    /// The burst of API requests one address may send at once.
    #[arg(long, env = "TERRITORY_REST_BURST", default_value_t = 200)]
    pub rest_burst: u32,
    /// TCP connections (HTTP and WebSocket), at most (more are answered 503 and closed).
    #[arg(long, env = "TERRITORY_MAX_HTTP_CONNECTIONS", default_value_t = 12_000)]
    pub max_http_connections: usize,
    /// TCP connections from one address, at most (more are answered 429 and closed).
    #[arg(
        long,
        env = "TERRITORY_MAX_HTTP_CONNECTIONS_PER_ADDRESS",
        default_value_t = 512
    )]
    pub max_http_connections_per_address: usize,
    /// Seconds a new connection has to send its first request head.
    #[arg(long, env = "TERRITORY_HEAD_TIMEOUT", default_value_t = 5.0)]
    pub head_timeout_secs: f64,
    /// Seconds a connection may sit idle between requests (and send the next head).
    #[arg(long, env = "TERRITORY_KEEPALIVE_TIMEOUT", default_value_t = 15.0)]
    pub keepalive_secs: f64,
    /// Seconds a request (head, body and answer) may take, at most.
    #[arg(long, env = "TERRITORY_REQUEST_TIMEOUT", default_value_t = 30.0)]
    pub request_timeout_secs: f64,
    /// The operator's token (at least 16 characters): as `Authorization: Bearer` it may delete
    /// and cancel what anyone created, and what the server made itself. Prefer
    /// --admin-token-file, which keeps it out of the process list.
    #[arg(long, env = "TERRITORY_ADMIN_TOKEN", hide_env_values = true)]
    pub admin_token: Option<String>,
    /// A file holding the operator's token (its first line).
    #[arg(
        long,
        env = "TERRITORY_ADMIN_TOKEN_FILE",
        conflicts_with = "admin_token"
    )]
    pub admin_token_file: Option<PathBuf>,
    /// Host names this server answers for besides IP addresses, localhost and the host of
    /// --public-url (`*` for any); repeat or separate with commas. A request for another Host
    /// is refused (403), against DNS rebinding. A server bound to a non-loopback address with
    /// neither this nor --public-url answers any host.
    #[arg(
        long = "allowed-host",
        env = "TERRITORY_ALLOWED_HOSTS",
        value_delimiter = ','
    )]
    pub allowed_hosts: Vec<String>,
    /// Rules of one player's rule base (scenarios, jobs, uploaded policies), at most.
    #[arg(long, env = "TERRITORY_MAX_RULES", default_value_t = 100_000)]
    pub max_rules: usize,
    /// Live sessions one address may hold.
    #[arg(long, env = "TERRITORY_MAX_SESSIONS_PER_ADDRESS", default_value_t = 64)]
    pub max_sessions_per_address: usize,
    /// MiB of memory this node's live sessions may hold (each counted at its admission by its
    /// rule bases and recording; default: a quarter of the machine's memory, or of its
    /// container's limit).
    #[arg(long, env = "TERRITORY_SESSION_MEMORY_MB")]
    pub session_memory_mb: Option<u64>,
    /// MiB of that one client address's sessions may hold.
    #[arg(
        long,
        env = "TERRITORY_SESSION_MEMORY_PER_ADDRESS_MB",
        default_value_t = 256
    )]
    pub session_memory_per_address_mb: u64,
    /// Player-steps a second that sessions faster than real time (machines only) may take in
    /// all; past it they are slowed. Sessions with a person are never slowed.
    #[arg(long, env = "TERRITORY_MACHINE_STEPS", default_value_t = 400_000)]
    pub machine_steps_per_second: u64,
    /// The same, for the sessions of one address.
    #[arg(
        long,
        env = "TERRITORY_MACHINE_STEPS_PER_ADDRESS",
        default_value_t = 200_000
    )]
    pub machine_steps_per_second_per_address: u64,
    /// Job event streams one address may hold open.
    #[arg(
        long,
        env = "TERRITORY_MAX_EVENT_STREAMS_PER_ADDRESS",
        default_value_t = 8
    )]
    pub max_event_streams_per_address: usize,
    /// MiB of finished games kept, at most (the oldest go first).
    #[arg(long, env = "TERRITORY_GAMES_MAX_MB", default_value_t = 1024)]
    pub games_max_mb: u64,
    /// MiB the stored policies may take: past it the oldest uploads and saved session slots
    /// that no job, live session or default pair names are deleted (a job's never are).
    #[arg(long, env = "TERRITORY_POLICIES_MAX_MB", default_value_t = 1024)]
    pub policies_max_mb: u64,
    /// Player-frames (frames x players) of one stored recording, at most: a longer game is
    /// stored at a coarser step.
    #[arg(long, env = "TERRITORY_MAX_RECORDING_POINTS", default_value_t = 60_000)]
    pub max_recording_points: usize,
    #[command(flatten)]
    pub clients: ClientArgs,
}

/// Who a client is, for every per-address budget (`serve` and `worker` alike: both listen).
#[derive(Debug, Clone, Args)]
pub struct ClientArgs {
    /// A proxy (address or CIDR, e.g. 10.0.0.0/8) whose connections start with a PROXY
    /// protocol v2 header naming the client; repeat or separate with commas. Such a peer
    /// without the header, and anyone else with one, is refused.
    #[arg(
        long = "trusted-proxy",
        env = "TERRITORY_TRUSTED_PROXIES",
        value_delimiter = ','
    )]
    pub trusted_proxies: Vec<String>,
    /// Leading bits of a client's IPv6 address its budgets key on (the rest may change
    /// freely within one network); IPv4 addresses are keyed whole.
    #[arg(
        long,
        env = "TERRITORY_IPV6_PREFIX",
        default_value_t = crate::http::clients::DEFAULT_IPV6_PREFIX,
        value_parser = clap::value_parser!(u8).range(0..=128)
    )]
    pub ipv6_prefix: u8,
}

impl ClientArgs {
    pub fn config(&self) -> Result<crate::http::clients::Clients> {
        let trusted = self
            .trusted_proxies
            .iter()
            .map(|s| s.trim())
            .filter(|s| !s.is_empty())
            .map(|s| s.parse().context("--trusted-proxy"))
            .collect::<Result<_>>()?;
        Ok(crate::http::clients::Clients {
            trusted,
            ipv6_prefix: self.ipv6_prefix,
        })
    }
}

/// The operator's token from the flag or its file, refused when short.
fn admin_token(flag: Option<&str>, file: Option<&std::path::Path>) -> Result<Option<String>> {
    let token = match (flag, file) {
        (Some(t), _) => t.trim().to_owned(),
        (None, Some(path)) => std::fs::read_to_string(path)
            .with_context(|| format!("cannot read --admin-token-file {}", path.display()))?
            .lines()
            .next()
            .unwrap_or("")
            .trim()
            .to_owned(),
        (None, None) => return Ok(None),
    };
    if token.chars().count() < 16 {
        bail!("the operator's token must have at least 16 characters");
    }
    Ok(Some(token))
}

/// Seconds from a flag, refused unless positive and finite.
fn secs(flag: &str, v: f64) -> Result<Duration> {
    if v.is_finite() && v > 0.0 && v < 1e9 {
        Ok(Duration::from_secs_f64(v))
    } else {
        bail!("--{flag} must be a positive number of seconds, got {v}")
    }
}

fn find_web(explicit: Option<PathBuf>) -> Option<PathBuf> {
    if explicit.is_some() {
        return explicit;
    }
    let candidates = [
        PathBuf::from("web"),
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../web")),
    ];
    candidates
        .into_iter()
        .find(|p| p.join("index.html").is_file())
}

impl ServeArgs {
    /// The server's configuration from the flags. Each part reads its own flags; the parts run
    /// in the order their checks were always made, so of several bad flags the same is named.
    pub fn config(&self) -> Result<ServerConfig> {
        let mut cfg = ServerConfig::new(self.data.clone());
        let budget = crate::budget::ScenarioBudget {
            max_episode_steps: self.max_episode_steps,
            max_players: self.max_players,
            max_rules: self.max_rules,
        };
        self.jobs(&mut cfg.jobs, budget)?;
        self.cluster(&mut cfg)?;
        self.http_access(&mut cfg.http)?;
        self.retention(&mut cfg)?;
        self.sessions(&mut cfg.sessions, budget)?;
        self.http_limits(&mut cfg.http)?;
        Ok(cfg)
    }

    /// The trial runner: its threads, its lease and poll, and what a job may ask for.
    fn jobs(&self, jobs: &mut JobConfig, budget: ScenarioBudget) -> Result<()> {
        jobs.queue = self.job_queue;
        jobs.queue_per_address = self.job_queue_per_address;
        if let Some(t) = self.job_threads {
            jobs.threads = t;
        }
        jobs.lease = secs("lease-secs", self.lease_secs)?;
        jobs.poll = Duration::from_millis(self.claim_poll_ms.clamp(10, 60_000));
        jobs.budget = budget;
        jobs.max_player_steps = self.max_job_player_steps;
        Ok(())
    }

    /// This node among the others: the shared database, its name and URL, the lease of its
    /// published sessions, and whether it may queue the default guards.
    fn cluster(&self, cfg: &mut ServerConfig) -> Result<()> {
        cfg.database = self.database.clone();
        cfg.node = self.node.clone();
        cfg.public_url = self.public_url.clone();
        cfg.session_lease = secs("session-lease-secs", self.session_lease_secs)?;
        cfg.bootstrap = !self.no_bootstrap;
        cfg.train_default_guards = self.train_default_guards;
        Ok(())
    }

    /// Who may reach what over HTTP: the web client, the origins and hosts allowed, the
    /// operator's token, and the largest rule base a policy may bring.
    fn http_access(&self, http: &mut HttpConfig) -> Result<()> {
        http.web_dir = find_web(self.web.clone());
        http.allowed_origins = self
            .allowed_origins
            .iter()
            .map(|s| s.trim().to_owned())
            .filter(|s| !s.is_empty())
            .collect();
        http.max_rules = self.max_rules;
        http.admin_token_hash = admin_token(
            self.admin_token.as_deref(),
            self.admin_token_file.as_deref(),
        )?
        .map(|t| crate::owner::hash(&t));
        http.allowed_hosts = crate::http::hosts::AllowedHosts::from_config(
            &self.allowed_hosts,
            self.public_url.as_deref(),
            self.bind
                .parse()
                .unwrap_or_else(|_| std::net::SocketAddr::from(([0, 0, 0, 0], 0))),
        );
        Ok(())
    }

    /// What the store keeps: games by count, age and bytes, policies by bytes, and the free
    /// space below which it refuses writes.
    fn retention(&self, cfg: &mut ServerConfig) -> Result<()> {
        if !(self.games_max_age_days.is_finite() && self.games_max_age_days > 0.0) {
            bail!(
                "--games-max-age-days must be positive, got {}",
                self.games_max_age_days
            );
        }
        cfg.retention = crate::storage::Retention {
            keep: self.games_keep,
            max_age_ms: (self.games_max_age_days * 86_400_000.0).min(i64::MAX as f64) as i64,
            max_bytes: self.games_max_mb.saturating_mul(1024 * 1024),
        };
        cfg.prune_every = secs("games-prune-secs", self.games_prune_secs)?;
        cfg.policies_max_bytes = self.policies_max_mb.saturating_mul(1 << 20);
        cfg.min_free = self.min_free_mb.saturating_mul(1024 * 1024);
        Ok(())
    }

    /// Live sessions: their caps, memory, timeouts, machine pace and rematches.
    fn sessions(&self, sessions: &mut SessionConfig, budget: ScenarioBudget) -> Result<()> {
        sessions.max_sessions = self.max_sessions;
        sessions.max_sessions_per_address = self.max_sessions_per_address;
        sessions.idle_timeout = Duration::from_secs(self.session_idle);
        sessions.reclaim = Duration::from_secs(self.reclaim_secs);
        sessions.drain = secs("drain-secs", self.drain_secs)?;
        sessions.checkpoint_every = if self.checkpoint_secs == 0.0 {
            Duration::ZERO
        } else {
            secs("checkpoint-secs", self.checkpoint_secs)?
        };
        if let Some(mb) = self.session_memory_mb {
            sessions.memory.total = mb.saturating_mul(1 << 20);
        }
        sessions.memory.per_address = self.session_memory_per_address_mb.saturating_mul(1 << 20);
        sessions.machine_steps_per_second = self.machine_steps_per_second;
        sessions.machine_steps_per_second_per_address = self.machine_steps_per_second_per_address;
        sessions.max_recording_points = self.max_recording_points.max(1000);
        sessions.budget = budget;
        sessions.machine_games_per_minute = self.machine_games_per_minute;
        if !(self.rematch_rate.is_finite() && self.rematch_rate > 0.0 && self.rematch_burst >= 1.0)
        {
            bail!("--rematch-rate must be positive and --rematch-burst at least 1");
        }
        sessions.rematch_rate = self.rematch_rate;
        sessions.rematch_burst = self.rematch_burst;
        Ok(())
    }

    /// HTTP's budgets: connections, event streams, policy uploads, the REST rate, the
    /// timeouts, and the trusted proxies' clients.
    fn http_limits(&self, http: &mut HttpConfig) -> Result<()> {
        http.max_connections = self.max_connections;
        http.max_connections_per_address = self.max_connections_per_address;
        http.max_event_streams_per_address = self.max_event_streams_per_address;
        http.max_policy_players = self.max_policy_players;
        http.policies_per_hour = self.policies_per_hour;
        http.policy_bytes_per_hour = self.policy_mb_per_hour.saturating_mul(1 << 20);
        if !(self.rest_rate.is_finite() && self.rest_rate >= 0.0) {
            bail!(
                "--rest-rate must be 0 (no limit) or positive, got {}",
                self.rest_rate
            );
        }
        http.rest_rate = self.rest_rate;
        http.rest_burst = self.rest_burst;
        http.max_http_connections = self.max_http_connections;
        http.max_http_connections_per_address = self.max_http_connections_per_address;
        http.head_timeout = secs("head-timeout-secs", self.head_timeout_secs)?;
        http.keepalive_timeout = secs("keepalive-secs", self.keepalive_secs)?;
        http.request_timeout = secs("request-timeout-secs", self.request_timeout_secs)?;
        http.clients = self.clients.config()?;
        Ok(())
    }
}

fn init_logs() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,tower_http=warn".into()),
        )
        .with_writer(std::io::stderr)
        // Colours only for a person at a terminal, not in files, pipes and container logs.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
}

pub fn serve(args: ServeArgs) -> Result<()> {
    init_logs();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(&args.bind)
            .await
            .with_context(|| format!("cannot listen on {}", args.bind))?;
        let cfg = args.config()?;
        if cfg.http.web_dir.is_none() {
            tracing::warn!("no browser client found (pass --web DIR); serving the API only");
        }
        let server = Server::start(cfg, listener, shutdown_signal()).await?;
        // The one line scripts and tests wait for.
        println!("territory listening on http://{}", server.addr);
        tracing::info!(addr = %server.addr, data = %args.data.display(), "listening");
        server.wait().await;
        Ok(())
    })
}

#[derive(Debug, Args)]
pub struct HealthcheckArgs {
    /// The server's health endpoint.
    #[arg(
        long,
        env = "TERRITORY_HEALTH_URL",
        default_value = "http://127.0.0.1:8080/health"
    )]
    pub url: String,
    /// Seconds to wait for an answer.
    #[arg(long, default_value_t = 3)]
    pub timeout: u64,
    /// Take a draining node (503 `draining`: it is handing its games over) as healthy: for a
    /// liveness probe, which must not kill it mid-drain; readiness leaves it out.
    #[arg(long)]
    pub alive: bool,
}

/// Exits 0 when `GET url` answers 200: for Docker's HEALTHCHECK, without curl in the image.
pub fn healthcheck(args: HealthcheckArgs) -> Result<()> {
    let rest = args
        .url
        .strip_prefix("http://")
        .context("the health URL must start with http://")?;
    let (host, path) = rest
        .split_once('/')
        .map_or((rest, "/".to_owned()), |(h, p)| (h, format!("/{p}")));
    let addr: SocketAddr = host
        .to_socket_addrs()?
        .next()
        .with_context(|| format!("cannot resolve {host}"))?;
    let timeout = Duration::from_secs(args.timeout);
    let mut s = TcpStream::connect_timeout(&addr, timeout)?;
    s.set_read_timeout(Some(timeout))?;
    s.set_write_timeout(Some(timeout))?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"
    )?;
    let mut head = Vec::new();
    let _ = s.read_to_end(&mut head);
    let text = String::from_utf8_lossy(&head);
    let line = text.lines().next().unwrap_or("");
    let ok = line.starts_with("HTTP/1.1 200") || line.starts_with("HTTP/1.0 200");
    let draining = line.contains(" 503") && text.contains("\"status\":\"draining\"");
    if ok || (args.alive && draining) {
        println!("ok");
        Ok(())
    } else {
        bail!(
            "unhealthy: {}",
            if line.is_empty() { "no answer" } else { line }
        )
    }
}

#[derive(Debug, Args)]
pub struct WorkerArgs {
    /// The store shared with the nodes: a PostgreSQL URL (or, without it, SQLite under --data,
    /// beside a node on the same machine).
    #[arg(long, env = "TERRITORY_DATABASE")]
    pub database: Option<String>,
    /// Data directory, for SQLite.
    #[arg(long, env = "TERRITORY_DATA", default_value = "data")]
    pub data: PathBuf,
    /// This worker's name, unique in the cluster (default: the host name and a random suffix).
    #[arg(long, env = "TERRITORY_NODE")]
    pub node: Option<String>,
    /// Trials run at once, one thread each (default: every core).
    #[arg(long, env = "TERRITORY_JOB_THREADS")]
    pub threads: Option<usize>,
    /// Address of `/health` and `/metrics` (the worker serves nothing else).
    #[arg(long, env = "TERRITORY_BIND", default_value = "127.0.0.1:8081")]
    pub bind: String,
    /// Seconds a claimed trial's lease lasts (renewed every third of it).
    #[arg(long, env = "TERRITORY_LEASE_SECS", default_value_t = 15.0)]
    pub lease_secs: f64,
    /// Milliseconds an idle runner waits before it looks for work again.
    #[arg(long, env = "TERRITORY_CLAIM_POLL_MS", default_value_t = 500)]
    pub claim_poll_ms: u64,
    #[command(flatten)]
    pub clients: ClientArgs,
}

/// `territory worker`: runs trials from the store until SIGTERM, serving `/health` and
/// `/metrics` only.
pub fn worker(args: WorkerArgs) -> Result<()> {
    init_logs();
    let mut cfg = ServerConfig::new(args.data.clone());
    cfg.database = args.database.clone();
    cfg.node = args.node.clone();
    cfg.bootstrap = false;
    cfg.jobs.threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    cfg.jobs.lease = secs("lease-secs", args.lease_secs)?;
    cfg.jobs.poll = Duration::from_millis(args.claim_poll_ms.clamp(10, 60_000));
    cfg.http.clients = args.clients.config()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(&args.bind)
            .await
            .with_context(|| format!("cannot listen on {}", args.bind))?;
        let worker = crate::serve::Worker::start(cfg, listener, shutdown_signal()).await?;
        println!(
            "territory worker {} listening on http://{}",
            worker.node, worker.addr
        );
        worker.wait().await;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Only {
        #[command(flatten)]
        clients: ClientArgs,
    }

    #[test]
    fn trusted_proxies_repeat_or_split_on_commas_and_the_prefix_is_range_checked() {
        let a = Only::try_parse_from([
            "t",
            "--trusted-proxy",
            "127.0.0.1/32, 10.0.0.0/8,",
            "--trusted-proxy",
            "fd00::/8",
            "--ipv6-prefix",
            "56",
        ])
        .unwrap();
        let c = a.clients.config().unwrap();
        let shown: Vec<String> = c.trusted.iter().map(|n| n.to_string()).collect();
        assert_eq!(shown, ["127.0.0.1/32", "10.0.0.0/8", "fd00::/8"]);
        assert_eq!(c.ipv6_prefix, 56);
        let none = Only::try_parse_from(["t"])
            .unwrap()
            .clients
            .config()
            .unwrap();
        assert_eq!(none, crate::http::clients::Clients::default());
        assert!(Only::try_parse_from(["t", "--ipv6-prefix", "129"]).is_err());
        let bad = Only::try_parse_from(["t", "--trusted-proxy", "10.0.0.1/8"]).unwrap();
        assert!(bad.clients.config().is_err());
    }
}
