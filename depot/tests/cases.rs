//! Alarm cases from stored readings, on both stores: a flat that grows,
//! is turned away by clean passes and comes back.

use serde_json::Value;
use wayside_depot::cases::{CaseRow, list_cases, rebuild_cases};
use wayside_depot::testing::{PgServer, at_time, message_id, store_message, train_report};
use wayside_depot::{StoreUrl, cases_csv, cases_text};

const WHEEL: &str = "218124712173:1:L";

/// One pass a day of the same wagon; its wheel 1:L's peak each day.
fn passes() -> Vec<Value> {
    let peaks = [
        66.0, 220.0, 370.0, 66.0, 67.0, 65.0, 66.0, 64.0, 66.0, 410.0,
    ];
    peaks
        .iter()
        .enumerate()
        .map(|(d, peak)| {
            let start = format!("2026-11-{:02}T08:00:00Z", d + 1);
            let mut r = at_time(train_report(2), &message_id(0x0c, d as u64), &start, 40);
            r["pass_id"] = Value::from(message_id(0x0d, d as u64));
            // axles[1] is axle 1 of the wagon (B end leading), wheels[1]
            // its left wheel.
            r["axles"][1]["wheels"][1]["peak_kn"] = Value::from(*peak);
            r
        })
        .collect()
}

fn cases_of(store: &StoreUrl, reverse: bool) -> Vec<CaseRow> {
    let mut p = passes();
    if reverse {
        p.reverse();
    }
    for r in &p {
        assert!(store_message(store, "wayside/K12/pass", r));
    }
    // Folded as each report was stored ...
    let stored = list_cases(store, false, None, None).expect("list");
    let r = rebuild_cases(store).expect("rebuild");
    assert_eq!((r.subjects, r.cases, r.open), (1, 2, 1));
    // ... as a rebuild from the whole history folds them.
    let rebuilt = list_cases(store, false, None, None).expect("list");
    assert_eq!(stored, rebuilt, "reverse: {reverse}");
    rebuilt
}

#[test]
fn a_growing_flat_opens_escalates_closes_and_returns_alike_on_both_stores() {
    let dir = tempfile::tempdir().expect("tmp");
    let lite = cases_of(&StoreUrl::from(dir.path().join("depot.db")), false);
    assert_eq!(lite.len(), 2);
    let (back, first) = (&lite[0], &lite[1]);
    assert_eq!(first.subject, WHEEL);
    assert_eq!(first.kind, "wheel_impact");
    assert_eq!((first.level, first.level_name.as_str()), (2, "maintenance"));
    assert_eq!(first.counts, [2, 1, 0]);
    assert_eq!(first.close_reason.as_deref(), Some("clean_passes"));
    assert_eq!(first.max_value, Some(370.0));
    assert_eq!((back.state.as_str(), back.level), ("open", 3));
    assert_eq!(back.vehicle_number, "218124712173");
    // Arrived newest first on PostgreSQL: the same cases.
    let pg = PgServer::start();
    assert_eq!(cases_of(&pg.store(), true), lite);
    let open = list_cases(pg.store(), true, None, Some("218124712173")).expect("open ones");
    assert_eq!(open.len(), 1);
    let text = cases_text(&lite);
    assert!(
        text.contains("clean passes") && text.contains("maintenance"),
        "{text}"
    );
    let csv = cases_csv(&lite);
    assert_eq!(csv.lines().count(), 3);
    assert!(
        csv.lines()
            .nth(2)
            .is_some_and(|l| l.contains(",clean_passes,2,1,0,")),
        "{csv}"
    );
}

