//! Condition monitoring against the fleet simulator's truth (issue #26):
//! a month of a network of 8 sites and 212 named vehicles, one of each
//! degradation injected, stored report by report as the consumer stores
//! them, on SQLite and on PostgreSQL. Every defect must open the right
//! case on the right wheel, bearing or vehicle, no healthy vehicle any;
//! the bearing's trend must open before its absolute limit trips, the
//! flat's crossing be predicted a week ahead, the drifting site be
//! flagged and the lubrication show in the temporal subtraction.

use std::collections::BTreeSet;

use wayside_depot::StoreUrl;
use wayside_depot::cases::{CaseKind, CaseRow, list_cases, load_limits};
use wayside_depot::testing::{ConsumerProcess, Ingest, Mosquitto, PgServer, publish};
use wayside_sim_rig::fleet::{FleetPlan, FleetTruth, generate};

mod feed;

use feed::{
    DAY, Seen, defect, false_cases, feed, first, health, lubrication, one_percent_day, plan,
    prediction_error_days, scenario,
};

/// Every injected defect's case, on its wheel, bearing or vehicle, and
/// none on a healthy vehicle.
fn check_cases(store: &StoreUrl, truth: &FleetTruth, seen: &Seen) -> Vec<CaseRow> {
    let all = list_cases(store, false, None, None).expect("cases");
    let unexplained = false_cases(&all, truth);
    assert!(
        unexplained.is_empty(),
        "{store}: cases no defect explains: {unexplained:#?}"
    );
    let of = |kind: CaseKind, vehicle: &str| -> Vec<&CaseRow> {
        all.iter()
            .filter(|c| c.kind == kind.as_str() && c.vehicle_number == vehicle)
            .collect()
    };
    // The flat: cases on its wheel only, the first opened by the first
    // reading past 200 kN. While the flat is young, empty runs read under
    // the limit and five clean passes close a case, which the next loaded
    // run opens again; the last goes past 356 kN and is closed by the
    // wheel change.
    let flat = defect(truth, "flat");
    let c = of(CaseKind::WheelImpact, &flat.vehicle_number);
    assert!(
        !c.is_empty()
            && c.iter()
                .all(|c| Some(&c.subject) == flat.wheel_key.as_ref()),
        "{store}: {c:#?}"
    );
    let opened = first(flat, |r| r.1 >= 200.0);
    let earliest = c.iter().map(|c| c.opened_ns).min().expect("a case");
    assert!((earliest - opened).abs() < 1_000_000, "{store}: {c:#?}");
    let last = c.iter().max_by_key(|c| c.opened_ns).expect("a case");
    assert!(last.level >= 2 && last.counts[1] > 0, "{store}: {last:#?}");
    assert_eq!(
        (
            last.state.as_str(),
            last.close_reason.as_deref(),
            last.closed_ns
        ),
        ("closed", Some("repair"), flat.until_ns)
    );
    // The bearing: a trend case before any reading reaches 94.4 K, which
    // then escalates, closed by the bearing change.
    let bearing = defect(truth, "warm_bearing");
    let c = of(CaseKind::HotBearing, &bearing.vehicle_number);
    assert_eq!(c.len(), 1, "{store}: {c:#?}");
    assert_eq!(Some(&c[0].subject), bearing.wheel_key.as_ref());
    let tripped = first(bearing, |r| r.2 >= 94.4);
    assert!(c[0].opened_ns < tripped, "{store}: {c:#?}");
    assert!(c[0].level >= 2, "{store}: {c:#?}");
    assert_eq!(
        (c[0].close_reason.as_deref(), c[0].closed_ns),
        (Some("repair"), bearing.until_ns)
    );
    // The overloaded wagon: its wheels' load cases, by the wagons' profile,
    // still open.
    let overload = defect(truth, "overload");
    let c = of(CaseKind::Overload, &overload.vehicle_number);
    assert!(
        c.iter().filter(|c| c.state == "open").count() >= 4,
        "{store}: {c:#?}"
    );
    // The imbalanced wagon: its case closed by clean passes after the
    // load was put right.
    let imbalance = defect(truth, "imbalance");
    let c = of(CaseKind::Imbalance, &imbalance.vehicle_number);
    assert_eq!(c.len(), 1, "{store}: {c:#?}");
    assert_eq!(c[0].level, 2);
    assert_eq!(c[0].close_reason.as_deref(), Some("clean_passes"));
    let put_right = imbalance.until_ns.expect("put right");
    assert!(
        c[0].closed_ns
            .is_some_and(|t| t > put_right && t < put_right + 3 * DAY),
        "{store}: {c:#?}"
    );
    // The stiff bogie: high Q/P at the curve on the flanging wheels of
    // that bogie, open when it is repaired (a case of a wheel that read
    // clean at the curve five times in a row may have closed before), and
    // none after.
    let bogie = defect(truth, "stiff_bogie");
    let c = of(CaseKind::HighQp, &bogie.vehicle_number);
    let repaired = c
        .iter()
        .filter(|c| c.close_reason.as_deref() == Some("repair") && c.closed_ns == bogie.until_ns)
        .count();
    assert!(repaired >= 1, "{store}: {c:#?}");
    assert!(
        c.iter()
            .all(|c| c.opened_ns < bogie.until_ns.expect("repaired")),
        "{store}: {c:#?}"
    );
    assert_eq!(
        seen.repairs.len(),
        2 + repaired,
        "{store}: repairs recorded"
    );
    all
}

