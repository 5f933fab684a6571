//! Games outlive their server (docs/operations.md, "Stopping a node"): `territory serve` on
//! SQLite, stopped mid-game and started again on the same data. SIGTERM hands the game over: the
//! bot is told `moved` and the socket closes with 1012; started again, the server resumes the
//! game at the tick it stopped, the bot reconnects with its reconnect token, and the game goes on
//! with no tick skipped or played twice, then ends and is stored once, its recording whole.
//! kill -9 leaves the last checkpoint: the game goes on from there (`resumed`, `rewound`), at
//! most one checkpoint back, the rewind marked in the stored recording.

use std::process::Child;
use std::time::{Duration, Instant};

use proto::api::{GameInfo, GameRecord, SessionCreated};
use serde_json::json;
use territory_tests::bot::{consecutive, join, play, signal, to_territory};
use territory_tests::{serve_command, spawn_serving};

/// Checkpoints every half second; a drain of one second; a crashed server's sessions are
/// adopted once its heartbeat is two seconds old.
const FLAGS: &[&str] = &[
    "--checkpoint-secs",
    "0.5",
    "--drain-secs",
    "1",
    "--session-lease-secs",
    "2",
];

fn serve(data: &std::path::Path) -> (Child, String) {
    spawn_serving(serve_command(data, FLAGS))
}

/// A game of the paper's scenario whose invader is a bot (Apollonius guards): the session and
/// the bot's first token.
async fn new_game(base: &str) -> (SessionCreated, String) {
    let created: SessionCreated = territory_tests::post_ok(
        base,
        "/api/sessions",
        json!({"scenario": "paper-two-guards", "countdown": 0,
               "slots": [{"kind": "apollonius"}, {"kind": "apollonius"}, {"kind": "human"}]}),
    )
    .await;
    let token = created.tokens[0].token.clone();
    (created, token)
}

/// The session's socket on the server at `base`.
fn ws_of(base: &str, id: &str) -> String {
    format!("{}/api/sessions/{id}/ws", base.replacen("http", "ws", 1))
}

