//! One vocabulary for who plays a slot: sessions, jobs and the CLI take the same controller
//! documents, check each against the slot it is for, and refuse the same mistakes the same way.

use proto::api::{JobInfo, JobStatus, PolicyInfo};
use serde_json::{Value, json};
use territory_tests::TestServer;

/// A short job's learned policies: (the guard of slot 0, the invader of slot 2).
async fn learned(s: &TestServer) -> (PolicyInfo, PolicyInfo) {
    let of = territory_tests::trained_policies(s, 1, 5).await;
    (of(0, 0), of(0, 2))
}

async fn answer(r: reqwest::Response) -> (u16, Value) {
    (r.status().as_u16(), r.json().await.unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rest_job_trains_guards_against_a_stored_invader_and_refuses_the_wrong_role() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let (guard, invader) = learned(&s).await;
    // Guards learn against the stored invader, which plays frozen.
    let r = s
        .post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 5,
                   "invader": {"kind": "facl", "policy": invader.id}}),
        )
        .await;
    let (status, body) = answer(r).await;
    assert_eq!(status, 201, "{body}");
    let job: JobInfo = serde_json::from_value(body).unwrap();
    let done =
        territory_tests::wait_for_job(&s.url(""), &job.id, 60, |j| j.status.is_final()).await;
    assert_eq!(done.status, JobStatus::Succeeded, "{:?}", done.error);
    let controllers: Vec<&str> = done
        .summary
        .unwrap()
        .controllers
        .iter()
        .map(|c| c.as_str())
        .collect();
    assert_eq!(
        controllers,
        ["facl-learning", "facl-learning", "facl-frozen"]
    );
    // Only the guards learned: two new policies, both guards.
    assert_eq!(done.policies.len(), 2);
    // A guard policy as the invader, and an invader policy as the guards: 400 at the door,
    // naming the slot and both roles.
    for (field, id, slot, is, wanted) in [
        ("invader", &guard.id, 2, "a guard", "an invader"),
        ("guards", &invader.id, 0, "an invader", "a guard"),
    ] {
        let r = s
            .post(
                "/api/jobs",
                json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 5,
                       field: {"kind": "facl", "policy": id}}),
            )
            .await;
        let (status, body) = answer(r).await;
        assert_eq!(
            (status, body["code"].as_str()),
            (400, Some("policy_mismatch")),
            "{body}"
        );
        let m = body["message"].as_str().unwrap();
        assert!(m.contains(&format!("slot {slot}")), "{m}");
        assert!(
            m.contains(&format!(
                "the policy is for {is}, but slot {slot} is {wanted}"
            )),
            "{m}"
        );
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sessions_and_jobs_accept_and_refuse_the_same_controller_documents() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let (guard, invader) = learned(&s).await;
    // Documents for the invader's slot 2, with what both must answer.
    let cases = [
        (json!({"kind": "straight"}), 201, None),
        (json!({"kind": "apollonius"}), 201, None),
        (json!({"kind": "facl", "policy": invader.id}), 201, None),
        (
            json!({"kind": "facl", "policy": invader.id, "learn": true}),
            201,
            None,
        ),
        (json!({"kind": "facl"}), 201, None),
        (
            json!({"kind": "facl", "policy": guard.id}),
            400,
            Some("policy_mismatch"),
        ),
        (
            json!({"kind": "facl", "policy": "p-none"}),
            404,
            Some("not_found"),
        ),
        (json!({"kind": "robot"}), 422, Some("invalid_body")),
        (
            json!({"kind": "facl", "policy": invader.id, "learn": "yes"}),
            422,
            Some("invalid_body"),
        ),
    ];
    for (doc, want, code) in cases {
        let slots = json!([{"kind": "apollonius"}, {"kind": "apollonius"}, doc]);
        let session = s
            .post(
                "/api/sessions",
                json!({"scenario": "paper-two-guards", "slots": slots}),
            )
            .await;
        let job = s
            .post(
                "/api/jobs",
                json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1, "slots": slots}),
            )
            .await;
        for (what, r) in [("session", session), ("job", job)] {
            let (status, body) = answer(r).await;
            assert_eq!(status, want, "{what} {doc}: {body}");
            if let Some(code) = code {
                assert_eq!(body["code"], code, "{what} {doc}: {body}");
            }
        }
    }
    // `human` plays only in a live session.
    let slots = json!([{"kind": "apollonius"}, {"kind": "apollonius"}, {"kind": "human"}]);
    let (status, body) = answer(
        s.post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1, "slots": slots}),
        )
        .await,
    )
    .await;
    assert_eq!(
        (status, body["code"].as_str()),
        (400, Some("invalid_slots")),
        "{body}"
    );
    assert!(
        body["message"].as_str().unwrap().contains("slot 2"),
        "{body}"
    );
    // Uploading a policy for a slot it does not fit is the same answer as naming it for one:
    // the guard's policy as the invader's, or for a slot the scenario does not have.
    let file: Value = reqwest::get(s.url(&format!("/api/policies/{}", guard.id)))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    for (slot, says) in [(2, "slot 2"), (9, "not a slot")] {
        let mut wrong = file.clone();
        wrong["players"][0]["slot"] = json!(slot);
        let (status, body) = answer(s.post("/api/policies", wrong).await).await;
        assert_eq!(
            (status, body["code"].as_str()),
            (400, Some("policy_mismatch")),
            "{body}"
        );
        assert!(body["message"].as_str().unwrap().contains(says), "{body}");
    }
    // An unknown scenario is the same answer wherever it is named.
    for path in ["/api/sessions", "/api/jobs"] {
        let (status, body) = answer(s.post(path, json!({"scenario": "nope"})).await).await;
        assert_eq!(
            (status, body["code"].as_str()),
            (404, Some("not_found")),
            "{path}: {body}"
        );
    }
    let (status, _) = answer(reqwest::get(s.url("/api/scenarios/nope")).await.unwrap()).await;
    assert_eq!(status, 404);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_cli_trains_against_an_invader_file_and_refuses_a_guard_file_as_the_invader() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let (guard, invader) = learned(&s).await;
    let files = tempfile::tempdir().unwrap();
    let mut paths = Vec::new();
    for p in [&guard, &invader] {
        let body = reqwest::get(s.url(&format!("/api/policies/{}", p.id)))
            .await
            .unwrap()
            .text()
            .await
            .unwrap();
        let f = files.path().join(format!("{}.json", p.id));
        std::fs::write(&f, body).unwrap();
        paths.push(f.display().to_string());
    }
    let (guard_file, invader_file) = (paths[0].clone(), paths[1].clone());
    s.stop().await;
    let out = files.path().join("run");
    let out_s = out.display().to_string();
    let base = [
        "train", "--trials", "1", "--epochs", "3", "--json", "--out", &out_s,
    ];
    let frozen = format!("frozen:{invader_file}");
    let mut args = base.to_vec();
    args.extend(["--invader", &frozen]);
    let stdout = territory_tests::territory_ok(&args);
    let summary: Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(
        summary["controllers"],
        json!(["facl-learning", "facl-learning", "facl-frozen"]),
        "{summary}"
    );
    let wrong = format!("frozen:{guard_file}");
    let mut args = base.to_vec();
    args.extend(["--invader", &wrong]);
    let r = territory_tests::territory(&args);
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("slot 2") && err.contains("invader"), "{err}");
}
