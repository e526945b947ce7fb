//! `wayside-depot` on the command line.

use std::process::Command;

#[test]
fn help_lists_the_depot_commands() {
    let out = Command::new(env!("CARGO_BIN_EXE_wayside-depot"))
        .arg("--help")
        .output()
        .expect("run wayside-depot");
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for command in [
        "consume", "report", "waveform", "wheel", "vehicle", "peaks", "prune",
    ] {
        assert!(text.contains(command), "{command} missing from:\n{text}");
    }
}

#[test]
fn help_names_both_stores_and_the_shared_group() {
    let out = Command::new(env!("CARGO_BIN_EXE_wayside-depot"))
        .args(["consume", "--help"])
        .output()
        .expect("run wayside-depot");
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for what in ["sqlite:PATH", "postgres://", "--share", "--mqtt-version"] {
        assert!(text.contains(what), "{what} missing from:\n{text}");
    }
}

#[test]
fn a_store_of_no_known_engine_is_a_usage_error_naming_it() {
    let out = Command::new(env!("CARGO_BIN_EXE_wayside-depot"))
        .args(["report", "--store", "mysql://db/depot"])
        .output()
        .expect("run wayside-depot");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("mysql://db/depot") && err.contains("postgres://"),
        "{err}"
    );
}

#[test]
fn a_share_group_is_one_topic_level() {
    let out = Command::new(env!("CARGO_BIN_EXE_wayside-depot"))
        .args([
            "consume",
            "--broker",
            "mqtt://127.0.0.1:9",
            "--db",
            "x.db",
            "--share",
            "a/b",
        ])
        .output()
        .expect("run wayside-depot");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a group name"));
}

#[test]
fn a_report_of_a_missing_database_names_it_and_fails() {
    let dir = tempfile::tempdir().expect("tmp");
    let db = dir.path().join("none.db");
    let out = Command::new(env!("CARGO_BIN_EXE_wayside-depot"))
        .args(["report", "--db"])
        .arg(&db)
        .output()
        .expect("run wayside-depot");
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&db.display().to_string()), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(!db.exists(), "a report must not create the database");
}

/// `wayside-depot peaks` on a pass whose waveform shows only rail A's
/// wheels, 63.5 kN against the report's 66 kN.
#[test]
fn peaks_are_set_beside_the_reports_and_judged_by_the_tolerance() {
    use wayside_depot::testing::{store_message, store_waveform_file, train_report, waveform};
    let dir = tempfile::tempdir().expect("tmp");
    let db = dir.path().join("depot.db");
    let report = train_report(2);
    let run = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_wayside-depot"))
            .args(["peaks", "--db"])
            .arg(&db)
            .args([
                "--site",
                "K12",
                "--pass",
                report["pass_id"].as_str().expect("pass"),
            ])
            .args(extra)
            .output()
            .expect("run wayside-depot")
    };
    assert!(store_message(&db, "wayside/K12/pass", &report));
    let out = run(&[]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no waveform of pass 0190a000-0000-7000-8000-0000000000fe from site K12"),
        "{err}"
    );
    // The bridge's sample of 64 kN (zero 0.5) is at the axles' time.
    assert!(store_waveform_file(
        &db,
        &waveform(1_767_225_601_499_500_000)
    ));
    let out = run(&["--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let check: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(check["wheels"].as_array().map(Vec::len), Some(4));
    assert_eq!(check["wheels"][0]["recomputed_peak_kn"], 63.5);
    assert!(
        check["wheels"][1]["recomputed_peak_kn"].is_null(),
        "no bridge on rail B"
    );
    assert_eq!(check["not_found"], 2);
    let out = run(&["--tolerance", "0.05"]);
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("worst difference 3.788 %, 2 reported peaks not found"),
        "{text}"
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("2 peaks not found"), "{err}");
}

