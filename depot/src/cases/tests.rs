//! The cases' pure core: judging, the fold and the trends.

use super::trend::{daily_maxima, fit, rising};
use super::*;

const DAY: i64 = 86_400_000_000_000;

fn judged(day: f64, value: f64, limits: &Limits) -> Judged {
    let time_ns = (day * DAY as f64) as i64;
    Judged {
        time_ns,
        message_id: format!("m{time_ns:020}"),
        site_id: "K12".into(),
        value: Some(value),
        base: None,
        level: limits.level(CaseKind::WheelImpact, Some(value)),
    }
}

#[test]
fn a_reading_is_judged_to_the_highest_limit_it_reaches() {
    let l = Limits::default();
    let impact = |v| l.level(CaseKind::WheelImpact, Some(v));
    assert_eq!(
        [
            impact(199.9),
            impact(200.0),
            impact(356.0),
            impact(400.0),
            impact(900.0)
        ],
        [Some(0), Some(1), Some(2), Some(3), Some(3)]
    );
    // A box has no level 1 limit: level 1 is a rise (trend).
    assert_eq!(l.level(CaseKind::HotBearing, Some(94.3)), Some(0));
    assert_eq!(l.level(CaseKind::HotBearing, Some(94.4)), Some(2));
    assert_eq!(l.level(CaseKind::HotBearing, Some(111.0)), Some(3));
    assert_eq!(l.level(CaseKind::HighQp, Some(0.85)), Some(2));
    assert_eq!(l.level(CaseKind::WheelImpact, None), None);
    assert_eq!(l.level(CaseKind::WheelImpact, Some(f64::NAN)), None);
    assert_eq!(l.limit(CaseKind::WheelImpact, 2), Some(356.0));
    assert_eq!(l.limit(CaseKind::HotBearing, 1), None);
    assert_eq!(l.limit(CaseKind::HotBearing, 0), None);
}

/// A flat's impacts: clean, advisory, maintenance, a miss, then clean
/// after the wheel is turned.
fn flat_history(l: &Limits) -> Vec<Judged> {
    [
        150.0, 210.0, 250.0, 360.0, 120.0, 380.0, 90.0, 95.0, 92.0, 91.0, 93.0, 94.0,
    ]
    .iter()
    .enumerate()
    .map(|(i, v)| judged(i as f64, *v, l))
    .collect()
}

#[test]
fn a_case_opens_escalates_counts_and_closes_after_clean_passes() {
    let l = Limits::default();
    let cases = fold(CaseKind::WheelImpact, "w", &flat_history(&l), &[], 5);
    assert_eq!(cases.len(), 1);
    let c = &cases[0];
    assert_eq!((c.level, c.level_name), (2, "maintenance"));
    assert_eq!(c.opened_ns, DAY);
    assert_eq!(c.first_exceedance_ns, DAY);
    assert_eq!(c.last_exceedance_ns, 5 * DAY);
    assert_eq!(c.counts, [4, 2, 0], "readings at or above each level");
    assert_eq!(c.max_value, Some(380.0));
    assert_eq!(c.close_reason, Some(CloseReason::CleanPasses));
    assert_eq!(
        c.closed_ns,
        Some(10 * DAY),
        "the fifth clean reading after the last exceedance"
    );
    let what: Vec<_> = c.events.iter().map(|e| (e.what, e.level)).collect();
    assert_eq!(what, [("opened", 1), ("escalated", 2), ("closed", 2)]);
    // The 120 kN miss between two exceedances reset nothing but the run.
    assert_eq!(c.readings.len(), 10);
}

#[test]
fn the_same_history_in_any_order_gives_the_same_cases() {
    let l = Limits::default();
    let h = flat_history(&l);
    let sorted = fold(CaseKind::WheelImpact, "w", &h, &[], 5);
    for k in 0..h.len() {
        let mut shuffled = h.clone();
        shuffled.rotate_left(k);
        if k % 2 == 1 {
            shuffled.reverse();
        }
        assert_eq!(
            fold(CaseKind::WheelImpact, "w", &shuffled, &[], 5),
            sorted,
            "order {k}"
        );
    }
}

