//! Alarms over the scenario library, against the ground truth.

use wayside_acquisition::LoadedSite;
use wayside_lab::accuracy::{FAULT_SCENARIOS, compare_alarms, evaluate_library};
use wayside_types::payload::{ResultKind, alarm_codes};

use crate::repo;

#[test]
fn alarms_are_raised_where_the_truth_says_and_nowhere_else() {
    let site = LoadedSite::reference().expect("site");
    let runs = evaluate_library(&site, &repo().join("scenarios")).expect("library");
    let c = compare_alarms(&runs, &site.site.thresholds, FAULT_SCENARIOS);
    // Every imbalanced vehicle beyond 10 % alarmed, none below 8 %; every
    // flat of 30 mm or more at 30 km/h or more that fell inside a crib;
    // every box over the absolute threshold, on its axle and rail; nothing
    // on healthy wheels anywhere in the library.
    let missed = c.missed();
    let false_alarms = c.false_alarms();
    assert!(
        missed.is_empty() && false_alarms.is_empty(),
        "missed: {missed:#?}\nfalse alarms: {false_alarms:#?}"
    );
    for kind in [
        "vehicle_imbalance",
        "axle_imbalance",
        "wheel_flat",
        "hot_box",
        "derailment_coefficient",
    ] {
        assert!(
            c.expected.iter().any(|k| k.2 == kind),
            "the library exercises {kind}: {:?}",
            c.expected
        );
    }
    // The tolerance band is narrow: a vehicle tolerated there lies within
    // 2 points below the 10 % rule.
    let th = site.site.thresholds.imbalance_percent;
    for (_, run, _) in &runs {
        for t in &run.truth.trains {
            for v in &t.vehicles {
                let key = (
                    run.truth.scenario.clone(),
                    t.run,
                    "vehicle_imbalance",
                    v.index,
                    255,
                );
                if c.tolerated.contains(&key) {
                    assert!(v.imbalance_percent >= th - 2.0 && v.imbalance_percent < th);
                }
            }
        }
    }
}

/// A vehicle's imbalance is judged as soon as the next vehicle's first axle
/// shows its bogies complete, not when the train has left: on the 40-wagon
/// freight, each alarmed wagon's alarm goes out before the next wagon's
/// first axle is reported.
#[test]
fn a_vehicle_imbalance_is_alarmed_before_the_next_vehicle_has_passed() {
    let site = LoadedSite::reference().expect("site");
    let runs = evaluate_library(&site, &repo().join("scenarios")).expect("library");
    let mut checked = 0;
    for (_, run, _) in &runs {
        // The run's passes in order, each the truth's train of that rank.
        let mut passes: Vec<[u8; 16]> = Vec::new();
        for r in &run.results {
            if r.result_kind() == Some(ResultKind::Pass) && !passes.contains(&r.pass_id) {
                passes.push(r.pass_id);
            }
        }
        if passes.len() != run.truth.trains.len() {
            continue;
        }
        for (i, r) in run.results.iter().enumerate() {
            if r.result_kind() != Some(ResultKind::Alarm)
                || r.alarm.code != alarm_codes::VEHICLE_IMBALANCE
            {
                continue;
            }
            let Some(t) = passes
                .iter()
                .position(|p| *p == r.pass_id)
                .map(|k| &run.truth.trains[k])
                .filter(|t| !t.reverses && (r.vehicle_index as usize) < t.vehicles.len())
            else {
                continue;
            };
            // The next vehicle's first axle, as first published.
            let next = t.vehicles[r.vehicle_index as usize].first_axle;
            let at = run.results.iter().position(|a| {
                a.result_kind() == Some(ResultKind::Axle)
                    && a.pass_id == r.pass_id
                    && a.axle_index == next
            });
            assert!(
                at.is_some_and(|at| i < at),
                "{}: vehicle {}'s alarm (result {i}) came after axle {next} ({at:?})",
                run.truth.scenario,
                r.vehicle_index
            );
            checked += 1;
        }
    }
    assert!(
        checked >= 2,
        "the library has vehicles alarmed before its last: {checked}"
    );
}

#[test]
fn hot_boxes_alarm_on_their_axle_and_rail_in_both_directions() {
    let site = LoadedSite::reference().expect("site");
    let runs = evaluate_library(&site, &repo().join("scenarios")).expect("library");
    let c = compare_alarms(&runs, &site.site.thresholds, FAULT_SCENARIOS);
    let mut directions = std::collections::BTreeSet::new();
    for (_, run, _) in &runs {
        for t in &run.truth.trains {
            let hot = t.axles.iter().any(|a| {
                a.wheels.iter().any(|w| {
                    w.box_above_ambient_k >= site.site.thresholds.hot_box_above_ambient_k[0]
                })
            });
            if hot && !t.reverses {
                directions.insert(format!("{:?}", t.direction));
            }
        }
    }
    assert!(
        directions.len() == 2,
        "hot boxes in both directions of travel: {directions:?}"
    );
    assert!(c.missed().iter().all(|k| k.2 != "hot_box"));
}
