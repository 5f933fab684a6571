//! Hostile clients against the budgets that count what a thing costs: a served `territory`
//! process (its own, so that its resident memory is its alone), attacked as issue 26's table
//! did, the refusal or the held bound asserted.

use std::time::Duration;

use proto::api::{Health, SavedPolicy, SessionCreated};
use serde_json::{Value, json};
use territory_tests::{client_from, error_of};

/// The resident memory of process `pid`, in bytes (`VmRSS` of `/proc/PID/status`).
fn rss(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("/proc/PID/status");
    let kib: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .expect("VmRSS");
    kib * 1024
}

/// The attack's game: 2 guards and 13 invaders, every invader a learner of 100,000 rules (10
/// offset sets, the server's cap), the first guard a person nobody joins, so the session waits
/// and never ticks: 15 players, 13 heavy learners.
fn heavy_scenario() -> Value {
    let mut spec: Value =
        serde_json::to_value(territory::game::builtin("paper-two-guards").unwrap()).unwrap();
    spec["name"] = json!("heavy");
    spec["facl"]["offset_sets"] = json!(10);
    let invader = spec["players"][2].clone();
    let players = spec["players"].as_array_mut().unwrap();
    for k in 0..12 {
        let mut p = invader.clone();
        p["start"]["x"] = json!(4.0 + k as f64);
        p["start"]["y"] = json!(28.0);
        players.push(p);
    }
    spec
}

fn heavy_slots(invader: Value) -> Value {
    let mut slots = vec![json!({"kind": "human"}), json!({"kind": "apollonius"})];
    slots.extend(std::iter::repeat_n(invader, 13));
    json!(slots)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn facl_heavy_sessions_from_one_address_grow_memory_by_at_most_its_share() {
    let dir = tempfile::tempdir().unwrap();
    let (mut child, base) = territory_tests::spawn_serving(territory_tests::serve_command(
        dir.path(),
        &["--session-memory-per-address-mb", "256"],
    ));
    let pid = child.id();
    let hog = client_from([127, 0, 0, 2]);
    let scenario = heavy_scenario();
    // One learner's rule base stored as a policy: every session below loads it into its 13
    // invaders, so each one's rule bases are written (a rule base of zeros would be pages
    // the kernel has not yet handed out, and the resident memory would not show them).
    let r = hog
        .post(format!("{base}/api/sessions"))
        .json(&json!({"scenario": scenario,
                      "slots": heavy_slots(json!({"kind": "facl"}))}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let first: SessionCreated = r.json().await.unwrap();
    let r = hog
        .post(format!(
            "{base}/api/sessions/{}/slots/2/policy",
            first.session.id
        ))
        .bearer_auth(&first.owner_token)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let policy = r.json::<SavedPolicy>().await.unwrap().policy.id;
    let r = hog
        .delete(format!("{base}/api/sessions/{}", first.session.id))
        .bearer_auth(&first.owner_token)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 204);
    tokio::time::sleep(Duration::from_millis(500)).await;
    let before = rss(pid);
    // The attack: 64 such sessions asked for at once (the address's session cap), each loading
    // 13 copies of the policy.
    let body = json!({"scenario": scenario,
                      "slots": heavy_slots(json!({"kind": "facl", "policy": policy}))});
    let asks: Vec<_> = (0..64)
        .map(|_| hog.post(format!("{base}/api/sessions")).json(&body).send())
        .collect();
    let mut admitted = 0;
    for r in futures_util::future::join_all(asks).await {
        let r = r.unwrap();
        if r.status() == 201 {
            admitted += 1;
            continue;
        }
        let (status, e, _) = error_of(r).await;
        assert_eq!(
            (status, e.code.as_str()),
            (429, "memory_per_address"),
            "{}",
            e.message
        );
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let grown = rss(pid).saturating_sub(before);
    let h: Health = reqwest::get(format!("{base}/health"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let share = h.limits.session_memory_per_address_bytes;
    let counted = h.session_memory_used_bytes;
    let rules = admitted as u64 * 13 * 100_000 * 16;
    eprintln!(
        "{admitted} admitted; counted {counted} B; their rule bases {rules} B; resident memory grew {grown} B"
    );
    // The share: each session costs about 23 MiB (13 rule bases of 1.6 MB, the bound on a
    // 15-player recording, the rest), so 11 fit in 256 MiB and the other 53 are refused.
    assert!(counted <= share, "{counted} > {share}");
    assert!((10..=12).contains(&admitted), "{admitted} admitted");
    // What the sessions hold is what was counted: their rule bases are resident, all of them
    // (written when loaded), while the recording bound and the base are an upper bound that a
    // waiting session does not reach. The resident memory also holds what the allocator kept
    // of the creations' transient buffers: two creations build at once, each holding for a
    // moment one policy's text and parse (3.6 and 1.6 MB) beside its 13 rule bases, so at most
    // 2 x 26 MB; 64 MiB is allowed for it. Measured over four runs: 243 to 267 MB of growth
    // for 229 MB of rule bases and 252 MB counted (before the door reserved its estimate and
    // builds were bounded, the same attack grew it by 1.0 to 1.7 GB). The growth must be at
    // least the rule bases less a tenth (pages the kernel may not have counted yet) and at
    // most what was counted plus those 64 MiB.
    assert!(
        grown >= rules - rules / 10,
        "resident memory grew {grown} B for {rules} B of rule bases"
    );
    assert!(
        grown <= counted + (64 << 20),
        "resident memory grew {grown} B; {counted} B were counted against a share of {share} B"
    );
    let _ = child.kill();
    let _ = child.wait();
}