/// The flat's predicted crossing of 356 kN, a week ahead of the
/// simulated one, within 20 % of the week. Returns the error in days.
fn check_prediction(store: &StoreUrl, truth: &FleetTruth, seen: &Seen) -> f64 {
    let error = prediction_error_days(truth, seen).unwrap_or_else(|| {
        panic!(
            "{store}: no prediction a week ahead: {:#?}",
            seen.flat_ahead
        )
    });
    assert!(
        error.abs() <= 0.2 * 7.0,
        "{store}: {error:+.2} d: {:#?}",
        seen.flat_ahead
    );
    error
}

/// Site health each day from the last 24 h of traffic: the drifting site
/// is flagged within 3 days of its drift passing 1 %, with its bias
/// within 0.5 % of the truth, and no other site ever is. Returns the
/// day of the first flag and the largest error.
fn check_health(store: &StoreUrl, truth: &FleetTruth, plan: &FleetPlan) -> (f64, f64) {
    let drift = &plan.drifts[0];
    let mut flagged = None;
    let mut worst: f64 = 0.0;
    for h in health(store, truth, plan) {
        let d = h.day;
        assert!(
            h.others_flagged.is_empty(),
            "{store}: day {d}: {:?}",
            h.others_flagged
        );
        let e = h.drifting.expect("the drifting site");
        assert!(e.pairs >= 50, "{store}: day {d}: {e:?}");
        let error = e.bias_percent - h.true_percent;
        assert!(
            error.abs() <= 0.5,
            "{store}: day {d}: {e:?} against {:.2} %",
            h.true_percent
        );
        worst = worst.max(error.abs());
        if e.flagged && flagged.is_none() {
            flagged = Some(f64::from(d));
        }
    }
    let day = flagged.unwrap_or_else(|| panic!("{store}: {} never flagged", drift.site));
    let one_percent = one_percent_day(plan);
    assert!(
        day > drift.from_day && day <= one_percent + 3.0,
        "{store}: flagged on day {day}, the drift passed 1 % on day {one_percent}"
    );
    (day, worst)
}

