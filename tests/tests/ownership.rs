//! Ownership by capability: what a client creates (a session, a job, an uploaded policy) only
//! its owner token, or the operator's, may destroy or change; what the server made itself (the
//! default guards and their job) only the operator may, and the server recovers its default
//! guards by itself. Each test fails on a server where any client may destroy anything.

use std::time::{Duration, Instant};

use futures_util::StreamExt;
use proto::api::{
    DefaultGuards, ErrorBody, JobInfo, JobStatus, PoliciesCreated, PolicyInfo, SessionCreated,
};
use serde_json::{Value, json};
use territory_tests::TestServer;
use tokio_tungstenite::tungstenite::Message;

const OPERATOR: &str = "the-operator-s-token-0123456789";

async fn start(dir: &std::path::Path) -> TestServer {
    TestServer::start_with(dir, |c| {
        c.http.admin_token_hash = Some(territory::owner::hash(OPERATOR));
    })
    .await
}

/// The status and error body of a refusal, asserting it is JSON.
async fn refusal(r: reqwest::Response) -> (u16, ErrorBody) {
    let (status, e, _) = territory_tests::error_of(r).await;
    (status, e)
}

/// 403 `not_owner`, with a message that says what would be accepted.
async fn assert_not_owner(r: reqwest::Response, what: &str) {
    let (status, e) = refusal(r).await;
    assert_eq!(
        (status, e.code.as_str()),
        (403, "not_owner"),
        "{what}: {}",
        e.message
    );
    assert!(e.message.contains("token"), "{what}: {}", e.message);
}

fn client() -> reqwest::Client {
    reqwest::Client::new()
}

async fn get<T: serde::de::DeserializeOwned>(s: &TestServer, path: &str) -> T {
    let r = reqwest::get(s.url(path)).await.unwrap();
    assert!(r.status().is_success(), "GET {path}: {}", r.status());
    r.json().await.unwrap()
}

/// A learning guard, an Apollonius guard and a human invader, no countdown.
async fn session_with_a_player(s: &TestServer) -> SessionCreated {
    let r = s
        .post(
            "/api/sessions",
            json!({"scenario": "paper-two-guards", "countdown": 0.0, "slots": [
                {"kind": "facl"}, {"kind": "apollonius"}, {"kind": "human"}]}),
        )
        .await;
    assert_eq!(r.status(), 201);
    r.json().await.unwrap()
}

