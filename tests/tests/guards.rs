//! The ladder of default guards shipped in `assets/guards/`: what `territory guards build`
//! makes from this binary's recipes, bit for bit; its levels in order; a fresh server serving it
//! at once; the games played against a level naming it; and who may take a level away.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use proto::api::{DefaultGuards, GameInfo, GameRecord, PolicyInfo, PolicySource, SessionInfo};
use proto::ladder::GuardLadder;
use serde_json::json;
use territory_tests::{TestServer, territory, territory_ok};

const OPERATOR: &str = "the-operator-s-token-0123456789";

fn shipped_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/guards/paper-two-guards.json")
}

fn shipped() -> GuardLadder {
    let text = std::fs::read_to_string(shipped_path()).expect("the ladder is shipped");
    serde_json::from_str(&text).expect("a ladder file")
}

async fn get<T: serde::de::DeserializeOwned>(s: &TestServer, path: &str) -> T {
    let r = reqwest::get(s.url(path)).await.unwrap();
    assert!(r.status().is_success(), "GET {path}: {}", r.status());
    r.json().await.unwrap()
}

#[test]
fn the_shipped_ladder_is_what_its_recipes_make_bit_for_bit() {
    let path = shipped_path();
    let path = path.to_str().unwrap();
    let ladder = shipped();
    let version = territory_ok(&["--version"]);
    assert_eq!(
        format!("{}\n", ladder.made_by.binary),
        version,
        "made by this version of the binary"
    );
    assert_eq!(ladder.made_by.command, "territory guards build");
    // Every level's recipe is this binary's, and its panel recomputed from its policies is the
    // one recorded (to the last bit: the panel is seeded and pure).
    let checked = territory_ok(&["guards", "check", path]);
    assert!(
        checked.contains(&format!("{} levels", ladder.levels.len())),
        "{checked}"
    );
    // The easiest level trained again from its seed (the others take minutes: `territory
    // guards build` makes them all) is the shipped one, policies and figures.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("easy.json");
    territory_ok(&[
        "guards",
        "build",
        "--levels",
        "easy",
        "--out",
        out.to_str().unwrap(),
    ]);
    let rebuilt: GuardLadder =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let easy = ladder.levels.iter().find(|l| l.name == "easy").unwrap();
    assert_eq!(&rebuilt.levels[0], easy);
    // A check that can fail: a guard's actor turned about (every weight negated), or a figure
    // changed, and the check says which level is not what it claims.
    let mut tampered: serde_json::Value = serde_json::to_value(&ladder).unwrap();
    for w in tampered["levels"][0]["policies"]["players"][0]["actor"]
        .as_array_mut()
        .unwrap()
    {
        *w = json!(-w.as_f64().unwrap());
    }
    tampered["levels"][1]["panel"]["arena_vs_optimal"] = json!(0.99);
    let bad = dir.path().join("tampered.json");
    std::fs::write(&bad, tampered.to_string()).unwrap();
    let out = territory(&["guards", "check", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    for level in &ladder.levels[..2] {
        assert!(
            err.contains(&format!("level {}: the panel recomputed", level.name)),
            "{err}"
        );
    }
}

#[test]
fn the_ladder_climbs_from_easy_to_the_strongest() {
    let ladder = shipped();
    let names: Vec<&str> = ladder.levels.iter().map(|l| l.name.as_str()).collect();
    assert_eq!(names, ["strongest", "hard", "medium", "easy"]);
    // Each level holds across the arena against the Apollonius invader at least as well as
    // the one below it.
    for pair in ladder.levels.windows(2) {
        let (upper, lower) = (&pair[0], &pair[1]);
        assert!(
            upper.panel.arena_vs_optimal >= lower.panel.arena_vs_optimal,
            "{} ({:?}) below {} ({:?})",
            upper.name,
            upper.panel.arena_vs_optimal,
            lower.name,
            lower.panel.arena_vs_optimal
        );
    }
    for level in &ladder.levels {
        let guards: Vec<usize> = level.policies.players.iter().map(|p| p.slot).collect();
        assert_eq!(guards, [0, 1], "{}: the two guards, only", level.name);
        assert_eq!(
            (level.panel.starts, level.panel.seed),
            (100, 1),
            "{}",
            level.name
        );
    }
}

async fn shipped_server(dir: &std::path::Path) -> TestServer {
    TestServer::start_with(dir, |c| {
        c.bootstrap = true;
        c.http.admin_token_hash = Some(territory::owner::hash(OPERATOR));
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fresh_server_serves_the_shipped_ladder_at_once_and_its_games_name_the_level() {
    let dir = tempfile::tempdir().unwrap();
    let ladder = shipped();
    let s = shipped_server(dir.path()).await;
    // The first request already has it: no training, no wait.
    let d: DefaultGuards = get(&s, "/api/policies/default").await;
    let names: Vec<&str> = d.levels.iter().map(|l| l.name.as_str()).collect();
    assert_eq!(names, ["strongest", "hard", "medium", "easy"]);
    assert!(d.levels[0].strongest && d.levels[1..].iter().all(|l| !l.strongest));
    // The shape older clients read: the strongest pair and its panel.
    assert_eq!(d.policies, d.levels[0].policies);
    assert_eq!(d.panel.as_ref(), Some(&ladder.levels[0].panel));
    assert_eq!(d.job, None);
    let jobs: Vec<serde_json::Value> = get(&s, "/api/jobs").await;
    assert!(jobs.is_empty(), "nothing trained: {jobs:?}");
    let policies: Vec<PolicyInfo> = get(&s, "/api/policies").await;
    for (level, shipped) in d.levels.iter().zip(&ladder.levels) {
        assert_eq!(level.source, PolicySource::Shipped);
        assert_eq!(level.panel.as_ref(), Some(&shipped.panel));
        for (k, id) in level.policies.iter().enumerate() {
            let p = policies.iter().find(|p| &p.id == id).expect("stored");
            assert_eq!(
                (p.source, p.level.as_deref(), p.slot),
                (PolicySource::Shipped, Some(level.name.as_str()), k)
            );
            // The policy served is the one shipped.
            let file: proto::PolicyFile = get(&s, &format!("/api/policies/{id}")).await;
            assert_eq!(file.players[0], shipped.policies.players[k]);
        }
    }
    // A game against the easiest level names it: in the session, its stored game and replay.
    let easy = &d.levels[3];
    let r = s
        .post(
            "/api/sessions",
            json!({"scenario": "paper-two-guards", "speed": 20.0, "slots": [
                {"kind": "facl", "policy": easy.policies[0]},
                {"kind": "facl", "policy": easy.policies[1]},
                {"kind": "apollonius"}]}),
        )
        .await;
    assert_eq!(r.status(), 201);
    let created: proto::api::SessionCreated = r.json().await.unwrap();
    let info: SessionInfo = get(&s, &format!("/api/sessions/{}", created.session.id)).await;
    let levels: Vec<Option<&str>> = info.slots.iter().map(|x| x.level.as_deref()).collect();
    assert_eq!(levels, [Some("easy"), Some("easy"), None]);
    let deadline = Instant::now() + Duration::from_secs(30);
    let game = loop {
        let games: Vec<GameInfo> = get(&s, "/api/games").await;
        if let Some(g) = games.into_iter().find(|g| g.session == info.id) {
            break g;
        }
        assert!(Instant::now() < deadline, "no game stored after 30 s");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let levels: Vec<Option<&str>> = game.players.iter().map(|p| p.level.as_deref()).collect();
    assert_eq!(levels, [Some("easy"), Some("easy"), None]);
    let rec: GameRecord = get(&s, &format!("/api/games/{}", game.id)).await;
    assert_eq!(rec.info.players, game.players);
    s.stop().await;
    // Started again on the same data, the server keeps what it installed (the same ids).
    let s = shipped_server(dir.path()).await;
    let again: DefaultGuards = get(&s, "/api/policies/default").await;
    assert_eq!(again, d);
    let after: Vec<PolicyInfo> = get(&s, "/api/policies").await;
    assert_eq!(after.len(), policies.len());
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_shipped_level_is_the_operators_to_take_away_and_only_that_level_goes() {
    let dir = tempfile::tempdir().unwrap();
    let s = shipped_server(dir.path()).await;
    let d: DefaultGuards = get(&s, "/api/policies/default").await;
    let medium = d.levels[2].policies[0].clone();
    // No client owns a shipped guard: refused without a token and with one of its own.
    let theirs: proto::api::SessionCreated = s
        .post("/api/sessions", json!({"scenario": "paper-two-guards"}))
        .await
        .json()
        .await
        .unwrap();
    for token in [None, Some(theirs.owner_token.as_str())] {
        let mut r = reqwest::Client::new().delete(s.url(&format!("/api/policies/{medium}")));
        if let Some(t) = token {
            r = r.bearer_auth(t);
        }
        let r = r.send().await.unwrap();
        assert_eq!(r.status(), 403);
    }
    assert_eq!(get::<DefaultGuards>(&s, "/api/policies/default").await, d);
    // The operator deletes one guard of the medium level: that level goes, the others stay,
    // and the keeper does not put it back.
    let r = s
        .delete_as(&format!("/api/policies/{medium}"), OPERATOR)
        .await;
    assert_eq!(r.status(), 204);
    let now: DefaultGuards = get(&s, "/api/policies/default").await;
    let names: Vec<&str> = now.levels.iter().map(|l| l.name.as_str()).collect();
    assert_eq!(names, ["strongest", "hard", "easy"]);
    assert_eq!(now.policies, d.policies);
    // The strongest taken away: the next is the strongest now, in the older clients' shape too.
    let strongest = d.levels[0].policies[1].clone();
    let r = s
        .delete_as(&format!("/api/policies/{strongest}"), OPERATOR)
        .await;
    assert_eq!(r.status(), 204);
    let now: DefaultGuards = get(&s, "/api/policies/default").await;
    assert_eq!(now.levels[0].name, "hard");
    assert!(now.levels[0].strongest);
    assert_eq!(now.policies, d.levels[1].policies);
    assert_eq!(now.panel, d.levels[1].panel);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_game_handed_to_another_server_still_names_its_level() {
    let dir = tempfile::tempdir().unwrap();
    let tune = |c: &mut territory::serve::ServerConfig| {
        c.bootstrap = true;
        c.sessions.drain = Duration::from_millis(200);
    };
    let s = TestServer::start_with(dir.path(), tune).await;
    let d: DefaultGuards = get(&s, "/api/policies/default").await;
    let easy = &d.levels[3];
    // A machine game at the speed of a person's, long enough to be running at the hand-off.
    let created: proto::api::SessionCreated = s
        .post(
            "/api/sessions",
            json!({"scenario": "paper-two-guards", "slots": [
                {"kind": "facl", "policy": easy.policies[0]},
                {"kind": "facl", "policy": easy.policies[1]},
                {"kind": "apollonius"}]}),
        )
        .await
        .json()
        .await
        .unwrap();
    let id = created.session.id;
    tokio::time::sleep(Duration::from_millis(500)).await;
    s.server.drain_and_stop().await;
    let s = TestServer::start_with(dir.path(), tune).await;
    let deadline = Instant::now() + Duration::from_secs(10);
    let info = loop {
        let r = reqwest::get(s.url(&format!("/api/sessions/{id}")))
            .await
            .unwrap();
        if r.status().is_success() {
            break r.json::<SessionInfo>().await.unwrap();
        }
        assert!(
            Instant::now() < deadline,
            "not adopted after 10 s: {}",
            r.status()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert!(
        info.tick > 0,
        "the game went on from where it was: {info:?}"
    );
    let levels: Vec<Option<&str>> = info.slots.iter().map(|x| x.level.as_deref()).collect();
    assert_eq!(levels, [Some("easy"), Some("easy"), None]);
    s.stop().await;
}
