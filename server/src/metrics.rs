//! `GET /metrics`: Prometheus text, through the `metrics` facade and
//! `metrics-exporter-prometheus`. Counters are counted where things happen (ticks, states,
//! claims, renewals); gauges that the store knows (jobs and trials by status) are read when the
//! page is asked for. One recorder per process: servers started in one test process share it.

use std::sync::OnceLock;

use metrics_exporter_prometheus::{PrometheusBuilder, PrometheusHandle};

static HANDLE: OnceLock<PrometheusHandle> = OnceLock::new();

/// Installs the process's recorder (once; later calls do nothing).
pub fn install() {
    HANDLE.get_or_init(|| {
        let builder = PrometheusBuilder::new()
            .set_buckets(&[
                0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0,
            ])
            .expect("the buckets are not empty");
        let recorder = builder.build_recorder();
        let handle = recorder.handle();
        // Another recorder already installed (a library user's own): ours still renders what
        // is recorded through it, which is nothing; the page then says so by being empty.
        let _ = metrics::set_global_recorder(recorder);
        handle
    });
}

/// The page.
pub fn render() -> String {
    HANDLE
        .get()
        .map(PrometheusHandle::render)
        .unwrap_or_default()
}

/// Records the gauges of one scrape: what this node holds and what the store says.
pub fn gauges(sessions: usize, connections: usize, jobs: &[proto::api::JobInfo]) {
    metrics::gauge!("territory_sessions").set(sessions as f64);
    metrics::gauge!("territory_ws_connections").set(connections as f64);
    let mut by_job = std::collections::BTreeMap::<&str, u64>::new();
    let mut by_trial = std::collections::BTreeMap::<&str, u64>::new();
    // Every status is a series, zero or not, so a dashboard sees a status fall to zero.
    for s in <proto::api::JobStatus as strum::VariantArray>::VARIANTS {
        by_job.insert(s.as_str(), 0);
    }
    for s in <proto::api::TrialStatus as strum::VariantArray>::VARIANTS {
        by_trial.insert(s.as_str(), 0);
    }
    for j in jobs {
        *by_job.entry(j.status.as_str()).or_default() += 1;
        for t in &j.trial_states {
            *by_trial.entry(t.status.as_str()).or_default() += 1;
        }
    }
    for (status, n) in by_job {
        metrics::gauge!("territory_jobs", "status" => status).set(n as f64);
    }
    for (status, n) in by_trial {
        metrics::gauge!("territory_trials", "status" => status).set(n as f64);
    }
}