fn action(day: f64, kind: ActionKind) -> Action {
    Action {
        time_ns: (day * DAY as f64) as i64,
        who: "fitter 7".into(),
        kind,
        comment: None,
    }
}

#[test]
fn a_repair_closes_the_case_and_a_later_exceedance_opens_another() {
    let l = Limits::default();
    let mut h = flat_history(&l);
    h.push(judged(20.0, 230.0, &l));
    let repair = action(4.5, ActionKind::Repair("wheel_turning".into()));
    let cases = fold(CaseKind::WheelImpact, "w", &h, &[repair], 5);
    assert_eq!(
        cases.len(),
        3,
        "before the repair, the 380 kN after it, day 20"
    );
    assert_eq!(cases[0].close_reason, Some(CloseReason::Repair));
    assert_eq!(cases[0].closed_ns, Some(DAY * 9 / 2));
    assert_eq!(
        cases[0].events.last().and_then(|e| e.comment.as_deref()),
        Some("wheel_turning")
    );
    assert_eq!(cases[1].opened_ns, 5 * DAY);
    assert_eq!(cases[1].close_reason, Some(CloseReason::CleanPasses));
    assert!(cases[2].is_open());
    assert_eq!(cases[2].level, 1);
}

#[test]
fn an_acknowledgement_keeps_the_level_it_saw_and_a_person_may_close() {
    let l = Limits::default();
    let h = flat_history(&l);
    let acts = [
        action(2.5, ActionKind::Acknowledge),
        action(6.5, ActionKind::Close),
        // Nothing open then: no effect.
        action(30.0, ActionKind::Acknowledge),
    ];
    let cases = fold(CaseKind::WheelImpact, "w", &h, &acts, 5);
    assert_eq!(cases.len(), 1);
    assert_eq!(
        cases[0].acknowledged_level,
        Some(1),
        "acknowledged before it escalated"
    );
    assert_eq!(cases[0].level, 2);
    assert_eq!(cases[0].close_reason, Some(CloseReason::Manual));
    assert_eq!(
        cases[0].events.last().map(|e| e.who.as_str()),
        Some("fitter 7")
    );
}

#[test]
fn readings_that_cannot_be_judged_are_neither_clean_nor_exceedances() {
    let l = Limits::default();
    let mut h = vec![judged(0.0, 260.0, &l)];
    for d in 1..10 {
        let mut slow = judged(f64::from(d), 0.0, &l);
        slow.level = None;
        h.push(slow);
    }
    let cases = fold(CaseKind::WheelImpact, "w", &h, &[], 5);
    assert!(cases[0].is_open(), "nine unjudged passes close nothing");
    assert_eq!(cases[0].readings.len(), 1);
}

#[test]
fn a_high_qp_case_closes_only_on_clean_readings_from_a_site_that_saw_it() {
    // A bogie that will not turn reads high in the curve at C and clean
    // on the tangents at A and B: those prove nothing.
    let l = Limits::default();
    let reading = |day: f64, site: &str, qp: f64| Judged {
        site_id: site.into(),
        level: l.level(CaseKind::HighQp, Some(qp)),
        ..judged(day, qp, &l)
    };
    let mut h = vec![reading(0.0, "C", 0.65)];
    for d in 1..=8 {
        h.push(reading(
            f64::from(d),
            if d % 2 == 0 { "A" } else { "B" },
            0.05,
        ));
    }
    let cases = fold(CaseKind::HighQp, "w", &h, &[], 5);
    assert_eq!(cases.len(), 1);
    assert!(cases[0].is_open(), "eight tangent passes close nothing");
    for d in 9..=13 {
        h.push(reading(f64::from(d), "C", 0.35));
    }
    let cases = fold(CaseKind::HighQp, "w", &h, &[], 5);
    assert_eq!(cases[0].close_reason, Some(CloseReason::CleanPasses));
    assert_eq!(cases[0].closed_ns, Some(13 * DAY));
    // An impact is the wheel's wherever it is read.
    let impacts: Vec<Judged> = [(0.0, "C", 260.0), (1.0, "A", 90.0)]
        .into_iter()
        .chain((2..6).map(|d| (f64::from(d), "B", 90.0)))
        .map(|(d, site, v)| Judged {
            site_id: site.into(),
            ..judged(d, v, &l)
        })
        .collect();
    let cases = fold(CaseKind::WheelImpact, "w", &impacts, &[], 5);
    assert_eq!(cases[0].close_reason, Some(CloseReason::CleanPasses));
}

