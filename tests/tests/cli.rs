//! The command line, run as a user runs it.

use std::path::Path;

use proto::{EvalReport, PanelReport, PolicyFile, ScenarioSpec, TrainSummary};
use serde_json::Value;
use territory_tests::{territory, territory_ok};

fn is_png(path: &Path) -> bool {
    std::fs::read(path)
        .map(|b| b.starts_with(b"\x89PNG\r\n\x1a\n"))
        .unwrap_or(false)
}

#[test]
fn scenario_list_names_the_built_in_scenarios() {
    let out = territory_ok(&["scenario", "list"]);
    assert!(
        out.contains("paper-two-guards") && out.contains("paper-one-guard"),
        "{out}"
    );
    let json: Vec<Value> =
        serde_json::from_str(&territory_ok(&["scenario", "list", "--json"])).unwrap();
    assert!(json.iter().any(|s| s["name"] == "paper-one-guard"));
}

#[test]
fn scenario_show_prints_what_scenario_files_accept() {
    let dir = tempfile::tempdir().unwrap();
    let text = territory_ok(&["scenario", "show", "paper-two-guards"]);
    let spec: ScenarioSpec = serde_json::from_str(&text).unwrap();
    assert_eq!(spec.players.len(), 3);
    assert_eq!(spec.territory.center, [22.0, 8.0]);
    assert_eq!(spec.facl.beta0, 0.05);
    let file = dir.path().join("copy.json");
    std::fs::write(&file, &text).unwrap();
    let from_file: Value = serde_json::from_str(&territory_ok(&[
        "eval",
        "--scenario",
        file.to_str().unwrap(),
    ]))
    .unwrap();
    let from_name: Value =
        serde_json::from_str(&territory_ok(&["eval", "--scenario", "paper-two-guards"])).unwrap();
    assert_eq!(from_file["payoff"], from_name["payoff"]);
    let one: ScenarioSpec =
        serde_json::from_str(&territory_ok(&["scenario", "show", "paper-one-guard"])).unwrap();
    assert_eq!(one.players.len(), 2);
}

#[test]
fn an_edited_scenario_runs_a_different_game() {
    let dir = tempfile::tempdir().unwrap();
    let mut spec: ScenarioSpec =
        serde_json::from_str(&territory_ok(&["scenario", "show", "paper-two-guards"])).unwrap();
    let mut third = spec.players[0].clone();
    third.start.x = 15.0;
    third.start.y = 15.0;
    spec.players.insert(2, third);
    spec.players[3].speed = 1.5;
    let file = dir.path().join("three-guards.json");
    std::fs::write(&file, serde_json::to_string(&spec).unwrap()).unwrap();
    let out: Value = serde_json::from_str(&territory_ok(&[
        "eval",
        "-s",
        file.to_str().unwrap(),
        "--invader",
        "straight",
    ]))
    .unwrap();
    assert_eq!(out["players"].as_array().unwrap().len(), 4);
    assert!(["captured", "reached", "timeout"].contains(&out["outcome"].as_str().unwrap()));
}

#[test]
fn impossible_scenarios_are_refused_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let text = territory_ok(&["scenario", "show", "paper-two-guards"]);
    type Edit = fn(&mut Value);
    let cases: [(&str, Edit); 4] = [
        ("players[1].speed", |v| {
            v["players"][1]["speed"] = (-1.0).into()
        }),
        ("players", |v| {
            v["players"].as_array_mut().unwrap().truncate(2)
        }),
        ("players[2].start", |v| {
            v["players"][2]["start"]["x"] = 40.0.into()
        }),
        ("territory.radius", |v| {
            v["territory"]["radius"] = 0.0.into()
        }),
    ];
    for (field, edit) in cases {
        let mut v: Value = serde_json::from_str(&text).unwrap();
        edit(&mut v);
        let file = dir.path().join("bad.json");
        std::fs::write(&file, v.to_string()).unwrap();
        let out = territory(&["eval", "-s", file.to_str().unwrap()]);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(field), "expected {field} in: {err}");
    }
    // A NaN cannot be written in JSON; a non-numeric heading is refused by the parser.
    let mut v: Value = serde_json::from_str(&text).unwrap();
    v["players"][0]["start"]["heading"] = "NaN".into();
    let file = dir.path().join("nan.json");
    std::fs::write(&file, v.to_string()).unwrap();
    let out = territory(&["eval", "-s", file.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("heading"));
    // An override through --set is validated the same way.
    let out = territory(&["eval", "--set", "dt=-0.01"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("dt"));
    let out = territory(&["eval", "-s", "no-such-scenario"]);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("paper-two-guards"),
        "lists the built-in names"
    );
}