#[test]
fn a_case_is_acknowledged_then_closed_by_a_repair_that_a_rebuild_keeps() {
    use wayside_depot::cases::{Act, ActError, ActionKind, act_on_case};
    let dir = tempfile::tempdir().expect("tmp");
    let store = StoreUrl::from(dir.path().join("depot.db"));
    let cases = cases_of(&store, false);
    let open = cases[0].case_id.clone();
    let act = |kind: ActionKind, day: u32| Act {
        case_id: open.clone(),
        who: "controller 3".into(),
        kind,
        comment: None,
        time_ns: wayside_depot::cases::parse_time(&format!("2026-11-{day:02}T12:00:00Z"))
            .expect("a time"),
        recorded_ns: wayside_depot::cases::parse_time("2026-12-24T00:00:00Z").expect("now"),
    };
    let c = act_on_case(&store, &act(ActionKind::Acknowledge, 10)).expect("ack");
    assert_eq!((c.acknowledged_level, c.state.as_str()), (Some(3), "open"));
    let c =
        act_on_case(&store, &act(ActionKind::Repair("wheel_turning".into()), 11)).expect("repair");
    assert_eq!(
        (c.state.as_str(), c.close_reason.as_deref()),
        ("closed", Some("repair"))
    );
    assert_eq!(c.case_id, open, "a case keeps its ID through its life");
    match act_on_case(&store, &act(ActionKind::Acknowledge, 12)) {
        Err(ActError::Closed(id)) => assert_eq!(id, open),
        other => panic!("acknowledged a closed case: {other:?}"),
    }
    let mut none = act(ActionKind::Close, 12);
    none.case_id = "wheel_impact:nothing:0".into();
    // Actions dated before the case opened, or ahead of the clock, and a
    // repair that does not end the case, are refused.
    let others = cases_of(&StoreUrl::from(dir.path().join("other.db")), false);
    let mut early = act(ActionKind::Acknowledge, 1);
    early.case_id = others[0].case_id.clone();
    assert!(matches!(
        act_on_case(dir.path().join("other.db"), &early),
        Err(ActError::Time { .. })
    ));
    let mut ahead = act(ActionKind::Acknowledge, 28);
    ahead.case_id = others[0].case_id.clone();
    ahead.recorded_ns = ahead.time_ns - 3_600_000_000_000;
    assert!(matches!(
        act_on_case(dir.path().join("other.db"), &ahead),
        Err(ActError::Time { .. })
    ));
    let mut bearing = act(ActionKind::Repair("bearing_change".into()), 11);
    bearing.case_id = others[0].case_id.clone();
    assert!(matches!(
        act_on_case(dir.path().join("other.db"), &bearing),
        Err(ActError::RepairDoesNotApply { .. })
    ));
    assert!(matches!(
        act_on_case(&store, &none),
        Err(ActError::NoSuchCase(_))
    ));
    // The actions are history: folding again keeps their effect.
    rebuild_cases(&store).expect("rebuild");
    let after = list_cases(&store, false, None, None).expect("list");
    assert_eq!(after[0].close_reason.as_deref(), Some("repair"));
    assert_eq!(after[0].acknowledged_level, Some(3));
    assert!(
        list_cases(&store, true, None, None)
            .expect("open")
            .is_empty()
    );
}

/// A box 70 K above ambient is below every absolute limit, but 58 K
/// hotter than the other box of its axle: a maintenance case, at ingest.
#[test]
fn a_box_much_hotter_than_its_axles_other_is_a_case_on_both_stores() {
    let pg = PgServer::start();
    let dir = tempfile::tempdir().expect("tmp");
    let mut r = train_report(2);
    // axles[0] is the wagon's axle 2: wheels[0] its right wheel.
    r["axles"][0]["wheels"][0]["box_above_ambient_k"] = Value::from(70.0);
    for store in [StoreUrl::from(dir.path().join("depot.db")), pg.store()] {
        assert!(store_message(&store, "wayside/K12/pass", &r));
        let cases = list_cases(&store, true, None, None).expect("list");
        assert_eq!(cases.len(), 1, "{store}: {cases:?}");
        assert_eq!(cases[0].kind, "hot_bearing");
        assert_eq!(cases[0].subject, "218124712173:2:R");
        assert_eq!(cases[0].level, 2);
        assert_eq!(cases[0].max_value, Some(70.0));
    }
}