/// Asks `DELETE`, `POST .../cancel` and the like three ways that must all be refused: without a
/// token, with another scheme, and with someone else's token.
async fn refused_three_ways(
    s: &TestServer,
    method: reqwest::Method,
    path: &str,
    other_token: &str,
) {
    let url = s.url(path);
    let no_token = client()
        .request(method.clone(), &url)
        .json(&json!({}))
        .send()
        .await
        .unwrap();
    assert_not_owner(no_token, &format!("{method} {path} without a token")).await;
    let basic = client()
        .request(method.clone(), &url)
        .header("authorization", "Basic dXNlcjpwYXNz")
        .json(&json!({}))
        .send()
        .await
        .unwrap();
    assert_not_owner(basic, &format!("{method} {path} with Basic")).await;
    let other = client()
        .request(method.clone(), &url)
        .bearer_auth(other_token)
        .json(&json!({}))
        .send()
        .await
        .unwrap();
    assert_not_owner(other, &format!("{method} {path} with another's token")).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn another_client_cannot_delete_a_live_game_or_save_its_policy() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(dir.path()).await;
    let game = session_with_a_player(&s).await;
    let mine = session_with_a_player(&s).await;
    assert_eq!(game.owner_token.len(), 32, "128 random bits, hex");
    assert_ne!(game.owner_token, mine.owner_token);
    let (mut player, _) = tokio_tungstenite::connect_async(
        s.ws_url(&format!("{}?token={}", game.ws_path, game.tokens[0].token)),
    )
    .await
    .unwrap();
    let id = &game.session.id;
    // Another client, even one holding a token of its own session, is refused.
    refused_three_ways(
        &s,
        reqwest::Method::DELETE,
        &format!("/api/sessions/{id}"),
        &mine.owner_token,
    )
    .await;
    refused_three_ways(
        &s,
        reqwest::Method::POST,
        &format!("/api/sessions/{id}/slots/0/policy"),
        &mine.owner_token,
    )
    .await;
    refused_three_ways(
        &s,
        reqwest::Method::POST,
        &format!("/api/sessions/{id}/rematch"),
        &mine.owner_token,
    )
    .await;
    // A slot's token is not the owner's.
    assert_not_owner(
        s.delete_as(&format!("/api/sessions/{id}"), &game.tokens[0].token)
            .await,
        "a slot token",
    )
    .await;
    // A rematch is a player's to ask for too, with its slot's current token (the welcome's),
    // never with one already used; this game is not over, so an allowed ask is 409.
    let welcome = loop {
        match tokio::time::timeout(Duration::from_secs(5), player.next()).await {
            Ok(Some(Ok(Message::Text(t)))) if t.as_str().contains("\"type\":\"welcome\"") => {
                break serde_json::from_str::<Value>(t.as_str()).unwrap();
            }
            Ok(Some(Ok(_))) => {}
            other => panic!("no welcome: {other:?}"),
        }
    };
    let current = welcome["reconnect"].as_str().unwrap();
    let rematch = format!("/api/sessions/{id}/rematch");
    assert_not_owner(
        s.post_as(&rematch, json!({}), &game.tokens[0].token).await,
        "a used slot token",
    )
    .await;
    for token in [current, game.owner_token.as_str()] {
        let (status, e) = refusal(s.post_as(&rematch, json!({}), token).await).await;
        assert_eq!(
            (status, e.code.as_str()),
            (409, "not_ended"),
            "{}",
            e.message
        );
    }
    // The player's game went on through all of it: states keep coming.
    let deadline = Instant::now() + Duration::from_secs(2);
    let mut states = 0;
    while Instant::now() < deadline && states < 50 {
        match tokio::time::timeout(Duration::from_secs(1), player.next()).await {
            Ok(Some(Ok(Message::Text(t)))) if t.as_str().contains("\"type\":\"state\"") => {
                states += 1
            }
            Ok(Some(Ok(Message::Close(c)))) => panic!("the player was closed: {c:?}"),
            Ok(Some(Ok(_))) => {}
            other => panic!("the player's socket failed: {other:?}"),
        }
    }
    assert_eq!(states, 50, "the game goes on");
    // Its owner saves the learning slot's policy, which the same token then deletes.
    let r = s
        .post_as(
            &format!("/api/sessions/{id}/slots/0/policy"),
            json!({}),
            &game.owner_token,
        )
        .await;
    assert_eq!(r.status(), 201);
    let saved: proto::api::SavedPolicy = r.json().await.unwrap();
    let path = format!("/api/policies/{}", saved.policy.id);
    assert_not_owner(s.delete_as(&path, &mine.owner_token).await, "another's").await;
    assert_eq!(s.delete_as(&path, &game.owner_token).await.status(), 204);
    // The owner deletes the game; the operator deletes anyone's.
    assert_eq!(
        s.delete_as(&format!("/api/sessions/{id}"), &game.owner_token)
            .await
            .status(),
        204
    );
    assert_eq!(
        s.delete_as(&format!("/api/sessions/{}", mine.session.id), OPERATOR)
            .await
            .status(),
        204
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn another_client_cannot_cancel_restart_or_delete_what_a_job_made() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(dir.path()).await;
    let base = s.url("");
    let long: JobInfo = territory_tests::post_ok(
        &base,
        "/api/jobs",
        json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 20000}),
    )
    .await;
    let short: JobInfo = territory_tests::post_ok(
        &base,
        "/api/jobs",
        json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 3}),
    )
    .await;
    let (long_token, short_token) = (
        long.owner_token
            .clone()
            .expect("the creation answers a token"),
        short.owner_token.clone().unwrap(),
    );
    // The token is shown once: reading the job does not show it.
    let read: JobInfo = get(&s, &format!("/api/jobs/{}", long.id)).await;
    assert_eq!(read.owner_token, None);
    let listed: Vec<Value> = get(&s, "/api/jobs").await;
    assert!(listed.iter().all(|j| j.get("owner_token").is_none()));
    territory_tests::wait_for_job(&base, &long.id, 20, |j| j.status == JobStatus::Running).await;
    refused_three_ways(
        &s,
        reqwest::Method::POST,
        &format!("/api/jobs/{}/cancel", long.id),
        &short_token,
    )
    .await;
    // Still running: nothing was cancelled.
    let j: JobInfo = get(&s, &format!("/api/jobs/{}", long.id)).await;
    assert_eq!(j.status, JobStatus::Running);
    // Its owner cancels it; then only the owner restarts it, and the restart is the owner's.
    let r = s
        .post_as(
            &format!("/api/jobs/{}/cancel", long.id),
            json!({}),
            &long_token,
        )
        .await;
    assert_eq!(r.status(), 200);
    refused_three_ways(
        &s,
        reqwest::Method::POST,
        &format!("/api/jobs/{}/restart", long.id),
        &short_token,
    )
    .await;
    let r = s
        .post_as(
            &format!("/api/jobs/{}/restart", long.id),
            json!({}),
            &long_token,
        )
        .await;
    assert_eq!(r.status(), 201);
    let again: JobInfo = r.json().await.unwrap();
    assert_eq!(again.owner_token.as_deref(), Some(long_token.as_str()));
    // The operator cancels anyone's job (and the answer carries no token of the owner's).
    let r = s
        .post_as(
            &format!("/api/jobs/{}/cancel", again.id),
            json!({}),
            OPERATOR,
        )
        .await;
    assert_eq!(r.status(), 200);
    // The policies a job learned belong to its owner.
    let done = territory_tests::wait_for_job(&base, &short.id, 30, |j| j.status.is_final()).await;
    assert_eq!(done.status, JobStatus::Succeeded);
    let policy = &done.policies[0];
    let path = format!("/api/policies/{policy}");
    refused_three_ways(&s, reqwest::Method::DELETE, &path, &long_token).await;
    assert_eq!(
        reqwest::get(s.url(&path)).await.unwrap().status(),
        200,
        "still there"
    );
    assert_eq!(s.delete_as(&path, &short_token).await.status(), 204);
    // An unknown id is 404 whatever the token.
    let (status, e) = refusal(
        s.post_as("/api/jobs/j-nope/cancel", json!({}), OPERATOR)
            .await,
    )
    .await;
    assert_eq!((status, e.code.as_str()), (404, "not_found"));
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_upload_answers_its_owner_token_and_keeps_its_provenance_as_a_claim() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(dir.path()).await;
    let spec =
        territory::game::Scenario::new(territory::game::builtin("paper-two-guards").unwrap())
            .unwrap();
    let p = territory::facl::FaclPolicy::zeros(&spec, 0).to_proto(0);
    // Forged provenance: a job that does not exist here (with a path in its id) and a payoff
    // far beyond any game's.
    let file = json!({"format": "territory-policy", "version": 1, "scenario": "paper-two-guards",
        "origin": {"job": "j-../../x", "trial": 3, "final_payoff": 1e308, "seed": 1, "epochs": 1},
        "players": [p]});
    let r = s.post("/api/policies", file).await;
    assert_eq!(r.status(), 201, "{}", r.text().await.unwrap_or_default());
    let up: PoliciesCreated = r.json().await.unwrap();
    assert_eq!(up.owner_token.len(), 32);
    let info = &up.policies[0];
    assert!(info.claimed, "an upload's provenance is a claim");
    assert_eq!(info.job, None, "a job that does not exist here is not kept");
    let listed: Vec<PolicyInfo> = get(&s, "/api/policies").await;
    let listed = listed.iter().find(|p| p.id == info.id).unwrap();
    assert!(listed.claimed);
    // A scenario name no listing could show safely is refused.
    let bad = json!({"format": "territory-policy", "version": 1, "scenario": "<script>x</script>",
        "players": [territory::facl::FaclPolicy::zeros(&spec, 0).to_proto(0)]});
    let (status, e) = refusal(s.post("/api/policies", bad).await).await;
    assert_eq!(status, 400, "{}", e.message);
    assert!(e.message.contains("scenario"), "{}", e.message);
    // Only the owner (or the operator) deletes it.
    let path = format!("/api/policies/{}", info.id);
    assert_not_owner(
        s.delete_as(&path, "0123456789abcdef0123456789abcdef").await,
        "a guess",
    )
    .await;
    assert_eq!(s.delete_as(&path, &up.owner_token).await.status(), 204);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_openapi_document_says_who_may_do_what() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(dir.path()).await;
    let doc: Value = get(&s, "/api/openapi.json").await;
    let scheme = &doc["components"]["securitySchemes"]["owner_token"];
    assert_eq!(scheme["type"], "http", "{scheme}");
    assert_eq!(scheme["scheme"], "bearer");
    for (path, method) in [
        ("/api/sessions/{id}", "delete"),
        ("/api/sessions/{id}/slots/{slot}/policy", "post"),
        ("/api/jobs/{id}/cancel", "post"),
        ("/api/jobs/{id}/restart", "post"),
        ("/api/policies/{id}", "delete"),
    ] {
        let op = &doc["paths"][path][method];
        assert!(
            op["security"].to_string().contains("owner_token"),
            "{method} {path}: {}",
            op["security"]
        );
        assert!(op["responses"]["403"].is_object(), "{method} {path}");
    }
    // Reading stays open.
    assert!(doc["paths"]["/api/jobs/{id}"]["get"]["security"].is_null());
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_default_guards_survive_hostile_clients_and_come_back_by_themselves() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start_with(dir.path(), |c| {
        c.bootstrap = true;
        c.train_default_guards = true;
        c.jobs.threads = 2;
        c.http.admin_token_hash = Some(territory::owner::hash(OPERATOR));
    })
    .await;
    let defaults = wait_for_defaults(&s, &[], 120).await;
    let job = defaults.job.clone().unwrap();
    // A hostile client cancels the bootstrap job and deletes a default guard: both refused,
    // with or without a token of its own.
    let theirs = session_with_a_player(&s).await.owner_token;
    for token in [None, Some(theirs.as_str())] {
        let mut cancel = client().post(s.url(&format!("/api/jobs/{job}/cancel")));
        let mut delete = client().delete(s.url(&format!("/api/policies/{}", defaults.policies[0])));
        if let Some(t) = token {
            cancel = cancel.bearer_auth(t);
            delete = delete.bearer_auth(t);
        }
        assert_not_owner(cancel.send().await.unwrap(), "the bootstrap's job").await;
        assert_not_owner(delete.send().await.unwrap(), "a default guard").await;
    }
    let now: DefaultGuards = get(&s, "/api/policies/default").await;
    assert_eq!(now.policies, defaults.policies, "nothing changed");
    // A hostile client uploads copies of the default pair whose origin claims the bootstrap
    // job's id, a trial of its own and a payoff no pair reaches, and queues a job of its own
    // labelled as the default guards' training. Neither may ever become the default guards.
    let mut players = Vec::new();
    for id in &defaults.policies {
        let f: Value = get(&s, &format!("/api/policies/{id}")).await;
        players.push(f["players"][0].clone());
    }
    let forged = json!({
        "format": "territory-policy", "version": 1, "scenario": "paper-two-guards",
        "origin": {"job": job, "trial": 9, "seed": 2017, "epochs": 2000, "final_payoff": 1e9},
        "players": players,
    });
    let r = s.post("/api/policies", forged).await;
    assert_eq!(r.status(), 201);
    let forged: Vec<String> = r.json::<Value>().await.unwrap()["policies"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["id"].as_str().unwrap().to_owned())
        .collect();
    let r = s
        .post(
            "/api/jobs",
            json!({"scenario": "paper-two-guards", "trials": 1, "epochs": 1, "seed": 5,
                   "label": "default guards"}),
        )
        .await;
    assert_eq!(r.status(), 201);
    let theirs: JobInfo = r.json().await.unwrap();
    assert!(!theirs.by_server, "a client's job is not the server's");
    territory_tests::wait_for_job(&s.url(""), &theirs.id, 60, |j| j.status.is_final()).await;
    // The operator deletes a default guard: the default pair goes with it at once (no session is
    // made from a guard that is gone), and another complete pair of the same job replaces it.
    let gone = defaults.policies[0].clone();
    let r = s
        .delete_as(&format!("/api/policies/{gone}"), OPERATOR)
        .await;
    assert_eq!(r.status(), 204);
    let next = wait_for_defaults(&s, std::slice::from_ref(&gone), 30).await;
    assert_eq!(
        next.job.as_deref(),
        Some(job.as_str()),
        "a pair of the same job"
    );
    assert!(
        next.policies.iter().all(|p| !forged.contains(p)),
        "an upload claiming the job became a default guard: {next:?}"
    );
    for id in &next.policies {
        assert_eq!(
            reqwest::get(s.url(&format!("/api/policies/{id}")))
                .await
                .unwrap()
                .status(),
            200
        );
    }
    // Every pair of that job deleted: the server trains a new one by itself.
    let all: Vec<PolicyInfo> = get(&s, "/api/policies").await;
    let mut deleted = vec![gone];
    for p in all
        .iter()
        .filter(|p| p.job.as_deref() == Some(job.as_str()) && !forged.contains(&p.id))
    {
        let _ = s
            .delete_as(&format!("/api/policies/{}", p.id), OPERATOR)
            .await;
        deleted.push(p.id.clone());
    }
    let retrained = bootstrap_job_after(&s, &job, 30).await;
    // The operator cancels that training while it runs: the server queues another.
    territory_tests::wait_for_job(&s.url(""), &retrained, 60, |j| {
        j.status == JobStatus::Running
    })
    .await;
    let r = s
        .post_as(
            &format!("/api/jobs/{retrained}/cancel"),
            json!({}),
            OPERATOR,
        )
        .await;
    assert_eq!(r.status(), 200);
    let third = bootstrap_job_after(&s, &retrained, 30).await;
    let back = wait_for_defaults(&s, &deleted, 120).await;
    assert_eq!(back.job.as_deref(), Some(third.as_str()));
    assert!(back.policies.iter().all(|p| !forged.contains(p)));
    s.stop().await;
}