/// The lubrication's Q/P drop at the curve in the temporal subtraction,
/// within 0.05 of the noiseless truth, for the flanging axle on the
/// outer rail in each direction. Returns (measured, true) per direction.
fn check_lubrication(store: &StoreUrl, truth: &FleetTruth, plan: &FleetPlan) -> Vec<(f64, f64)> {
    let groups = lubrication(store, truth, plan);
    assert_eq!(groups.len(), 2, "both directions: {groups:?}");
    groups
        .into_iter()
        .map(|(class, direction, measured, truth_drop)| {
            let m = measured.unwrap_or_else(|| panic!("{store}: no group {class} {direction}"));
            assert!(
                (m - truth_drop).abs() <= 0.05,
                "{store}: {class} {direction}: {m:+.3} against {truth_drop:+.3}"
            );
            assert!(truth_drop < -0.1, "the plan's lubrication lowers Q/P");
            (m, truth_drop)
        })
        .collect()
}

/// `wayside-depot sites qp` at the curve, on the flanging axle on the
/// outer rail: each day's mean within 0.03 of the noiseless truth, the
/// drop on the day the lubrication starts.
fn check_daily_qp(db: &std::path::Path, truth: &FleetTruth, plan: &FleetPlan) {
    let lube = &plan.lubrications[0];
    let from = lube.from_day as u32;
    let at = |d: u32| wayside_types::units::format_rfc3339_utc(truth.start_ns + i64::from(d) * DAY);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_wayside-depot"))
        .args([
            "sites", "qp", "--site", &lube.site, "--rail", "A", "--axle", "1",
        ])
        .args([
            "--period",
            &format!("{}..{}", at(from - 4), at(from + 4)),
            "--csv",
        ])
        .arg("--store")
        .arg(db)
        .output()
        .expect("run wayside-depot");
    let csv = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{csv} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut rows = 0;
    for line in csv.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let day = f[0];
        let d = (from - 4..from + 4)
            .find(|d| at(*d).starts_with(day))
            .expect("a day of the period");
        let truth_day = truth
            .curve_qp
            .iter()
            .find(|q| q.day == d && q.class == f[1] && q.direction == f[2])
            .expect("the truth of the day");
        let mean: f64 = f[6].parse().expect("a mean");
        let expected = truth_day.sum / truth_day.n as f64;
        assert!(
            (mean - expected).abs() < 0.03,
            "{line}: truth {expected:.3}"
        );
        assert_eq!(
            expected < 0.25,
            d >= from,
            "{line}: lubricated from day {from}"
        );
        rows += 1;
    }
    assert_eq!(rows, 8 * 2, "eight days, two directions: {csv}");
}

fn check_all(store: &StoreUrl, truth: &FleetTruth, plan: &FleetPlan, seen: &Seen) -> Vec<CaseRow> {
    let cases = check_cases(store, truth, seen);
    let error = check_prediction(store, truth, seen);
    let (flag_day, worst) = check_health(store, truth, plan);
    let lube = check_lubrication(store, truth, plan);
    let bearing = defect(truth, "warm_bearing");
    let trend = cases
        .iter()
        .find(|c| Some(&c.subject) == bearing.wheel_key.as_ref())
        .expect("the bearing's case");
    let tripped = first(bearing, |r| r.2 >= 94.4);
    let ahead = bearing
        .readings
        .iter()
        .filter(|r| r.0 >= trend.opened_ns && r.0 < tripped)
        .count();
    eprintln!(
        "{store}: {} reports, {} vehicle passes in {:.1} s; {} cases, none unexplained, 0 on \
         {} healthy vehicles; flat crossing predicted {error:+.2} d off a week ahead; bearing trend \
         {ahead} readings ({:.1} h) before 94.4 K; drift flagged day {flag_day} \
         (1 % on day {:.1}), bias error <= {worst:.2} %; lubrication {lube:.3?}",
        truth.reports,
        truth.vehicle_passes,
        seen.seconds,
        cases.len(),
        truth.vehicles.len() - truth.defects.len(),
        (tripped - trend.opened_ns) as f64 / 3.6e12,
        one_percent_day(plan),
    );
    cases
}

/// What both stores must agree on: each case's ID, kind, subject, state,
/// level, counts and opening.
type CaseSummary = (String, String, String, String, i64, [i64; 3], i64);