#[test]
fn an_impacts_course_scales_each_site_to_the_hardest_and_skips_healthy_days() {
    // A flat growing 10 kN a day from day 3, read three times a day at a
    // fast site (×1.2) and at two slower ones, a third of the hits missed
    // (read at 40 %); healthy (5 kN) before.
    let mut points = Vec::new();
    for day in 0..12i64 {
        for (k, (site, scale)) in [("E", 1.2), ("B", 1.0), ("H", 0.95)]
            .into_iter()
            .enumerate()
        {
            let t = day * DAY + (k as i64 + 1) * DAY / 4;
            let size = if day >= 3 {
                100.0 + 10.0 * (day - 3) as f64
            } else {
                5.0
            };
            let missed = (day + k as i64) % 3 == 0;
            points.push((t, site, size * scale * if missed { 0.4 } else { 1.0 }));
        }
    }
    let course = trend::impact_course(&points);
    assert_eq!(course.len(), 9, "days 3 to 11: {course:?}");
    assert_eq!(course[0].0, 3 * DAY + DAY / 2);
    for (i, (_, v)) in course.iter().enumerate() {
        // The hardest site's square hit: 1.2 × the size.
        let expected = 1.2 * (100.0 + 10.0 * i as f64);
        assert!(
            (v - expected).abs() < 1e-6,
            "day {}: {v} against {expected}",
            i + 3
        );
    }
}

#[test]
fn theil_sen_finds_the_rise_through_missed_hits() {
    // 10 kN a day from 100 kN, and two days where the flat was missed.
    let mut p: Vec<(i64, f64)> = (0..12)
        .map(|d| (d * DAY, 100.0 + 10.0 * d as f64))
        .collect();
    p[4].1 = 40.0;
    p[9].1 = 55.0;
    let f = fit(&p).expect("a fit");
    assert!((f.per_day - 10.0).abs() < 1e-9, "{f:?}");
    assert!((f.at(0) - 100.0).abs() < 1e-9, "{f:?}");
    assert!(f.kendall_z > 2.0, "significant through the misses: {f:?}");
    // 356 kN (80 kips) at day 25.6.
    let t = f.crossing(356.0, 11 * DAY).expect("a crossing");
    assert!(((t as f64 / DAY as f64) - 25.6).abs() < 1e-6);
    assert_eq!(
        f.crossing(150.0, 11 * DAY),
        Some(11 * DAY),
        "past it already"
    );
    let flat: Vec<(i64, f64)> = (0..8).map(|d| (d * DAY, 50.0 - d as f64)).collect();
    assert_eq!(fit(&flat).and_then(|f| f.crossing(356.0, 7 * DAY)), None);
    assert!(fit(&p[..2]).is_none(), "two points are no trend");
    let level: Vec<(i64, f64)> = (0..8).map(|d| (d * DAY, 50.0)).collect();
    assert_eq!(
        fit(&level).map(|f| f.kendall_z),
        Some(0.0),
        "ties are no rise"
    );
}

#[test]
fn a_day_counts_by_its_squarest_hit() {
    let p = [
        (DAY + 5, 120.0),
        (DAY + 9, 180.0),
        (2 * DAY + 1, 90.0),
        (DAY + 7, 150.0),
    ];
    assert_eq!(
        daily_maxima(&p),
        vec![(DAY + 9, 180.0), (2 * DAY + 1, 90.0)]
    );
}

