use super::*;

const PLAN: &str = r#"
    seed = 7
    start = "2026-11-01"
    days = 6
    tag_miss = 0.0
    [[site]]
    id = "A"
    [[site]]
    id = "C"
    curve = { radius_m = 400.0, cant_mm = 0.0, outer_rail = "A", friction = 0.3 }
    [[site]]
    id = "E"
    [[line]]
    name = "L"
    sites = ["A", "C", "E"]
    minutes = [10.0, 12.0]
    speed_kmh = [100.0, 60.0, 100.0]
    [[train]]
    name = "F"
    kind = "freight"
    sets = 2
    cars = 12
    line = "L"
    departures_h = [2.0, 12.0]
    [[defect]]
    kind = "flat"
    train = "F1"
    vehicle = 4
    axle = 3
    side = "R"
    from_day = 1.0
    until_day = 5.0
    length_mm = [40.0, 60.0]
    [[drift]]
    site = "E"
    from_day = 0.0
    to_day = 0.001
    percent = 3.0
"#;

fn run(text: &str) -> (Vec<TrainReport>, FleetTruth) {
    let plan = FleetPlan::from_toml_str(text, "test").expect("a plan");
    let mut reports = Vec::new();
    let truth = generate(&plan, |r| {
        reports.push(r.clone());
        Ok::<(), std::convert::Infallible>(())
    })
    .expect("a fleet");
    (reports, truth)
}

#[test]
fn the_flat_model_meets_the_finite_element_reference_and_grows_with_length() {
    // The reference's peaks at 100 kN static: 238, 252 and 335 kN.
    for (v, peak) in [(30.0, 238.0), (60.0, 252.0), (100.0, 335.0)] {
        assert!((100.0 + flat_increment_kn(FLAT_REFERENCE_MM, v) - peak).abs() < 1e-9);
    }
    assert!((flat_increment_kn(25.0, 80.0) * 2.0 - flat_increment_kn(50.0, 80.0)).abs() < 1e-9);
    let rising = [20.0, 40.0, 60.0, 80.0, 100.0, 120.0]
        .windows(2)
        .all(|w| flat_increment_kn(50.0, w[1]) > flat_increment_kn(50.0, w[0]));
    assert!(
        rising,
        "rises with speed from 30 to 100 km/h, as the reference"
    );
}

#[test]
fn the_same_plan_makes_the_same_reports_and_every_id_is_new() {
    let (a, ta) = run(PLAN);
    let (b, _) = run(PLAN);
    assert_eq!(a, b);
    // 2 sets × 2 runs a day × 6 days × 3 sites.
    assert_eq!((a.len(), ta.reports), (72, 72));
    let ids: std::collections::BTreeSet<&str> = a
        .iter()
        .flat_map(|r| [r.message_id.as_str(), r.pass_id.as_str()])
        .collect();
    assert_eq!(ids.len(), 2 * a.len());
    let mut times: Vec<&str> = a.iter().filter_map(|r| r.start_time.as_deref()).collect();
    let sorted = times.is_sorted();
    times.dedup();
    assert!(sorted && times.len() == a.len(), "in time order");
}