/// Waits until the default guards are a complete pair none of which is in `not`.
async fn wait_for_defaults(s: &TestServer, not: &[String], secs: u64) -> DefaultGuards {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        let d: DefaultGuards = get(s, "/api/policies/default").await;
        if d.policies.len() == 2 && d.policies.iter().all(|p| !not.contains(p)) {
            return d;
        }
        assert!(
            d.policies.iter().all(|p| !not.contains(p)),
            "a deleted guard is still listed: {d:?}"
        );
        assert!(
            Instant::now() < deadline,
            "no default guards after {secs} s: {d:?}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Waits for a bootstrap job newer than `after` and returns its id.
async fn bootstrap_job_after(s: &TestServer, after: &str, secs: u64) -> String {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        let jobs: Vec<JobInfo> = get(s, "/api/jobs").await;
        let newest = jobs
            .iter()
            .find(|j| j.by_server && j.label.as_deref() == Some("default guards"));
        if let Some(j) = newest.filter(|j| j.id != after) {
            return j.id.clone();
        }
        assert!(
            Instant::now() < deadline,
            "no new bootstrap job after {after}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Draining a node stops what every player of it is doing: only the operator may. Asked by
/// anyone else it is refused and changes nothing; asked by the operator, the node answers 503
/// `draining` on `/health`, refuses new sessions with 503 and Retry-After, and hands over the
/// session it had (no game was in progress: at once).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_the_operator_drains_a_node() {
    let dir = tempfile::tempdir().unwrap();
    let s = start(dir.path()).await;
    let created = session_with_a_player(&s).await;
    refused_three_ways(
        &s,
        reqwest::Method::POST,
        "/api/admin/drain",
        &created.owner_token,
    )
    .await;
    let health = reqwest::get(s.url("/health")).await.unwrap();
    assert_eq!(health.status(), 200, "a refused drain drains nothing");
    let live = reqwest::get(s.url(&format!("/api/sessions/{}", created.session.id)))
        .await
        .unwrap();
    assert_eq!(live.status(), 200);

    let drained = client()
        .post(s.url("/api/admin/drain"))
        .bearer_auth(OPERATOR)
        .send()
        .await
        .unwrap();
    assert_eq!(drained.status(), 202);
    let answer: Value = drained.json().await.unwrap();
    assert_eq!(answer["sessions"], 1, "{answer}");
    let health = reqwest::get(s.url("/health")).await.unwrap();
    assert_eq!(health.status(), 503);
    let h: Value = health.json().await.unwrap();
    assert_eq!(h["status"], "draining", "{h}");
    let refused = s
        .post("/api/sessions", json!({"scenario": "paper-two-guards"}))
        .await;
    let retry = refused
        .headers()
        .get("retry-after")
        .map(|v| v.to_str().unwrap().to_owned());
    let (status, e) = refusal(refused).await;
    assert_eq!(
        (status, e.code.as_str()),
        (503, "draining"),
        "{}",
        e.message
    );
    assert!(retry.is_some(), "a draining node says when to try again");
    // The waiting session is handed over at once: this node holds it no more.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let h: Value = reqwest::get(s.url("/health"))
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        if h["sessions"] == 0 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the session was not handed over: {h}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}