#[test]
fn a_warming_box_is_a_case_before_it_trips_and_a_steady_one_is_not() {
    // 95 K · (t / 4 days)², read every 8 hours from day 1.
    let warming: Vec<(i64, f64)> = (3..10)
        .map(|i| {
            let t = i as f64 / 3.0;
            ((t * DAY as f64) as i64, 95.0 * (t / 4.0).powi(2))
        })
        .collect();
    assert!(warming.iter().all(|p| p.1 < 94.4), "no reading has tripped");
    let (f, t) = rising(&warming, 5, 10.0, 20.0, 94.4, 3.0).expect("a rise");
    assert!(f.per_day > 10.0);
    let last = warming.last().map(|p| p.0).unwrap_or_default();
    assert!(
        t > last && t - last < 3 * DAY,
        "predicted within three days"
    );
    // Noise about a steady 30 K is no rise.
    let steady: Vec<(i64, f64)> = (0..12)
        .map(|i| {
            (
                i * DAY / 3,
                30.0 + [2.0, -1.5, 0.5, -2.5, 1.0, 3.0][i as usize % 6],
            )
        })
        .collect();
    assert!(rising(&steady, 5, 10.0, 20.0, 94.4, 3.0).is_none());
    // Six readings over half a day climbing 8 K through scatter: steep
    // and significant, but not a rise of the box (an intercity coach's
    // first run, seen in the fleet).
    let burst: Vec<(i64, f64)> = [34.0, 33.0, 37.0, 38.0, 40.0, 42.0]
        .iter()
        .enumerate()
        .map(|(i, v)| (i as i64 * DAY / 12, *v))
        .collect();
    let f = fit(&burst).expect("a fit");
    assert!(f.per_day > 10.0 && f.kendall_z >= 2.0, "{f:?}");
    assert!(rising(&burst, 5, 10.0, 0.0, 94.4, 3.0).is_some());
    assert!(rising(&burst, 5, 10.0, 20.0, 94.4, 3.0).is_none());
}

#[test]
fn a_few_hours_of_rising_readings_are_no_trend() {
    // Five passes over 8 hours climbing 30 K: steep, significant and by
    // more than 20 K, but a box is not seen warming over hours alone.
    let l = Limits::default();
    let mut judged: Vec<Judged> = (0..5)
        .map(|i| Judged {
            time_ns: i64::from(i) * DAY / 12,
            message_id: format!("h{i:03}"),
            site_id: "K12".into(),
            value: Some(40.0 + 7.5 * f64::from(i)),
            base: None,
            level: Some(0),
        })
        .collect();
    mark_trends(&mut judged, &l);
    assert!(judged.iter().all(|r| r.level == Some(0)), "{judged:?}");
    let mut spread_out = judged.clone();
    for (i, r) in spread_out.iter_mut().enumerate() {
        r.time_ns = i as i64 * DAY / 3;
    }
    mark_trends(&mut spread_out, &l);
    assert_eq!(
        spread_out.last().and_then(|r| r.level),
        Some(1),
        "over 32 hours it is"
    );
}