#[test]
fn eval_prints_the_outcome_and_writes_the_trajectory_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("t.csv");
    let png = dir.path().join("t.png");
    let svg = dir.path().join("t.svg");
    let out = territory_ok(&[
        "eval",
        "--trajectory",
        csv.to_str().unwrap(),
        "--plot",
        png.to_str().unwrap(),
    ]);
    let v: Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["outcome"], "captured");
    let payoff = v["payoff"].as_f64().unwrap();
    assert!(
        (payoff - 5.13).abs() < 0.1,
        "optimal play from the test starts: {payoff}"
    );
    assert_eq!(v["optimal_payoff"].as_f64().unwrap(), payoff);
    assert!(v["time"].as_f64().unwrap() > 1.0);
    assert_eq!(v["players"][2]["fate"], "captured");
    let rows = std::fs::read_to_string(&csv).unwrap();
    let mut lines = rows.lines();
    assert_eq!(lines.next(), Some("step,t,slot,role,x,y,heading,active"));
    let steps = v["steps"].as_u64().unwrap() as usize;
    assert_eq!(lines.count(), 3 * (steps + 1));
    assert!(is_png(&png));
    territory_ok(&[
        "eval",
        "--invader",
        "straight",
        "--plot",
        svg.to_str().unwrap(),
    ]);
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    let straight: Value =
        serde_json::from_str(&territory_ok(&["eval", "--invader", "straight"])).unwrap();
    assert!(
        straight["gap_to_optimal"].as_f64().unwrap() > 0.0,
        "the straight invader does worse than optimal"
    );
    let out = territory(&["eval", "--invader", "sideways"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown controller"));
}

#[test]
fn train_writes_curves_policies_plots_and_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    let b = dir.path().join("b");
    let args = |out: &Path, threads: &str| {
        territory_ok(&[
            "train",
            "--trials",
            "3",
            "--epochs",
            "20",
            "--seed",
            "9",
            "--threads",
            threads,
            "--json",
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let summary: TrainSummary = serde_json::from_str(args(&a, "2").trim()).unwrap();
    args(&b, "1");
    assert_eq!(summary.trials, 3);
    assert_eq!(summary.epochs, 20);
    assert_eq!(summary.trial_finals.len(), 3);
    assert!(summary.total_steps > 0);
    assert!((summary.optimal_payoff - 5.13).abs() < 0.1);
    let curve = std::fs::read_to_string(a.join("curve.csv")).unwrap();
    assert_eq!(curve.lines().count(), 21);
    assert!(curve.starts_with("epoch,mean_payoff,stderr,optimal_payoff,trial_0,trial_1,trial_2"));
    assert_eq!(
        curve,
        std::fs::read_to_string(b.join("curve.csv")).unwrap(),
        "same seed, 1 or 2 threads"
    );
    assert!(is_png(&a.join("payoff.png")) && is_png(&a.join("trajectories.png")));
    let file: PolicyFile =
        serde_json::from_str(&std::fs::read_to_string(a.join("policies/trial-00.json")).unwrap())
            .unwrap();
    assert_eq!(file.players.len(), 3);
    assert_eq!(file.players[2].actor.len(), 24010);
    assert_eq!(file.players[0].actor.len(), 490);
    let on_disk: TrainSummary =
        serde_json::from_str(&std::fs::read_to_string(a.join("summary.json")).unwrap()).unwrap();
    assert_eq!(on_disk.final_mean_payoff, summary.final_mean_payoff);
}

#[test]
fn a_learned_policy_loads_in_eval_and_against_fixed_opponents() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    territory_ok(&[
        "train",
        "--trials",
        "1",
        "--epochs",
        "30",
        "--guards",
        "apollonius",
        "--out",
        out.to_str().unwrap(),
    ]);
    let pol = out.join("policies/trial-00.json");
    let file: PolicyFile = serde_json::from_str(&std::fs::read_to_string(&pol).unwrap()).unwrap();
    assert_eq!(
        file.players.len(),
        1,
        "only the learning invader is written"
    );
    let inv = format!("facl:{}", pol.display());
    let v: Value = serde_json::from_str(&territory_ok(&["eval", "--invader", &inv])).unwrap();
    assert_eq!(v["players"][2]["controller"], "facl-frozen");
    // The invader's policy cannot steer a guard.
    let out = territory(&["eval", "--guards", &inv]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no guard policy"));
    // A two-guard invader (5 inputs) does not fit the one-guard game (3 inputs).
    let out = territory(&["eval", "-s", "paper-one-guard", "--invader", &inv]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("does not fit"));
}

#[test]
fn bench_prints_its_figures() {
    let out = territory_ok(&[
        "bench",
        "--quick",
        "--epochs",
        "3",
        "--repeat",
        "1",
        "--scaling-epochs",
        "1",
        "--json",
    ]);
    let f: proto::bench::Figures = serde_json::from_str(out.trim()).unwrap();
    assert!(f.single_core_steps_per_second > 0.0);
    assert!(f.reproduction.is_none(), "--quick skips the reproduction");
    assert_eq!(f.scaling.len(), 11);
}

/// `territory healthcheck` (the image's HEALTHCHECK) passes against a server started with the
/// image's environment, and fails once the server is gone. The image itself is built and run by
/// tests/container.rs; here it binds loopback instead of the image's 0.0.0.0:8080.
#[test]
fn the_healthcheck_passes_on_a_serving_server_and_fails_without_one() {
    use std::process::Command;
    let dir = tempfile::tempdir().unwrap();
    let web = concat!(env!("CARGO_MANIFEST_DIR"), "/../web");
    let mut cmd = Command::new(territory_tests::territory_bin());
    cmd.env("TERRITORY_BIND", "127.0.0.1:0")
        .env("TERRITORY_DATA", dir.path())
        .env("TERRITORY_WEB", web)
        .env("RUST_LOG", "warn");
    let (mut child, url) = territory_tests::spawn_serving(cmd);
    let health = territory_ok(&["healthcheck", "--url", &format!("{url}/health")]);
    assert_eq!(health.trim(), "ok");
    assert!(
        dir.path().join("territory.db").exists(),
        "the data directory holds the database"
    );
    // A server that is not there fails the check.
    let _ = child.kill();
    let _ = child.wait();
    let out = territory(&[
        "healthcheck",
        "--url",
        &format!("{url}/health"),
        "--timeout",
        "1",
    ]);
    assert!(!out.status.success());
}

#[test]
fn eval_takes_a_hand_written_scenario_without_training_regions() {
    // The smallest file a person would write: the arena, the territory and three players with
    // their starts; every other field is the paper's, and no training region is needed.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("mine.json");
    std::fs::write(
        &file,
        r#"{"name": "mine", "players": [
            {"role": "guard", "speed": 1.0, "start": {"x": 5, "y": 5, "heading": 0}},
            {"role": "guard", "speed": 1.0, "start": {"x": 25, "y": 25, "heading": -1.5708}},
            {"role": "invader", "speed": 1.3, "start": {"x": 5, "y": 25, "heading": 0}}]}"#,
    )
    .unwrap();
    let out = territory_ok(&["eval", "--scenario", file.to_str().unwrap()]);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["scenario"], "mine");
    // The paper's test starts: optimal play against optimal play gives its payoff.
    assert!((v["payoff"].as_f64().unwrap() - 5.17).abs() < 0.05, "{v}");
}