fn summary(c: &[CaseRow]) -> Vec<CaseSummary> {
    c.iter()
        .map(|c| {
            (
                c.case_id.clone(),
                c.kind.clone(),
                c.subject.clone(),
                c.state.clone(),
                c.level,
                c.counts,
                c.opened_ns,
            )
        })
        .collect()
}

#[test]
fn a_month_of_a_fleet_opens_every_defects_case_and_no_other_on_both_stores() {
    let plan = plan();
    let truth = generate(&plan, |_| Ok::<(), std::convert::Infallible>(())).expect("truth");
    assert!(truth.vehicles.len() - truth.defects.len() >= 200);
    let dir = tempfile::tempdir().expect("tmp");
    let lite = StoreUrl::from(dir.path().join("depot.db"));
    let seen = feed(&lite, &plan, &truth);
    let lite_cases = check_all(&lite, &truth, &plan, &seen);
    check_daily_qp(&dir.path().join("depot.db"), &truth, &plan);
    let pg = PgServer::start();
    let seen = feed(&pg.store(), &plan, &truth);
    let pg_cases = check_all(&pg.store(), &truth, &plan, &seen);
    assert_eq!(summary(&pg_cases), summary(&lite_cases));
}

/// A new store at `db` with the fleet's limits loaded.
fn load(db: &std::path::Path) -> StoreUrl {
    let store = StoreUrl::from(db.to_path_buf());
    let limits = scenario("limits.toml");
    let text = std::fs::read_to_string(&limits).expect("the limits file");
    load_limits(&store, &text, &limits).expect("limits loaded");
    store
}

#[test]
fn the_fleet_through_mosquitto_and_a_consumer_opens_the_same_cases() {
    // Six days: the flat's, the imbalance's, the overload's and the
    // bogie's cases open in them.
    let mut plan = plan();
    plan.days = 6;
    let mut reports = Vec::new();
    generate(&plan, |r| {
        let topic = format!("wayside/{}/pass", r.site_id);
        reports.push((topic, serde_json::to_vec(r).expect("json")));
        Ok::<(), std::convert::Infallible>(())
    })
    .expect("the fleet");
    let dir = tempfile::tempdir().expect("tmp");
    let direct = load(&dir.path().join("direct.db"));
    let mut ingest = Ingest::open(direct.clone());
    for (_, payload) in &reports {
        let r = serde_json::from_slice(payload).expect("a report");
        assert!(ingest.train_report(&r));
    }
    let via = load(&dir.path().join("broker.db"));
    let broker = Mosquitto::start(dir.path());
    let consumer = ConsumerProcess::start(
        std::path::Path::new(env!("CARGO_BIN_EXE_wayside-depot")),
        &broker,
        &via.to_string(),
        1,
    );
    consumer.wait_logged("depot subscribed", 1);
    publish(&broker, &reports);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    loop {
        let r = wayside_depot::report(&via, 0).expect("a report of the store");
        let stored: i64 = r.sites.iter().map(|s| s.passes).sum();
        if stored == reports.len() as i64 {
            assert!(r.rejected.is_empty(), "{:?}", r.rejected);
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "{stored} of {} stored",
            reports.len()
        );
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    assert_eq!(consumer.stop(), reports.len() as u64);
    let (a, b) = (
        list_cases(&direct, false, None, None).expect("cases"),
        list_cases(&via, false, None, None).expect("cases"),
    );
    let kinds: BTreeSet<&str> = b.iter().map(|c| c.kind.as_str()).collect();
    assert_eq!(
        kinds,
        BTreeSet::from(["high_qp", "imbalance", "overload", "wheel_impact"]),
        "{b:#?}"
    );
    assert_eq!(summary(&b), summary(&a));
    eprintln!(
        "{} reports through mosquitto and a consumer: {} cases, as stored directly",
        reports.len(),
        b.len()
    );
}