#[test]
fn a_warming_bearing_opens_an_advisory_case_before_any_reading_trips() {
    let l = Limits::default();
    // Read every 8 hours: 25 K for two days, then 95 K · (Δt / 4 days)²
    // more, the warming of a failing bearing.
    let mut judged: Vec<Judged> = (0..30)
        .map(|i| {
            let day = f64::from(i) / 3.0;
            let warm = if day > 2.0 {
                95.0 * ((day - 2.0) / 4.0).powi(2)
            } else {
                0.0
            };
            let value = 25.0 + warm;
            Judged {
                time_ns: (day * DAY as f64) as i64,
                message_id: format!("m{i:03}"),
                site_id: "K12".into(),
                value: Some(value),
                base: None,
                level: l.level(CaseKind::HotBearing, Some(value)),
            }
        })
        .collect();
    let tripped = judged
        .iter()
        .find(|r| r.level >= Some(2))
        .map(|r| r.time_ns)
        .expect("the box trips at last");
    mark_trends(&mut judged, &l);
    let cases = fold(CaseKind::HotBearing, "b", &judged, &[], 5);
    assert_eq!(cases.len(), 1);
    let c = &cases[0];
    assert!(
        c.opened_ns < tripped,
        "opened {:.2} d, tripped {:.2} d",
        c.opened_ns as f64 / DAY as f64,
        tripped as f64 / DAY as f64
    );
    assert_eq!(c.events[0].level, 1, "opened as a trend");
    assert!(c.level >= 2, "and escalated when a reading tripped");
    // A steady box makes no trend case.
    let mut steady: Vec<Judged> = (0..30)
        .map(|i| Judged {
            time_ns: i64::from(i) * DAY / 3,
            message_id: format!("s{i:03}"),
            site_id: "K12".into(),
            value: Some(30.0 + f64::from(i % 5)),
            base: None,
            level: Some(0),
        })
        .collect();
    mark_trends(&mut steady, &l);
    assert!(fold(CaseKind::HotBearing, "b", &steady, &[], 5).is_empty());
}

#[test]
fn a_growing_flat_is_predicted_to_reach_the_next_level_a_week_ahead() {
    let l = Limits::default();
    // 210 kN on day 0, 12 kN more a day: 356 kN (level 2) on day 12.17.
    // Four passes a day; a third of them miss the flat (60 % of it).
    let truth = (356.0 - 210.0) / 12.0;
    let readings: Vec<Judged> = (0..4 * 6)
        .map(|i| {
            let day = f64::from(i) / 4.0;
            let full = 210.0 + 12.0 * day;
            let value = if i % 3 == 2 { 0.6 * full } else { full };
            judged(day, value, &l)
        })
        .collect();
    let cases = fold(CaseKind::WheelImpact, "w", &readings, &[], 5);
    assert_eq!(cases.len(), 1);
    let (level, t, basis) =
        predict(&cases[0], &readings, &l, cases[0].opened_ns).expect("a prediction");
    assert_eq!(level, 2);
    let days = t as f64 / DAY as f64;
    // Six days of readings, about a week before the crossing.
    assert!(
        (days - truth).abs() <= 0.2 * (truth - 6.0),
        "predicted {days:.2} d, truth {truth:.2} d"
    );
    assert!(basis.contains("daily maxima"), "{basis}");
    // A closed case predicts nothing.
    let mut closed = cases[0].clone();
    closed.closed_ns = Some(7 * DAY);
    assert!(predict(&closed, &readings, &l, closed.opened_ns).is_none());
}

#[test]
fn an_impact_is_predicted_from_before_its_case_on_the_increment_over_load() {
    // A flat from day 3, its increment 60 kN and 15 kN more a day, on a
    // wagon loaded (100 kN) on two runs in three and empty (30 kN) on the
    // third; three healthy days before. Over 100 kN, 356 kN is an
    // increment of 256 kN: day 16.07.
    let l = Limits::default();
    let readings: Vec<Judged> = (0..3 * 13)
        .map(|i| {
            let day = f64::from(i) / 3.0;
            let base = if i % 3 == 2 { 30.0 } else { 100.0 };
            let increment = if day >= 3.0 {
                60.0 + 15.0 * (day - 3.0)
            } else {
                5.0
            };
            Judged {
                base: Some(base),
                ..judged(day, base + increment, &l)
            }
        })
        .collect();
    let cases = fold(CaseKind::WheelImpact, "w", &readings, &[], 5);
    assert_eq!(cases.len(), 1);
    assert_eq!(cases[0].opened_ns, 6 * DAY, "opened on day 6, at 205 kN");
    let p = predictions(&cases, &readings, &l);
    let (level, t, basis) = p[0].clone().expect("a prediction");
    assert_eq!(level, 2);
    let days = t as f64 / DAY as f64;
    // The day's upper third at midday lags its last reading by 8 h.
    assert!((days - 16.07).abs() < 0.4, "predicted {days:.2} d: {basis}");
    assert!(basis.contains("static load of 100.0 kN"), "{basis}");
}