#[test]
fn the_flat_shows_on_its_own_wheel_key_whichever_way_the_wagon_runs() {
    let (reports, truth) = run(PLAN);
    let key = truth.defects[0].wheel_key.clone().expect("a wheel");
    let number = &truth.defects[0].vehicle_number;
    let mut seen = [0; 2]; // runs with the A end leading, B end leading
    for r in &reports {
        let Some(v) = r
            .vehicles
            .iter()
            .find(|v| v.number.as_ref() == Some(number))
        else {
            continue;
        };
        let day = (cases_time(r) - truth.start_ns) as f64 / DAY_NS;
        for w in r
            .axles
            .iter()
            .filter(|a| a.vehicle == Some(v.index))
            .flat_map(|a| &a.wheels)
        {
            let impact = w.impact_kn.expect("an impact");
            let flat = w.key.as_ref() == Some(&key) && (1.0..5.0).contains(&day);
            // A 40 mm flat at 57 km/h or more is at least 30 % of 100 kN.
            assert_eq!(
                impact > 30.0,
                flat,
                "{} {:?} day {day:.2}: {impact}",
                r.site_id,
                w.key
            );
        }
        if (1.0..5.0).contains(&day) {
            seen[usize::from(v.orientation.as_deref() == Some("b_leading"))] += 1;
        }
    }
    assert!(seen[0] > 0 && seen[1] > 0, "both ways round: {seen:?}");
    // The noiseless course: fully loaded (20 t per axle) at the line's top
    // speed (100 km/h), from 40 to 60 mm over days 1 to 5.
    let f = truth.defects[0].flat.as_ref().expect("a flat's course");
    assert!((f.static_kn - 20.0 * 9.80665 / 2.0).abs() < 1e-9);
    assert_eq!(f.speed_kmh, 100.0);
    let at = |d: f64| truth.start_ns + (d * DAY_NS) as i64;
    assert!((f.peak_kn(at(1.0)).expect("alive") - (f.static_kn + 0.8 * 235.0)).abs() < 1e-6);
    assert_eq!(f.peak_kn(at(5.0)), None, "changed");
    let t = f.crossing_ns(300.0).expect("a crossing");
    assert!((f.peak_kn(t).expect("alive") - 300.0).abs() < 1e-6);
    assert_eq!(f.crossing_ns(500.0), None);
    // No reading passes the course by more than the speed's and the
    // load's scatter.
    for r in &truth.defects[0].readings {
        if let Some(p) = f.peak_kn(r.0) {
            assert!(r.1 < p * 1.08, "{r:?} over {p}");
        }
    }
}

fn cases_time(r: &TrainReport) -> i64 {
    // The fixture's times are the simulator's own RFC 3339 stamps.
    let t = r.axles[0].time.as_str();
    let (date, clock) = t.split_once('T').expect("a time");
    let d: Vec<i64> = date
        .split('-')
        .map(|x| x.parse().expect("a date"))
        .collect();
    let c: Vec<f64> = clock
        .trim_end_matches('Z')
        .split(':')
        .map(|x| x.parse().expect("a clock"))
        .collect();
    wayside_types::units::days_from_civil(d[0], d[1], d[2]) * 86_400_000_000_000
        + ((c[0] * 3600.0 + c[1] * 60.0 + c[2]) * 1e9) as i64
}

#[test]
fn curving_puts_the_flange_force_on_the_leading_outer_wheel_as_the_closed_form() {
    let (_, truth) = run(PLAN);
    // Quasi-static curving of a leading axle: the outer flange carries the
    // net lateral force W·a/g and the inner wheel's saturated creep μ·P_in
    // (Curving). At 60 km/h on 400 m without cant, a = v²/R.
    let (v, r, g, s) = (60.0 / 3.6, 400.0, 9.80665, 1.505);
    let a = v * v / r;
    let transfer = a / g * 1.5 / s; // of the axle load, to the outer wheel
    let (p_out, p_in) = (0.5 + transfer, 0.5 - transfer);
    let closed_form = (a / g + 0.3 * p_in) / p_out;
    let means = truth.mean_curve_qp("C", 0, 6);
    assert!(!means.is_empty());
    for (group, qp) in means {
        // Speeds scatter by 5 % around 60 km/h.
        assert!(
            (qp - closed_form).abs() < 0.02,
            "{group:?}: {qp} against {closed_form}"
        );
    }
}