/// Limits loaded into the store judge every wheel from then on, for the
/// consumer and the commands alike: with wagons' advisory impact at
/// 250 kN, the 220 kN pass is clean and the case opens at 370 kN.
#[test]
fn limits_loaded_into_the_store_fold_the_cases_again_on_both_stores() {
    use wayside_depot::cases::{limits_text, load_limits};
    let text = "[[profile]]\nname = \"wagons\"\nclass = \"wagon\"\nimpact_peak_kn = [250.0, 356.0, 400.0]\n";
    let pg = PgServer::start();
    let dir = tempfile::tempdir().expect("tmp");
    for store in [StoreUrl::from(dir.path().join("depot.db")), pg.store()] {
        cases_of(&store, false);
        let r = load_limits(&store, text, std::path::Path::new("limits.toml")).expect("load");
        assert_eq!((r.subjects, r.cases, r.open), (1, 2, 1));
        let cases = list_cases(&store, false, None, None).expect("list");
        assert_eq!(
            cases[1].counts,
            [1, 1, 0],
            "{store}: 220 kN is clean for a wagon now"
        );
        assert_eq!(cases[1].opened_ns, cases[1].first_exceedance_ns);
        assert_eq!(limits_text(&store).expect("show").as_deref(), Some(text));
        // A report stored after the load is judged by it too.
        let mut late = at_time(
            train_report(2),
            &message_id(0x0e, 1),
            "2026-12-01T08:00:00Z",
            40,
        );
        late["pass_id"] = Value::from(message_id(0x0f, 1));
        late["axles"][0]["wheels"][0]["peak_kn"] = Value::from(240.0);
        assert!(store_message(&store, "wayside/K12/pass", &late));
        assert_eq!(
            list_cases(&store, false, None, None).expect("list").len(),
            2,
            "240 kN opens nothing for a wagon"
        );
        // Limits above every reading leave no case behind.
        let high = "[default]\nimpact_peak_kn = [1000.0, 1100.0, 1200.0]\n";
        load_limits(&store, high, std::path::Path::new("high.toml")).expect("load");
        assert!(
            list_cases(&store, false, None, None)
                .expect("list")
                .is_empty(),
            "{store}"
        );
    }
}

/// A box warming pass by pass, stored as it comes: its case opens as a
/// trend (level 1) while no reading has reached 94.4 K.
#[test]
fn a_warming_box_opens_a_trend_case_as_its_reports_are_stored() {
    let dir = tempfile::tempdir().expect("tmp");
    let store = StoreUrl::from(dir.path().join("depot.db"));
    let boxes = [24.0, 25.0, 27.0, 31.0, 36.0, 43.0, 51.0, 60.0, 70.0, 81.0];
    for (i, b) in boxes.iter().enumerate() {
        let start = format!("2026-11-0{}T{:02}:00:00Z", 1 + i / 3, (i % 3) * 8);
        let mut r = at_time(train_report(2), &message_id(0x7b, i as u64), &start, 40);
        r["pass_id"] = Value::from(message_id(0x7c, i as u64));
        r["axles"][1]["wheels"][1]["box_above_ambient_k"] = Value::from(*b);
        // The other box of the axle warms too, less (no differential).
        r["axles"][1]["wheels"][0]["box_above_ambient_k"] = Value::from(b * 0.6);
        assert!(store_message(&store, "wayside/K12/pass", &r));
    }
    let cases = list_cases(
        &store,
        true,
        Some(wayside_depot::cases::CaseKind::HotBearing),
        None,
    )
    .expect("list");
    assert_eq!(cases.len(), 1, "{cases:?}");
    assert_eq!((cases[0].subject.as_str(), cases[0].level), (WHEEL, 1));
    assert!(cases[0].max_value.is_some_and(|m| m < 94.4));
}