#[test]
fn a_sites_daily_qp_is_by_group_and_utc_day() {
    let r = |t: i64, axle: i64, qp: f64| subtract::QpReading {
        time_ns: t,
        class: Some("wagon".into()),
        direction: Some("increasing".into()),
        rail: "A".into(),
        running_axle: Some(axle),
        qp,
    };
    let mut readings: Vec<_> = (0..20)
        .map(|i| r(i * DAY / 40, 1, 0.30 + 0.01 * i as f64))
        .collect();
    readings.push(r(DAY + 1, 1, 0.10));
    readings.push(r(DAY + 2, 2, f64::NAN));
    readings.push(r(DAY + 3, 2, 0.05));
    let d = subtract::daily(&readings);
    assert_eq!(d.len(), 3, "{d:?}");
    assert_eq!((d[0].day.as_str(), d[0].n), ("1970-01-01", 20));
    assert!(
        (d[0].mean - 0.395).abs() < 1e-9 && (d[0].p95 - 0.48).abs() < 1e-9,
        "{:?}",
        d[0]
    );
    assert_eq!(
        (d[1].day.as_str(), d[1].n, d[1].mean),
        ("1970-01-02", 1, 0.10)
    );
    assert_eq!((d[2].running_axle, d[2].n), (Some(2), 1), "NaN is not read");
}

#[test]
fn profiles_change_only_what_they_name_and_match_number_before_owner_before_class() {
    let text = r#"
        [default]
        clean_passes_to_close = 3

        [[profile]]
        name = "wagons"
        class = "wagon"
        impact_peak_kn = [250.0, 356.0, 400.0]

        [[profile]]
        name = "TTGX"
        owner = "TTGX"
        box_above_ambient_k = { maintenance = 90.0, stop = 105.0 }

        [[profile]]
        name = "trial wagons"
        number_prefix = "3180"
        qp = [nan, 0.7]
    "#;
    let p = Profiles::parse(text, std::path::Path::new("limits.toml")).expect("parses");
    let wagon = p.for_vehicle("218124712173", None, Some("wagon"));
    assert_eq!(
        wagon.impact_peak_kn,
        [Some(250.0), Some(356.0), Some(400.0)]
    );
    assert_eq!(wagon.clean_passes_to_close, 3, "the default's change");
    assert_eq!(
        wagon.qp,
        Limits::default().qp,
        "the built-in where nothing says"
    );
    let ttgx = p.for_vehicle("TTGX123456", Some("TTGX"), Some("wagon"));
    assert_eq!(
        ttgx.box_above_ambient_k,
        [None, Some(90.0), Some(105.0)],
        "owner before class"
    );
    let trial = p.for_vehicle("318066540002", Some("TTGX"), Some("wagon"));
    assert_eq!(trial.qp, [None, Some(0.7)], "number before owner");
    assert_eq!(
        p.for_vehicle("948004230017", None, None)
            .clean_passes_to_close,
        3
    );
}

#[test]
fn a_bad_limits_file_is_refused_naming_the_file_and_the_table() {
    let bad = |text: &str| {
        let e = Profiles::parse(text, std::path::Path::new("/etc/depot/limits.toml"))
            .expect_err("refused");
        let mut all = e.to_string();
        let mut s = std::error::Error::source(&e);
        while let Some(c) = s {
            all.push_str(&format!(": {c}"));
            s = c.source();
        }
        assert!(all.contains("/etc/depot/limits.toml"), "{all}");
        all
    };
    assert!(bad("[[profile]]\nname = \"x\"\nqp = [0.8, 0.6]\nclass = \"wagon\"").contains("rise"));
    assert!(bad("[[profile]]\nname = \"x\"\nqp = [0.6]").contains("matches no vehicle"));
    assert!(bad("[default]\nimpact_kn = [1.0]").contains("[default]"));
    assert!(bad("[thresholds]\nqp = 1").contains("unknown key"));
    assert!(bad("not toml = = 1").contains("not TOML"));
}