#[test]
fn the_outer_rail_of_the_curve_carries_more_load_and_the_flange_force() {
    // Reported as the site reports them: the first axle of each vehicle
    // over C, by the site's rails; A is the curve's outer rail.
    let (reports, _) = run(PLAN);
    let mut sums = [[0.0; 2]; 2]; // [rail A, rail B] × [vertical, Q/P]
    let mut n = 0.0;
    for r in reports.iter().filter(|r| r.site_id == "C") {
        for v in &r.vehicles {
            let a = &r.axles[(v.first_axle - 1) as usize];
            for (i, rail) in ["A", "B"].into_iter().enumerate() {
                let w = a
                    .wheels
                    .iter()
                    .find(|w| w.rail == rail)
                    .expect("both rails");
                sums[i][0] += w.vertical_kn.expect("a load");
                sums[i][1] += w.derailment_coefficient.expect("a Q/P");
            }
            n += 1.0;
        }
    }
    let (outer, inner) = (sums[0].map(|x| x / n), sums[1].map(|x| x / n));
    // 60 km/h on 400 m without cant: 7 % of the axle load moves to the
    // outer wheel (W·a/g·h/b), 0.571 against 0.429 of it, and the outer
    // flange carries the net force on top of the creep force.
    assert!(
        (outer[0] / inner[0] - 1.33).abs() < 0.03,
        "{outer:?} {inner:?}"
    );
    assert!(outer[1] - inner[1] > 0.03, "{outer:?} {inner:?}");
}

#[test]
fn a_drifting_site_weighs_the_same_vehicles_heavier() {
    let (reports, _) = run(PLAN);
    let mean = |site: &str| {
        let loads: Vec<f64> = reports
            .iter()
            .filter(|r| r.site_id == site)
            .filter_map(|r| r.total_load_kn)
            .collect();
        loads.iter().sum::<f64>() / loads.len() as f64
    };
    let ratio = mean("E") / mean("A");
    assert!((ratio - 1.03).abs() < 0.01, "{ratio}");
}

#[test]
fn a_bad_plan_is_refused_naming_what_is_wrong() {
    let cases = [
        (
            PLAN.replace(
                "sites = [\"A\", \"C\", \"E\"]",
                "sites = [\"A\", \"X\", \"E\"]",
            ),
            "line L: no site \"X\"",
        ),
        (
            PLAN.replace("departures_h = [2.0, 12.0]", "departures_h = [2.0, 4.0]"),
            "train F: departures",
        ),
        (
            PLAN.replace(
                "departures_h = [2.0, 12.0]",
                "departures_h = [2.0, 12.0]\nmax_speed_kmh = 0.0",
            ),
            "train F: max_speed_kmh",
        ),
        (
            PLAN.replace("vehicle = 4", "vehicle = 40"),
            "flat defect: train F1 has no vehicle 40",
        ),
        (
            PLAN.replace("length_mm = [40.0, 60.0]", "length_mm = [40.0, -6.0]"),
            "flat defect on F1 vehicle 4",
        ),
        (
            PLAN.replace("start = \"2026-11-01\"", "start = \"2026-13-01\""),
            "start \"2026-13-01\"",
        ),
        (
            PLAN.replace("start = \"2026-11-01\"", "start = \"2300-01-01\""),
            "start \"2300-01-01\"",
        ),
        (
            PLAN.replace("outer_rail = \"A\"", "outer_rail = \"a\""),
            "site C: a curve needs",
        ),
        (
            PLAN.replace("tag_miss = 0.0", "tag_miss = 2.0"),
            "tag_miss must be 0 to 1",
        ),
        (
            PLAN.replace("percent = 3.0", "percent = -150.0"),
            "drift at E",
        ),
    ];
    for (text, expected) in cases {
        let e = FleetPlan::from_toml_str(&text, "bad.toml").expect_err(expected);
        let shown = e.to_string();
        assert!(
            shown.contains("bad.toml") && shown.contains(expected),
            "{shown}"
        );
    }
    let e = FleetPlan::from_toml_str("seed = 1\nnonsense = 2", "bad.toml").expect_err("toml");
    assert!(e.to_string().contains("bad.toml"));
    // A plan changed after it was read is checked again, not run.
    let mut plan = FleetPlan::from_toml_str(PLAN, "test").expect("a plan");
    plan.trains[0].max_speed_kmh = 0.0;
    let e = generate(&plan, |_| Ok::<(), std::convert::Infallible>(())).expect_err("checked");
    assert!(e.to_string().contains("max_speed_kmh"), "{e}");
}