/// Twenty trains of four named wagons, each over sites S0, S1 and S2 an
/// hour apart; S1 weighs 2 % heavy. From the traffic alone: S1 flagged,
/// its bias 2 %, on both stores, and on the command line.
#[test]
fn a_site_weighing_heavy_is_flagged_from_traffic_on_both_stores() {
    use wayside_depot::cases::site_health;
    use wayside_depot::testing::site_train;
    let pg = PgServer::start();
    let dir = tempfile::tempdir().expect("tmp");
    let lite = StoreUrl::from(dir.path().join("depot.db"));
    for store in [&lite, &pg.store()] {
        for t in 0..20u64 {
            for s in 0..3u64 {
                let site = format!("S{s}");
                let mut r = site_train(&site, s, t, 4, t * 4);
                let start = format!("2026-12-01T{:02}:{:02}:00Z", s * 2 + t / 10, (t % 10) * 5);
                r = at_time(r, &message_id(s, t), &start, 40);
                for v in 0..4 {
                    let load =
                        (200.0 + 10.0 * (t * 4 + v) as f64) * if s == 1 { 1.02 } else { 1.0 };
                    r["vehicles"][v as usize]["load_kn"] = Value::from(load);
                }
                assert!(store_message(store, &format!("wayside/{site}/pass"), &r));
            }
        }
        let since = wayside_depot::cases::parse_time("2026-12-01T00:00:00Z").expect("t");
        let h = site_health(store, since, since + 86_400_000_000_000).expect("health");
        assert_eq!(h.len(), 3, "{store}: {h:?}");
        let s1 = h.iter().find(|b| b.site_id == "S1").expect("S1");
        assert!((s1.bias_percent - 2.0).abs() < 0.05, "{store}: {h:?}");
        assert!(
            s1.flagged && h.iter().filter(|b| b.flagged).count() == 1,
            "{store}: {h:?}"
        );
        assert_eq!((s1.pairs, s1.vehicles), (80, 80));
    }
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_wayside-depot"))
        .args([
            "sites",
            "health",
            "--until",
            "2026-12-02T00:00:00Z",
            "--store",
        ])
        .arg(dir.path().join("depot.db"))
        .output()
        .expect("run wayside-depot");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && text.contains("FLAGGED"), "{text}");
    assert!(
        text.lines()
            .any(|l| l.starts_with("S1") && l.contains("+2.00")),
        "{text}"
    );
}

/// Ten passes of a wagon before lubrication, ten after: the leading
/// wheel's Q/P drop of 0.18 shows in the subtraction, alike on both
/// stores and on the command line.
#[test]
fn the_temporal_subtraction_shows_the_qp_drop_on_both_stores() {
    use wayside_depot::cases::{parse_time, site_subtract};
    let pg = PgServer::start();
    let dir = tempfile::tempdir().expect("tmp");
    let lite = StoreUrl::from(dir.path().join("depot.db"));
    for store in [&lite, &pg.store()] {
        for d in 0..20u64 {
            let start = format!("2026-11-{:02}T08:00:00Z", d + 1);
            let mut r = at_time(train_report(2), &message_id(0x51, d), &start, 40);
            r["pass_id"] = Value::from(message_id(0x52, d));
            r["site_id"] = Value::from("C01");
            // axles[1] is axle 1 of the wagon, the second over the site
            // (the wagon runs B end first); wheels[0] its right wheel, on
            // rail A.
            let qp = if d < 10 { 0.50 } else { 0.32 } + 0.01 * (d % 3) as f64;
            r["axles"][1]["wheels"][0]["derailment_coefficient"] = Value::from(qp);
            assert!(store_message(store, "wayside/C01/pass", &r));
        }
        let t = |s: &str| parse_time(s).expect("time");
        let a = (t("2026-11-01T00:00:00Z"), t("2026-11-11T00:00:00Z"));
        let b = (t("2026-11-11T00:00:00Z"), t("2026-11-21T00:00:00Z"));
        let d = site_subtract(store, "C01", a, b).expect("subtract");
        assert_eq!(d.len(), 4, "{store}: two axles on two rails");
        assert_eq!(
            (d[0].rail.as_str(), d[0].running_axle),
            ("A", Some(2)),
            "{d:?}"
        );
        assert!((d[0].difference + 0.18).abs() < 0.01, "{d:?}");
        assert_eq!((d[0].n_a, d[0].n_b), (10, 10));
        assert!(d[1..].iter().all(|g| g.difference.abs() < 1e-9), "{d:?}");
    }
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_wayside-depot"))
        .args(["sites", "subtract", "--site", "C01"])
        .args(["--a", "2026-11-01T00:00:00Z..2026-11-11T00:00:00Z"])
        .args([
            "--b",
            "2026-11-11T00:00:00Z..2026-11-21T00:00:00Z",
            "--csv",
            "--store",
        ])
        .arg(dir.path().join("depot.db"))
        .output()
        .expect("run wayside-depot");
    let csv = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && csv.lines().count() == 5, "{csv}");
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_wayside-depot"))
        .args([
            "sites",
            "subtract",
            "--site",
            "C01",
            "--a",
            "yesterday",
            "--b",
            "today",
            "--store",
        ])
        .arg(dir.path().join("depot.db"))
        .output()
        .expect("run wayside-depot");
    assert_eq!(bad.status.code(), Some(2));
}

