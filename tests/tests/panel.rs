//! `GET /api/policies/panel`: a stored guard pair against the panel of invaders, the same
//! numbers as `territory panel` on the same policies, with its cost bounded at the door.

use proto::PanelReport;
use proto::api::PolicyInfo;
use serde_json::Value;
use territory_tests::{TestServer, territory_ok};

/// A short job's learned policies: trial 0's guards (slots 0 and 1) and trial 1's invader.
async fn learned(s: &TestServer) -> (PolicyInfo, PolicyInfo, PolicyInfo) {
    let of = territory_tests::trained_policies(s, 2, 20).await;
    (of(0, 0), of(0, 1), of(1, 2))
}

async fn get(s: &TestServer, path: &str) -> (u16, Value) {
    let r = reqwest::get(s.url(path)).await.unwrap();
    (r.status().as_u16(), r.json().await.unwrap())
}

/// Downloads a stored policy to a file `territory` reads.
async fn download(s: &TestServer, id: &str, dir: &std::path::Path) -> String {
    let (status, file) = get(s, &format!("/api/policies/{id}")).await;
    assert_eq!(status, 200);
    let path = dir.join(format!("{id}.json"));
    std::fs::write(&path, file.to_string()).unwrap();
    format!("frozen:{}", path.display())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_panel_of_a_stored_pair_matches_the_cli_and_is_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let s = TestServer::start(dir.path()).await;
    let (g0, g1, inv) = learned(&s).await;
    let path = format!(
        "/api/policies/panel?guards={},{}&invaders={}&starts=5&seed=2",
        g0.id, g1.id, inv.id
    );
    let (status, body) = get(&s, &path).await;
    assert_eq!(status, 200, "{body}");
    assert_eq!(
        get(&s, &path).await.1,
        body,
        "the same seed, the same numbers"
    );
    let rest: PanelReport = serde_json::from_value(body).unwrap();
    let names: Vec<&str> = rest.rows.iter().map(|r| r.invader.as_str()).collect();
    assert_eq!(names, ["apollonius", "straight", inv.id.as_str()]);
    assert_eq!(rest.guards, [g0.id.clone(), g1.id.clone()]);

    // The CLI on the same policies prints the same numbers.
    let (f0, f1, fi) = (
        download(&s, &g0.id, dir.path()).await,
        download(&s, &g1.id, dir.path()).await,
        download(&s, &inv.id, dir.path()).await,
    );
    let (p0, p1) = (format!("0={f0}"), format!("1={f1}"));
    let cli: PanelReport = serde_json::from_str(&territory_ok(&[
        "panel",
        "--player",
        &p0,
        "--player",
        &p1,
        "--invader",
        &fi,
        "--starts",
        "5",
        "--seed",
        "2",
        "--json",
    ]))
    .unwrap();
    assert_eq!(cli.robustness, rest.robustness);
    for (a, b) in cli.rows.iter().zip(&rest.rows) {
        assert_eq!((&a.test, &a.starts), (&b.test, &b.starts), "{}", b.invader);
    }

    // Refused at the door: too many starts or invaders (naming the limit), the wrong role,
    // the wrong number of guards, an unknown id.
    let pair = format!("{},{}", g0.id, g1.id);
    let many = [inv.id.as_str(); 11].join(",");
    for (query, status, code, says) in [
        (
            format!("guards={pair}&starts=101"),
            400,
            "bad_query",
            "at most 100",
        ),
        (
            format!("guards={pair}&invaders={many}"),
            400,
            "bad_query",
            "at most 10",
        ),
        (
            format!("guards={pair}&from=nowhere"),
            400,
            "bad_query",
            "regions or arena",
        ),
        (
            format!("guards={pair}&starts=many"),
            400,
            "bad_query",
            "starts",
        ),
        (format!("guards={pair}&seed=-1"), 400, "bad_query", "seed"),
        (
            format!("guards={},{}", g0.id, inv.id),
            400,
            "policy_mismatch",
            "slot 1",
        ),
        (
            format!("guards={pair}&invaders={}", g0.id),
            400,
            "policy_mismatch",
            "slot 2",
        ),
        (
            format!("guards={}", g0.id),
            400,
            "invalid_slots",
            "2 guard slots",
        ),
        (
            format!("guards={pair},p_nope"),
            400,
            "invalid_slots",
            "2 guard slots",
        ),
        (
            format!("guards={},p_nope", g0.id),
            404,
            "not_found",
            "p_nope",
        ),
        ("guards=p_nope".to_owned(), 404, "not_found", "p_nope"),
    ] {
        let (got, body) = get(&s, &format!("/api/policies/panel?{query}")).await;
        assert_eq!(
            (got, body["code"].as_str()),
            (status, Some(code)),
            "{query}: {body}"
        );
        let m = body["message"].as_str().unwrap();
        assert!(m.contains(says), "{query}: {m}");
    }
    let doc: Value = get(&s, "/api/openapi.json").await.1;
    assert!(doc["paths"]["/api/policies/panel"]["get"].is_object());
    assert!(doc["components"]["schemas"]["PanelReport"].is_object());
    s.stop().await;
}