#[test]
fn a_site_weighing_two_per_cent_heavy_is_found_from_the_same_vehicles_elsewhere() {
    use super::sites::{Weighing, site_biases};
    use rand::{Rng as _, SeedableRng as _};
    let mut rng = rand::rngs::StdRng::seed_from_u64(26);
    let gain = |site: &str| if site == "B" { 1.02 } else { 1.0 };
    let mut passes = Vec::new();
    // 60 wagons of 20 to 90 t, each on a trip over A, B and C within two
    // hours; 1 % scatter per weighing.
    for v in 0..60 {
        let load = 200.0 + 700.0 * rng.random::<f64>();
        for (k, site) in ["A", "B", "C"].iter().enumerate() {
            let noise = 1.0 + 0.01 * (rng.random::<f64>() - 0.5) * 3.46;
            passes.push(Weighing {
                vehicle: format!("v{v}"),
                site_id: site.to_string(),
                time_ns: v * DAY + k as i64 * 3_600_000_000_000,
                load_kn: load * gain(site) * noise,
            });
        }
    }
    // A vehicle seen at one site only tells nothing.
    passes.push(Weighing {
        vehicle: "lonely".into(),
        site_id: "D".into(),
        time_ns: 0,
        load_kn: 500.0,
    });
    let b = site_biases(&passes, 0.01, 50);
    assert_eq!(b.len(), 3, "{b:?}");
    let site = |s: &str| b.iter().find(|x| x.site_id == s).expect("the site");
    // Relative to the median site (A or C, about 0): B about +2 %.
    assert!((site("B").bias_percent - 2.0).abs() < 0.5, "{b:?}");
    assert!(
        site("A").bias_percent.abs() < 0.5 && site("C").bias_percent.abs() < 0.5,
        "{b:?}"
    );
    assert!(site("B").flagged && !site("A").flagged && !site("C").flagged);
    assert!(site("B").se_percent < 0.5, "{b:?}");
    assert_eq!((site("B").pairs, site("B").vehicles), (60, 60));
    // Too few passes to judge: nothing flagged.
    assert!(site_biases(&passes, 0.01, 100).iter().all(|s| !s.flagged));
}

#[test]
fn lubrication_shows_as_its_qp_drop_in_the_temporal_subtraction() {
    use super::subtract::{QpReading, subtract};
    use rand::{Rng as _, SeedableRng as _};
    let mut rng = rand::rngs::StdRng::seed_from_u64(15);
    // Leading axles on the outer rail run at Q/P 0.55, the rest at 0.2;
    // from day 15 the rail is lubricated and the leading axles drop by
    // 0.18. Scatter 0.03; the traffic's mix changes between the periods.
    let mut readings = Vec::new();
    for day in 0..30i64 {
        let passes = if day < 15 { 20 } else { 35 };
        for p in 0..passes {
            for axle in 1..=4i64 {
                for rail in ["A", "B"] {
                    let leading_outer = axle == 1 && rail == "A";
                    let base = if leading_outer { 0.55 } else { 0.2 };
                    let lubricated = if leading_outer && day >= 15 {
                        -0.18
                    } else {
                        0.0
                    };
                    readings.push(QpReading {
                        time_ns: day * DAY + p * 60_000_000_000,
                        class: Some("emu".into()),
                        direction: Some("increasing".into()),
                        rail: rail.into(),
                        running_axle: Some(axle),
                        qp: base + lubricated + 0.03 * (rng.random::<f64>() - 0.5) * 3.46,
                    });
                }
            }
        }
    }
    let d = subtract(&readings, (0, 15 * DAY), (15 * DAY, 30 * DAY));
    assert_eq!(d.len(), 8, "four axles on two rails");
    let top = &d[0];
    assert_eq!((top.rail.as_str(), top.running_axle), ("A", Some(1)));
    assert!((top.difference + 0.18).abs() < 0.05, "{top:?}");
    assert!(top.se < 0.01);
    assert!(d[1..].iter().all(|g| g.difference.abs() < 0.02), "{d:?}");
}
