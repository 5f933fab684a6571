//! `territory serve` and `territory healthcheck`.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;

use crate::serve::{Server, ServerConfig, shutdown_signal};

#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Address to listen on (`0.0.0.0:8080` to accept connections from other machines).
    #[arg(long, env = "TERRITORY_BIND", default_value = "127.0.0.1:8080")]
    pub bind: String,
    /// Data directory: the SQLite database lives here.
    #[arg(long, env = "TERRITORY_DATA", default_value = "data")]
    pub data: PathBuf,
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
    /// Training jobs waiting to run, at most (more are refused with 429).
    #[arg(long, env = "TERRITORY_JOB_QUEUE", default_value_t = 16)]
    pub job_queue: usize,
    /// Threads a training job uses (default: all cores but one, at least one).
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
    /// Do not train the default guard pair on a first start.
    #[arg(long)]
    pub no_bootstrap: bool,
}

impl Default for ServeArgs {
    fn default() -> Self {
        Self {
            bind: "127.0.0.1:8080".into(),
            data: "data".into(),
            web: None,
            max_sessions: 2000,
            session_idle: 300,
            reclaim_secs: 60,
            job_queue: 16,
            job_threads: None,
            allowed_origins: vec![],
            max_connections: 10_000,
            max_connections_per_address: 256,
            no_bootstrap: false,
        }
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
    pub fn config(&self) -> ServerConfig {
        let mut cfg = ServerConfig::new(self.data.clone());
        cfg.http.web_dir = find_web(self.web.clone());
        cfg.http.allowed_origins = self
            .allowed_origins
            .iter()
            .map(|s| s.trim().to_owned())
            .filter(|s| !s.is_empty())
            .collect();
        cfg.sessions.max_sessions = self.max_sessions;
        cfg.http.max_connections = self.max_connections;
        cfg.http.max_connections_per_address = self.max_connections_per_address;
        cfg.sessions.idle_timeout = Duration::from_secs(self.session_idle);
        cfg.sessions.reclaim = Duration::from_secs(self.reclaim_secs);
        cfg.jobs.queue = self.job_queue;
        if let Some(t) = self.job_threads {
            cfg.jobs.threads = t.max(1);
        }
        cfg.bootstrap = !self.no_bootstrap;
        cfg
    }
}

pub fn serve(args: ServeArgs) -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,tower_http=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(&args.bind)
            .await
            .with_context(|| format!("cannot listen on {}", args.bind))?;
        let cfg = args.config();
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
    let mut head = [0u8; 64];
    let n = s.read(&mut head)?;
    let line = String::from_utf8_lossy(&head[..n]);
    if line.starts_with("HTTP/1.1 200") || line.starts_with("HTTP/1.0 200") {
        println!("ok");
        Ok(())
    } else {
        bail!("unhealthy: {}", line.lines().next().unwrap_or("no answer"))
    }
}