/// A wagon loaded 12 % to one side: an imbalance case on the wagon at
/// ingest, closed after five even passes, then by a recorded load
/// correction when it comes back; on both stores.
#[test]
fn an_imbalanced_wagon_is_a_case_on_the_vehicle_on_both_stores() {
    use wayside_depot::cases::{Act, ActionKind, CaseKind, act_on_case, parse_time};
    let pg = PgServer::start();
    let dir = tempfile::tempdir().expect("tmp");
    let imbalance = [12.0, 11.0, 2.0, 1.5, 2.5, 1.0, 2.0, 13.0];
    for store in [StoreUrl::from(dir.path().join("depot.db")), pg.store()] {
        for (d, i) in imbalance.iter().enumerate() {
            let start = format!("2026-11-{:02}T08:00:00Z", d + 1);
            let mut r = at_time(train_report(2), &message_id(0x1b, d as u64), &start, 40);
            r["pass_id"] = Value::from(message_id(0x1c, d as u64));
            r["vehicles"][0]["imbalance_percent"] = Value::from(*i);
            assert!(store_message(&store, "wayside/K12/pass", &r));
        }
        let cases = list_cases(&store, false, Some(CaseKind::Imbalance), None).expect("list");
        assert_eq!(cases.len(), 2, "{store}: {cases:?}");
        let (back, first) = (&cases[0], &cases[1]);
        assert_eq!((first.subject.as_str(), first.level), ("218124712173", 2));
        assert_eq!(first.counts, [2, 2, 0]);
        assert_eq!(first.close_reason.as_deref(), Some("clean_passes"));
        assert_eq!(back.state, "open");
        let fixed = Act {
            case_id: back.case_id.clone(),
            who: "yard 2".into(),
            kind: ActionKind::Repair("load_corrected".into()),
            comment: None,
            time_ns: parse_time("2026-11-09T10:00:00Z").expect("t"),
            recorded_ns: parse_time("2026-12-24T00:00:00Z").expect("t"),
        };
        let c = act_on_case(&store, &fixed).expect("repair");
        assert_eq!(c.close_reason.as_deref(), Some("repair"));
        // A rebuild folds the vehicle the same way.
        rebuild_cases(&store).expect("rebuild");
        let again = list_cases(&store, false, Some(CaseKind::Imbalance), None).expect("list");
        assert_eq!(again[0].close_reason.as_deref(), Some("repair"), "{store}");
        assert_eq!(again.len(), 2);
    }
}