#[test]
fn a_bad_or_unreachable_database_stops_the_start_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().to_str().unwrap();
    let run = |db: &str, cmd: &str| {
        let start = std::time::Instant::now();
        let out = territory(&[
            cmd,
            "--bind",
            "127.0.0.1:0",
            "--data",
            data,
            "--database",
            db,
        ]);
        (out, start.elapsed())
    };
    let (out, _) = run("mysql://localhost/x", "serve");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("unsupported database URL") && err.contains("postgres://"),
        "{err}"
    );
    // Nothing listens on port 1: refused at once, not after a hang.
    for cmd in ["serve", "worker"] {
        let (out, took) = run("postgres://territory@127.0.0.1:1/territory", cmd);
        assert!(!out.status.success(), "{cmd}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("cannot open the store") && err.contains("database"),
            "{cmd}: {err}"
        );
        assert!(took < std::time::Duration::from_secs(15), "{cmd}: {took:?}");
    }
}

/// A small run whose two trials give two different guard pairs and two learned invaders.
fn small_run(dir: &Path) -> std::path::PathBuf {
    let out = dir.join("run");
    territory_ok(&[
        "train",
        "--trials",
        "2",
        "--epochs",
        "30",
        "--out",
        out.to_str().unwrap(),
    ]);
    out
}