/// `wayside-depot cases rebuild` then `cases list`: a wheel past 200 kN
/// is one open advisory case, in text and CSV.
#[test]
fn cases_are_rebuilt_and_listed_from_the_command_line() {
    use wayside_depot::testing::{store_message, train_report};
    let dir = tempfile::tempdir().expect("tmp");
    let db = dir.path().join("depot.db");
    let mut r = train_report(2);
    r["axles"][0]["wheels"][0]["peak_kn"] = serde_json::json!(230.0);
    assert!(store_message(&db, "wayside/K12/pass", &r));
    let run = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_wayside-depot"))
            .args(args)
            .arg("--store")
            .arg(&db)
            .output()
            .expect("run wayside-depot");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    assert_eq!(
        run(&["cases", "rebuild"]),
        "1 wheels folded again: 1 cases, 1 open\n"
    );
    let text = run(&["cases", "list"]);
    assert!(
        text.contains("218124712173:2:R") && text.contains("advisory"),
        "{text}"
    );
    let csv = run(&["cases", "list", "--csv", "--kind", "wheel_impact"]);
    assert_eq!(csv.lines().count(), 2, "{csv}");
    assert_eq!(
        run(&["cases", "list", "--kind", "hot_bearing"]),
        "no cases\n"
    );
    let id = csv
        .lines()
        .nth(1)
        .and_then(|l| l.split(',').next())
        .expect("an ID")
        .to_string();
    let shown = run(&["cases", "show", "--id", &id]);
    assert!(
        shown.contains("events:") && shown.contains("opened"),
        "{shown}"
    );
    assert!(
        shown.contains("readings (1):") && shown.contains("230.00 kN"),
        "{shown}"
    );
    let json = run(&["cases", "show", "--id", &id, "--json"]);
    let v: serde_json::Value = serde_json::from_str(&json).expect("JSON");
    assert_eq!(v["events"][0]["what"], "opened");
    let missing = Command::new(env!("CARGO_BIN_EXE_wayside-depot"))
        .args(["cases", "show", "--id", "wheel_impact:none:0", "--store"])
        .arg(&db)
        .output()
        .expect("run wayside-depot");
    assert_eq!(missing.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("no case"));
    // The fixture's pass is dated 2026-01-01T00:00:01Z; act after it.
    let when = ["--time", "2026-01-02T09:00:00Z"];
    let acked = run(&[
        &["cases", "ack", "--id", &id, "--who", "controller 3"][..],
        &when,
    ]
    .concat());
    assert!(acked.contains(&id), "{acked}");
    let closed = run(&[
        &[
            "cases",
            "close",
            "--id",
            &id,
            "--who",
            "controller 3",
            "--reason",
            "wheel seen, sound",
        ][..],
        &when,
    ]
    .concat());
    assert!(closed.contains("manual"), "{closed}");
    assert_eq!(run(&["cases", "list"]), "no cases\n", "none open");
}

#[test]
fn limits_are_loaded_and_shown_and_a_bad_file_is_refused_by_name() {
    let dir = tempfile::tempdir().expect("tmp");
    let db = dir.path().join("depot.db");
    assert!(wayside_depot::testing::store_message(
        &db,
        "wayside/K12/pass",
        &wayside_depot::testing::train_report(2)
    ));
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_wayside-depot"))
            .args(args)
            .arg("--store")
            .arg(&db)
            .output()
            .expect("run wayside-depot")
    };
    let show = run(&["limits", "show"]);
    assert_eq!(
        String::from_utf8_lossy(&show.stdout),
        "the built-in limits (no limits file loaded)\n"
    );
    let good = dir.path().join("limits.toml");
    std::fs::write(&good, "[default]\nclean_passes_to_close = 3\n").expect("write");
    let out = run(&["limits", "load", good.to_str().expect("utf-8")]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        String::from_utf8_lossy(&run(&["limits", "show"]).stdout),
        "[default]\nclean_passes_to_close = 3\n"
    );
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[default]\nqp = [0.9, 0.5]\n").expect("write");
    let out = run(&["limits", "load", bad.to_str().expect("utf-8")]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.toml") && err.contains("rise") && !err.contains("panicked"),
        "{err}"
    );
}