/// The one stored game of session `id`, with its record.
async fn stored_game(base: &str, id: &str) -> GameRecord {
    let games: Vec<GameInfo> = reqwest::get(format!("{base}/api/games"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let mine: Vec<&GameInfo> = games.iter().filter(|g| g.session == id).collect();
    assert_eq!(mine.len(), 1, "one stored game: {mine:?}");
    reqwest::get(format!("{base}/api/games/{}", mine[0].id))
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sigterm_hands_the_game_over_and_the_restarted_server_goes_on_from_the_same_tick() {
    let data = tempfile::tempdir().unwrap();
    let (mut first, base) = serve(data.path());
    let (created, token) = new_game(&base).await;
    let id = created.session.id.clone();
    let slot = created.tokens[0].slot;
    let (mut ws, _) = join(&ws_of(&base, &id), &token, Duration::from_secs(5)).await;
    let before = play(&mut ws, slot, to_territory, |s| s.ticks.len() >= 150).await;
    assert!(before.ended.is_none(), "the game is still on");

    // SIGTERM: the drain's second passes with the game on; it is handed over, the bot told
    // `moved` with its token, and the socket closed with 1012.
    signal(first.id(), "-TERM");
    let stopping = play(&mut ws, slot, to_territory, |_| false).await;
    assert_eq!(stopping.close, Some(1012), "{stopping:?}");
    let (ws_url, reconnect) = stopping.moved.clone().expect("told moved");
    assert!(
        ws_url.ends_with(&format!("/api/sessions/{id}/ws")),
        "{ws_url}"
    );
    let reconnect = reconnect.expect("a player is given its token");
    assert!(first.wait().unwrap().success(), "a drained server exits 0");
    let mut ticks = before.ticks.clone();
    ticks.extend(&stopping.ticks);
    assert!(consecutive(&ticks), "no gap before the hand-off");
    let last = *ticks.last().unwrap();

    // Started again on the same data, it resumes the game; the bot reconnects where `moved`
    // said (the same server, on its new port) and the game goes on from the same tick.
    let (mut second, base) = serve(data.path());
    let (mut ws, _) = join(&ws_of(&base, &id), &reconnect, Duration::from_secs(10)).await;
    let after = play(&mut ws, slot, to_territory, |_| false).await;
    let resumed = after.resumed.expect("told resumed");
    assert_eq!((resumed.tick, resumed.rewound), (last, false));
    let ended = after.ended.expect("the game runs to its end");
    // The state it stopped at is the reconnected bot's first; every later tick once.
    assert_eq!(after.ticks[0], last, "{:?}", &after.ticks[..3]);
    assert!(consecutive(&after.ticks), "no tick skipped or repeated");

    // One game stored, its recording whole across the hand-off: a frame per step and the
    // start, no rewind.
    let record = stored_game(&base, &id).await;
    assert_eq!(Some(record.info.id.clone()), ended.game);
    assert_eq!(record.trajectory.frames.len() as u64, record.info.steps + 1);
    assert!(record.trajectory.rewinds.is_empty());
    assert_eq!(record.info.steps, *after.ticks.last().unwrap());
    second.kill().unwrap();
    second.wait().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_server_s_game_goes_on_from_its_last_checkpoint() {
    let data = tempfile::tempdir().unwrap();
    let (mut first, base) = serve(data.path());
    let (created, token) = new_game(&base).await;
    let id = created.session.id.clone();
    let slot = created.tokens[0].slot;
    let (mut ws, reconnect) = join(&ws_of(&base, &id), &token, Duration::from_secs(5)).await;
    let before = play(&mut ws, slot, to_territory, |s| s.ticks.len() >= 180).await;
    first.kill().unwrap(); // SIGKILL
    first.wait().unwrap();
    let killed = Instant::now();
    let last = *before.ticks.last().unwrap();

    let (mut second, base) = serve(data.path());
    let (mut ws, _) = join(&ws_of(&base, &id), &reconnect, Duration::from_secs(15)).await;
    let resumed_after = killed.elapsed();
    let after = play(&mut ws, slot, to_territory, |_| false).await;
    let resumed = after.resumed.expect("told resumed");
    assert!(resumed.rewound, "from a checkpoint");
    // At most one checkpoint back (half a second: 50 ticks), and the first checkpoint was
    // written half a second in, long before the kill.
    assert!(
        resumed.tick <= last && last - resumed.tick <= 50 + 2,
        "resumed at {} after {last}",
        resumed.tick
    );
    // The lease (2 s) and a checkpoint (0.5 s) and a second for the adoption, plus this
    // machine's start of the second server.
    assert!(
        resumed_after < Duration::from_secs_f64(2.0 + 0.5 + 1.0 + 3.0),
        "resumed {resumed_after:?} after the kill"
    );
    assert_eq!(after.ticks[0], resumed.tick);
    assert!(consecutive(&after.ticks), "{:?}", &after.ticks[..5]);
    let ended = after.ended.expect("the game runs to its end");

    // One game stored: its recording the checkpoint's frames and those played since, the
    // rewind marked where it went on again.
    let record = stored_game(&base, &id).await;
    assert_eq!(Some(record.info.id.clone()), ended.game);
    assert_eq!(record.trajectory.rewinds, vec![resumed.tick]);
    assert_eq!(record.trajectory.frames.len() as u64, record.info.steps + 1);
    eprintln!(
        "killed at tick {last}, resumed at {} after {resumed_after:?}",
        resumed.tick
    );
    second.kill().unwrap();
    second.wait().unwrap();
}

/// A snapshot this build cannot read (here: one a later build wrote, version 99) loses its own
/// session and nothing else: the server that finds it starts and serves, says the session is
/// gone, drops the checkpoint, and plays new games.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_snapshot_this_build_cannot_read_loses_its_session_and_nothing_else() {
    let data = tempfile::tempdir().unwrap();
    let (mut first, base) = serve(data.path());
    let (created, token) = new_game(&base).await;
    let id = created.session.id.clone();
    let slot = created.tokens[0].slot;
    let (mut ws, _) = join(&ws_of(&base, &id), &token, Duration::from_secs(5)).await;
    play(&mut ws, slot, to_territory, |s| s.ticks.len() >= 50).await;
    signal(first.id(), "-TERM");
    let stopping = play(&mut ws, slot, to_territory, |_| false).await;
    assert_eq!(stopping.close, Some(1012), "{stopping:?}");
    assert!(first.wait().unwrap().success());

    let db = rusqlite::Connection::open(data.path().join("territory.db")).unwrap();
    let changed = db
        .execute(
            "UPDATE session_checkpoints SET body = replace(body, '\"version\":1,', '\"version\":99,')",
            [],
        )
        .unwrap();
    assert_eq!(changed, 1);
    let body: String = db
        .query_row("SELECT body FROM session_checkpoints", [], |r| r.get(0))
        .unwrap();
    assert!(
        body.contains("\"version\":99,"),
        "{}",
        &body[..80.min(body.len())]
    );
    drop(db);

    let (mut second, base) = serve(data.path());
    // Its checkpoint is read, refused and dropped; the session is not there.
    let db = rusqlite::Connection::open(data.path().join("territory.db")).unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let left: i64 = db
            .query_row("SELECT count(*) FROM session_checkpoints", [], |r| r.get(0))
            .unwrap();
        if left == 0 {
            break;
        }
        assert!(Instant::now() < deadline, "the unreadable checkpoint stays");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let gone = reqwest::get(format!("{base}/api/sessions/{id}"))
        .await
        .unwrap();
    assert_eq!(gone.status(), 404, "{}", gone.text().await.unwrap());
    let health = reqwest::get(format!("{base}/health")).await.unwrap();
    assert_eq!(health.status(), 200);
    // A new game plays.
    let (created, token) = new_game(&base).await;
    let (mut ws, _) = join(
        &ws_of(&base, &created.session.id),
        &token,
        Duration::from_secs(5),
    )
    .await;
    let seen = play(&mut ws, created.tokens[0].slot, to_territory, |s| {
        s.ticks.len() >= 20
    })
    .await;
    assert!(consecutive(&seen.ticks));
    second.kill().unwrap();
    second.wait().unwrap();
}