#[test]
fn eval_over_seeded_starts_is_deterministic_and_its_worst_start_replays() {
    let dir = tempfile::tempdir().unwrap();
    let run = small_run(dir.path());
    let g0 = format!("0=frozen:{}", run.join("policies/trial-00.json").display());
    let g1 = format!("1=frozen:{}", run.join("policies/trial-01.json").display());
    for from in ["regions", "arena"] {
        let args = [
            "eval",
            "--player",
            &g0,
            "--player",
            &g1,
            "--starts",
            "8",
            "--seed",
            "3",
            "--starts-from",
            from,
        ];
        let text = territory_ok(&args);
        assert_eq!(text, territory_ok(&args), "the same seed, the same numbers");
        let r: EvalReport = serde_json::from_str(&text).unwrap();
        assert_eq!((r.n, r.seed, r.starts_from.as_str()), (8, 3, from));
        assert_eq!(r.counted + r.unstoppable.n, 8);
        let o = r.outcomes;
        assert_eq!(o.captured + o.reached + o.mixed + o.timeout, r.counted);
        let (p, q) = (r.mean_payoff.unwrap(), r.mean_optimal_payoff.unwrap());
        assert!((r.ratio.unwrap() - p / q).abs() < 1e-12);
        // The worst start, written as a scenario's starts, replays to the same two payoffs.
        let w = r.worst.unwrap();
        let mut spec: ScenarioSpec =
            serde_json::from_str(&territory_ok(&["scenario", "show", "paper-two-guards"])).unwrap();
        for (p, s) in spec.players.iter_mut().zip(&w.starts) {
            p.start = *s;
        }
        let file = dir.path().join(format!("worst-{from}.json"));
        std::fs::write(&file, serde_json::to_string(&spec).unwrap()).unwrap();
        let one: Value = serde_json::from_str(&territory_ok(&[
            "eval",
            "-s",
            file.to_str().unwrap(),
            "--player",
            &g0,
            "--player",
            &g1,
        ]))
        .unwrap();
        assert_eq!(one["payoff"].as_f64().unwrap(), w.payoff);
        assert_eq!(one["optimal_payoff"].as_f64().unwrap(), w.optimal_payoff);
        assert!(w.payoff / w.optimal_payoff <= p / q + 1e-12 || r.counted == 1);
    }
    let out = territory(&["eval", "--starts", "2", "--plot", "x.png"]);
    assert!(!out.status.success());
}

#[test]
fn the_panel_is_deterministic_and_its_rows_are_evals() {
    let dir = tempfile::tempdir().unwrap();
    let run = small_run(dir.path());
    let guards = format!("frozen:{}", run.join("policies/trial-00.json").display());
    let args = [
        "panel",
        "--guards",
        &guards,
        "--invaders-from",
        run.to_str().unwrap(),
        "--starts",
        "6",
        "--seed",
        "2",
        "--json",
    ];
    let text = territory_ok(&args);
    assert_eq!(text, territory_ok(&args), "the same seed, the same numbers");
    let p: PanelReport = serde_json::from_str(&text).unwrap();
    let names: Vec<&str> = p.rows.iter().map(|r| r.invader.as_str()).collect();
    assert_eq!(names, ["apollonius", "straight", "trial-00", "trial-01"]);
    // Each row's numbers are those of `eval` with that invader, from the test start and N starts.
    let invaders = [
        "apollonius".to_owned(),
        "straight".to_owned(),
        format!("frozen:{}", run.join("policies/trial-00.json").display()),
        format!("frozen:{}", run.join("policies/trial-01.json").display()),
    ];
    let mut ratios = vec![];
    for (row, inv) in p.rows.iter().zip(&invaders) {
        let one: Value = serde_json::from_str(&territory_ok(&[
            "eval",
            "--guards",
            &guards,
            "--invader",
            inv,
        ]))
        .unwrap();
        assert_eq!(one["payoff"].as_f64().unwrap(), row.test.payoff, "{inv}");
        let n: EvalReport = serde_json::from_str(&territory_ok(&[
            "eval",
            "--guards",
            &guards,
            "--invader",
            inv,
            "--starts",
            "6",
            "--seed",
            "2",
        ]))
        .unwrap();
        assert_eq!(Some(&n), row.starts.as_ref(), "{inv}");
        ratios.extend([row.test_ratio, n.ratio].into_iter().flatten());
    }
    assert_eq!(p.robustness, ratios.into_iter().min_by(f64::total_cmp));
    let mut table_args = args.to_vec();
    table_args.pop();
    let table = territory_ok(&table_args);
    assert!(
        table.lines().last().unwrap().starts_with("robustness"),
        "{table}"
    );
    assert!(table.contains("trial-01"), "{table}");
}

#[test]
fn a_bad_node_name_or_public_url_stops_the_start_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().to_str().unwrap();
    for (flag, value, says) in [
        ("--node", "a/b", "node name \"a/b\""),
        ("--node", "n.1", "node name \"n.1\""),
        ("--public-url", "ftp://x", "--public-url \"ftp://x\""),
    ] {
        let out = territory(&[
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--data",
            data,
            flag,
            value,
        ]);
        assert!(!out.status.success(), "{flag} {value}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{flag} {value}: {err}");
    }
}
