//! Pass detection over the whole scenario library, against the ground truth
//! (the acceptance figures of the pass-detector issue).

use wayside_acquisition::LoadedSite;
use wayside_lab::accuracy::{Stat, count_events, evaluate_library};
use wayside_types::payload::{DetectorEventKind, ResultKind, result_flags};

use crate::repo;

#[test]
fn every_library_train_is_detected_exactly() {
    let site = LoadedSite::reference().expect("site");
    let runs = evaluate_library(&site, &repo().join("scenarios")).expect("library");
    assert!(runs.len() >= 12);
    let mut problems = Vec::new();
    let with_consist = runs
        .iter()
        .flat_map(|(_, run, _)| run.events.iter())
        .filter(|e| e.event_kind() == Some(DetectorEventKind::PassEnd) && e.train.has_consist())
        .count();
    assert!(
        with_consist >= 4,
        "{with_consist} passes carried a beacon consist"
    );
    for (_, run, scores) in &runs {
        for t in scores {
            let name = format!("{} run {}", t.scenario, t.run);
            if t.passes != 1 {
                problems.push(format!("{name}: {} passes", t.passes));
                continue;
            }
            if t.axles_found != t.axles_true {
                problems.push(format!(
                    "{name}: {} axles of {}",
                    t.axles_found, t.axles_true
                ));
            }
            if !t.direction_ok {
                problems.push(format!("{name}: wrong direction"));
            }
            if !t.vehicles_ok {
                problems.push(format!("{name}: bogies/vehicles grouped wrongly"));
            }
            if !t.identified_ok {
                problems.push(format!("{name}: wrong train identification"));
            }
            // Speed within 0.5 % + 0.1 km/h.
            for e in &t.speed_err_kmh {
                if e.abs() > 0.005 * t.speed_kmh + 0.1 {
                    problems.push(format!("{name}: speed error {e:+.3} km/h"));
                    break;
                }
            }
            // Axle spacing within 20 mm above 20 km/h.
            if t.speed_kmh > 20.0 {
                let s = Stat::of(&t.spacing_err_m);
                if s.max_abs > 0.020 {
                    problems.push(format!(
                        "{name}: axle spacing error up to {:.3} m",
                        s.max_abs
                    ));
                }
            }
        }
        // The beacon's consist is checked against what crossed the site.
        let wrong_consist = run.truth.scenario.contains("wrong-consist");
        for e in run
            .events
            .iter()
            .filter(|e| e.event_kind() == Some(DetectorEventKind::PassEnd))
        {
            let flagged = e.flags & wayside_types::payload::result_flags::CONSIST_MISMATCH != 0;
            assert_eq!(
                flagged, wrong_consist,
                "{}: consist flag",
                run.truth.scenario
            );
            if e.train.has_consist() && !wrong_consist {
                assert_eq!(
                    e.train.axle_count as u32, e.axle_count,
                    "{}",
                    run.truth.scenario
                );
            }
        }
        // Constant-speed trains show no acceleration.
        if run.truth.trains.iter().all(|t| !t.stops) {
            for e in run
                .events
                .iter()
                .filter(|e| e.event_kind() == Some(DetectorEventKind::Axle))
            {
                assert!(
                    e.acceleration_mps2.is_nan() || e.acceleration_mps2.abs() < 0.1,
                    "{}: axle {} acceleration {}",
                    run.truth.scenario,
                    e.axle_index,
                    e.acceleration_mps2
                );
            }
        }
        // A vehicle is announced as soon as it is complete: right before the
        // next vehicle's first axle, and the last one before the pass end.
        for (i, e) in run.events.iter().enumerate() {
            if e.event_kind() != Some(DetectorEventKind::Vehicle) {
                continue;
            }
            let next = run.events[i + 1..]
                .iter()
                .find(|n| n.pass_id == e.pass_id)
                .map(|n| (n.event_kind(), n.axle_index));
            let after_its_axles = run.events[..i]
                .iter()
                .filter(|a| {
                    a.pass_id == e.pass_id && a.event_kind() == Some(DetectorEventKind::Axle)
                })
                .count() as u32;
            let ok = match next {
                Some((Some(DetectorEventKind::Axle), k)) => {
                    k == e.axle_index + e.axle_count && after_its_axles == k - 1
                }
                Some((Some(DetectorEventKind::Vehicle | DetectorEventKind::PassEnd), _)) => {
                    after_its_axles >= e.axle_index + e.axle_count - 1
                }
                _ => false,
            };
            assert!(
                ok,
                "{}: vehicle {} (axles {}..{}) announced before {next:?} after {after_its_axles} axles",
                run.truth.scenario,
                e.vehicle_index,
                e.axle_index,
                e.axle_index + e.axle_count
            );
        }
        // No vehicle of the library is announced before its end and formed
        // otherwise at it.
        let mut announced = std::collections::BTreeSet::new();
        for e in &run.events {
            if e.event_kind() == Some(DetectorEventKind::Vehicle) {
                assert!(
                    announced.insert((e.pass_id, e.vehicle_index)),
                    "{}: vehicle {} announced twice",
                    run.truth.scenario,
                    e.vehicle_index
                );
            }
        }
        // A train that neither stops nor reverses has its last vehicle
        // announced once it has run on twice a bogie's length (at least
        // 0.2 s) past its last axle and over the site's cribs (2.4 m), not
        // when the quiet rule ends the pass.
        if run.truth.trains.iter().all(|t| !t.stops && !t.reverses) {
            for (i, end) in run.events.iter().enumerate() {
                if end.event_kind() != Some(DetectorEventKind::PassEnd) || end.axle_count == 0 {
                    continue;
                }
                let last_vehicle = run.events[..i].iter().rposition(|e| {
                    e.pass_id == end.pass_id && e.event_kind() == Some(DetectorEventKind::Vehicle)
                });
                let Some(k) = last_vehicle else {
                    panic!("{}: a pass without vehicles", run.truth.scenario);
                };
                let closed_after_s = (run.emitted_at_ns[i] - end.last_axle_t_ns) as f64 * 1e-9;
                let announced_after_s = (run.emitted_at_ns[k] - end.last_axle_t_ns) as f64 * 1e-9;
                let v = end.speed_mps as f64;
                let run_on_s =
                    (2.0 * site.site.detection.bogie_max_axle_spacing_m / v).max(0.2) + 2.4 / v;
                assert!(
                    announced_after_s <= run_on_s + 0.1,
                    "{}: the last vehicle came {announced_after_s:.2} s after the last axle \
                     (the run-on takes {run_on_s:.2} s), the pass end {closed_after_s:.2} s",
                    run.truth.scenario
                );
            }
        }
        // No pass without a train.
        let starts = count_events(run, DetectorEventKind::PassStart);
        assert_eq!(
            starts,
            run.truth.trains.len(),
            "{}: passes started",
            run.truth.scenario
        );
    }
    assert!(
        problems.is_empty(),
        "detection problems:\n{}",
        problems.join("\n")
    );
}

#[test]
fn the_reversing_train_is_one_pass_whose_axles_keep_their_identity() {
    let site = LoadedSite::reference().expect("site");
    let model = wayside_sim_rig::SiteModel::build(&site.site).expect("model");
    let scenario =
        wayside_sim_rig::Scenario::from_file(&repo().join("scenarios/stop-and-reverse.toml"))
            .expect("scenario");
    let run = wayside_lab::accuracy::run_cores(&site, &model, &scenario, "stop-and-reverse")
        .expect("run");
    let truth = &run.truth.trains[0];
    assert!(truth.stops && truth.reverses && !truth.standing_in_crib.is_empty());
    let passes: Vec<_> = run
        .events
        .iter()
        .filter(|e| e.event_kind() == Some(DetectorEventKind::PassEnd))
        .collect();
    assert_eq!(passes.len(), 1, "one pass");
    let axles: Vec<_> = run
        .events
        .iter()
        .filter(|e| e.event_kind() == Some(DetectorEventKind::Axle))
        .collect();
    let reached = truth
        .axles
        .iter()
        .filter(|a| a.station_times_s.iter().any(|s| !s.is_empty()))
        .count();
    assert_eq!(
        axles.len(),
        reached,
        "each axle that reached the site once, not again on the way back"
    );
    // Axles 3–5 crossed while the train braked at 0.5 m/s².
    for a in axles.iter().filter(|a| (3..=5).contains(&a.axle_index)) {
        assert!(
            (a.acceleration_mps2 + 0.5).abs() < 0.15,
            "axle {}: {} m/s²",
            a.axle_index,
            a.acceleration_mps2
        );
    }
    // Identity by order: at every station, axle k's time is nearest to the
    // truth's axle k's first crossing, not to any other axle's.
    for a in &axles {
        for s in 0..truth.axles[0].station_times_s.len() {
            let got = a.station_t_ns[s];
            if got == i64::MIN {
                continue;
            }
            let got = got as f64 * 1e-9;
            let nearest = truth
                .axles
                .iter()
                .filter_map(|ta| {
                    ta.station_times_s[s]
                        .first()
                        .map(|t| (ta.index, (t - got).abs()))
                })
                .min_by(|x, y| x.1.total_cmp(&y.1))
                .map(|x| x.0);
            assert_eq!(
                nearest,
                Some(a.axle_index),
                "axle {} at station {s}",
                a.axle_index
            );
        }
    }
}

/// Source time from the last axle's last crib to the pass end, per pass.
fn close_delays(run: &wayside_lab::accuracy::CoreRun) -> Vec<f64> {
    let mut delays = Vec::new();
    let mut last_axle = i64::MIN;
    for e in &run.events {
        match e.event_kind() {
            Some(DetectorEventKind::Axle) => {
                let n = e.n_stations as usize;
                last_axle = e.station_t_ns[..n]
                    .iter()
                    .copied()
                    .filter(|&t| t != wayside_types::payload::DetectorEvent::NO_TIME)
                    .max()
                    .unwrap_or(e.t_ns);
            }
            Some(DetectorEventKind::PassEnd) => {
                delays.push((e.t_ns - last_axle) as f64 * 1e-9);
            }
            _ => {}
        }
    }
    delays
}

#[test]
fn a_pass_ends_once_the_announced_consist_has_crossed() {
    let mut site = LoadedSite::reference().expect("site");
    let model = wayside_sim_rig::SiteModel::build(&site.site).expect("model");
    let load = |name: &str| {
        wayside_sim_rig::Scenario::from_file(&repo().join(format!("scenarios/{name}.toml")))
            .expect("scenario")
    };
    let quiet_s = site.site.detection.pass_end_quiet_ms as f64 * 1e-3;

    // With the consist telegram: closed within the settling time, not the
    // 3 s quiet rule.
    let commuter = load("commuter-4car-80kmh");
    assert!(commuter.beacon.as_ref().is_some_and(|b| b.consist));
    let run = wayside_lab::accuracy::run_cores(&site, &model, &commuter, "c").expect("run");
    let d = close_delays(&run);
    assert_eq!(d.len(), 1, "{d:?}");
    assert!(d[0] < 0.3, "closed {:.3} s after the last axle", d[0]);
    assert_eq!(count_events(&run, DetectorEventKind::Axle), 16);

    // Without it, the quiet rule.
    let mut plain = commuter.clone();
    if let Some(b) = plain.beacon.as_mut() {
        b.consist = false;
    }
    let run = wayside_lab::accuracy::run_cores(&site, &model, &plain, "p").expect("run");
    let d = close_delays(&run);
    assert_eq!(d.len(), 1, "{d:?}");
    assert!(d[0] >= quiet_s, "closed {:.3} s after the last axle", d[0]);

    // A tag announcing fewer axles than come (3 cars of 4, consistently):
    // with the early close the train would be cut in two; a site that does
    // not trust its tags turns it off and gets one flagged pass.
    let mut short = commuter.clone();
    if let Some(b) = short.beacon.as_mut() {
        b.consist_axles = Some(12);
        b.consist_vehicles = Some(3);
    }
    site.site.detection.close_on_consist = false;
    let run = wayside_lab::accuracy::run_cores(&site, &model, &short, "s").expect("run");
    let ends: Vec<_> = run
        .events
        .iter()
        .filter(|e| e.event_kind() == Some(DetectorEventKind::PassEnd))
        .collect();
    assert_eq!(ends.len(), 1);
    assert_eq!(ends[0].axle_count, 16);
    assert!(ends[0].flags & wayside_types::payload::result_flags::CONSIST_MISMATCH != 0);
}

/// The roster's booking for the commuter scenario's train (operator 3,
/// train 1234, suffix M).
fn booking(suffix: u8, vehicles: u8, axles: u16) -> wayside_types::config::Formation {
    wayside_types::config::Formation {
        operator: 3,
        train_numbers: vec![1200, 1234],
        suffix,
        vehicles,
        axles,
    }
}

/// When each axle of a run reached the site.
fn axle_times(run: &wayside_lab::accuracy::CoreRun) -> Vec<i64> {
    run.events
        .iter()
        .filter(|e| e.event_kind() == Some(DetectorEventKind::Axle))
        .map(|e| e.t_ns)
        .collect()
}

fn pass_ends(run: &wayside_lab::accuracy::CoreRun) -> Vec<&wayside_types::payload::DetectorEvent> {
    run.events
        .iter()
        .filter(|e| e.event_kind() == Some(DetectorEventKind::PassEnd))
        .collect()
}

#[test]
fn a_pass_ends_once_its_booked_formation_has_crossed() {
    use wayside_types::payload::result_flags::CONSIST_MISMATCH;
    let reference = LoadedSite::reference().expect("site");
    let model = wayside_sim_rig::SiteModel::build(&reference.site).expect("model");
    let quiet_s = reference.site.detection.pass_end_quiet_ms as f64 * 1e-3;
    let gap_m = reference.site.detection.formation_close_gap_m;
    let mut commuter =
        wayside_sim_rig::Scenario::from_file(&repo().join("scenarios/commuter-4car-80kmh.toml"))
            .expect("scenario");
    // The beacon names the train but sends no consist telegram.
    if let Some(b) = commuter.beacon.as_mut() {
        b.consist = false;
    }
    let v = commuter.speed_kmh / 3.6;
    let run_with = |formations: Vec<wayside_types::config::Formation>, name: &str| {
        let mut site = reference.clone();
        site.site.formations = formations;
        wayside_lab::accuracy::run_cores(&site, &model, &commuter, name).expect("run")
    };
    let quiet_run = run_with(Vec::new(), "q");
    let d = close_delays(&quiet_run);
    assert_eq!(d.len(), 1, "{d:?}");
    assert!(d[0] >= quiet_s, "closed {:.3} s after the last axle", d[0]);

    // Booked as it runs (for its suffix, or for any suffix): closed once it
    // has run the formation gap past its last axle, not after the quiet
    // rule; the same axles, unflagged.
    for (suffix, name) in [(b'M', "m"), (0, "any")] {
        let run = run_with(vec![booking(suffix, 4, 16)], name);
        let d = close_delays(&run);
        assert_eq!(d.len(), 1, "{name}: {d:?}");
        assert!(
            d[0] >= gap_m / v && d[0] < gap_m / v + 0.15,
            "{name}: closed {:.3} s after the last axle (the gap takes {:.3} s)",
            d[0],
            gap_m / v
        );
        assert_eq!(count_events(&run, DetectorEventKind::Axle), 16, "{name}");
        let ends = pass_ends(&run);
        assert_eq!(ends[0].axle_count, 16, "{name}");
        assert_eq!(ends[0].flags & CONSIST_MISMATCH, 0, "{name}");
        assert_eq!(axle_times(&run), axle_times(&quiet_run), "{name}");
    }

    // Booked for another suffix: not this train, the quiet rule.
    let run = run_with(vec![booking(b'K', 4, 16)], "k");
    let d = close_delays(&run);
    assert!(d[0] >= quiet_s, "closed {:.3} s after the last axle", d[0]);
    assert_eq!(pass_ends(&run)[0].flags & CONSIST_MISMATCH, 0);

    // Booked one car short (a strengthened train): the fourth car's first
    // axle comes 4.1 m after the third car's last, within the formation
    // gap, so the train is not cut in two. One pass, flagged. At 20 km/h
    // the fourth car reaches the first crib 0.36 s after the third has
    // left the last one (the stations span 1.8 m), longer than a consist
    // telegram's settling time (0.2 s): only the gap keeps the train whole.
    for kmh in [80.0, 20.0] {
        let mut slow = commuter.clone();
        slow.speed_kmh = kmh;
        let mut site = reference.clone();
        site.site.formations = vec![booking(b'M', 3, 12)];
        let run = wayside_lab::accuracy::run_cores(&site, &model, &slow, "short").expect("run");
        let ends = pass_ends(&run);
        assert_eq!(ends.len(), 1, "{kmh} km/h");
        assert_eq!(ends[0].axle_count, 16, "{kmh} km/h");
        assert_ne!(ends[0].flags & CONSIST_MISMATCH, 0, "{kmh} km/h");
        assert!(close_delays(&run)[0] >= quiet_s, "{kmh} km/h");
    }

    // Booked one car long: the quiet rule, flagged.
    let run = run_with(vec![booking(b'M', 5, 20)], "long");
    let ends = pass_ends(&run);
    assert_eq!(ends.len(), 1);
    assert_eq!(ends[0].axle_count, 16);
    assert_ne!(ends[0].flags & CONSIST_MISMATCH, 0);
    assert!(close_delays(&run)[0] >= quiet_s);

    // A site that does not trust its roster turns the early close off.
    let mut site = reference.clone();
    site.site.formations = vec![booking(b'M', 4, 16)];
    site.site.detection.close_on_consist = false;
    let run = wayside_lab::accuracy::run_cores(&site, &model, &commuter, "off").expect("run");
    assert!(close_delays(&run)[0] >= quiet_s);
}

#[test]
fn an_unannounced_train_ends_once_the_approach_counter_has_seen_it_all_arrive() {
    let counted = LoadedSite::reference().expect("site");
    let counters = counted
        .site
        .channels_of(wayside_types::config::ChannelKind::AxleCounter)
        .count();
    assert_eq!(counters, 2, "the reference site has a counter on each side");
    let plain = wayside_lab::testing::reference_without_counters();
    let model = wayside_sim_rig::SiteModel::build(&counted.site).expect("model");
    let quiet_s = counted.site.detection.pass_end_quiet_ms as f64 * 1e-3;
    let load = |name: &str| {
        wayside_sim_rig::Scenario::from_file(&repo().join(format!("scenarios/{name}.toml")))
            .expect("scenario")
    };
    // A counter counts once it has been still long enough for anything
    // in its section to have reached the site: the time from the counter
    // to the cribs at the lowest valid speed, plus the quiet time (32 s at
    // the reference site). The trains below start far enough out for that.
    // Its count ends passes once a train from its side has shown it right
    // (ended, by the quiet rule, with the section empty by the count): so
    // each case runs its train twice, and the second is closed on the count.
    let sync_s = counted.site.counter_trust_s(-40.0);
    assert!(
        (sync_s - (40.3 / (5.0 / 3.6) + quiet_s)).abs() < 1e-9,
        "{sync_s}"
    );
    let lead_in = |sc: &mut wayside_sim_rig::Scenario| {
        let extra = sync_s + 45.0 / (sc.speed_kmh / 3.6) + 1.0 - sc.lead_in_s;
        sc.lead_in_s += extra;
        sc.max_duration_s += extra;
        for p in &mut sc.phases {
            p.at_s += extra;
        }
    };
    let twice = |sc: &wayside_sim_rig::Scenario| {
        let mut sc = sc.clone();
        sc.runs = 2;
        sc.run_gap_s = 0.0;
        sc
    };
    // A train the beacon names but does not announce, in either direction,
    // slow and fast, and a 166-axle freight train (whose count wraps past
    // 32767 at the counter): the first run waits for the quiet rule and
    // shows the count right; the second is closed within the settling time
    // after its last axle instead of the quiet time, with the same axles at
    // the same times.
    let mut commuter = load("commuter-4car-80kmh");
    if let Some(b) = commuter.beacon.as_mut() {
        b.consist = false;
    }
    lead_in(&mut commuter);
    let mut decreasing = commuter.clone();
    decreasing.direction = "decreasing".into();
    let mut slow = commuter.clone();
    slow.speed_kmh = 20.0;
    lead_in(&mut slow);
    let mut freight = load("freight-40-uneven");
    freight.beacon = None;
    lead_in(&mut freight);
    for (name, sc, axles) in [
        ("increasing", &commuter, 16),
        ("decreasing", &decreasing, 16),
        ("20 km/h", &slow, 16),
        ("freight", &freight, 166),
    ] {
        let sc = &twice(sc);
        let run = wayside_lab::accuracy::run_cores(&counted, &model, sc, name).expect("run");
        let d = close_delays(&run);
        assert_eq!(d.len(), 2, "{name}: {d:?}");
        assert!(d[0] >= quiet_s, "{name}, first run: {:.3} s", d[0]);
        assert!(
            (0.2..0.35).contains(&d[1]),
            "{name}: closed {:.3} s after the last axle",
            d[1]
        );
        let ends = pass_ends(&run);
        assert!(ends.iter().all(|e| e.axle_count == axles), "{name}");
        assert_eq!(run.detector_stats.counter_trusts, 1, "{name}");
        assert_eq!(run.detector_stats.counter_closes, 1, "{name}");
        assert_eq!(run.detector_stats.counter_resets, 0, "{name}");
        // The health snapshot shows the entry side's counter trusted, its
        // section empty once the train has gone.
        let entry = if sc.direction == "decreasing" {
            "CNT-HI"
        } else {
            "CNT-LO"
        };
        assert_eq!(
            counter_health(&counted, &run, entry),
            ("trusted", 0),
            "{name}"
        );
        let without = wayside_lab::accuracy::run_cores(&plain, &model, sc, name).expect("run");
        let d = close_delays(&without);
        assert!(
            d.iter().all(|&d| d >= quiet_s),
            "{name} without counters: {d:?} s"
        );
        assert_eq!(axle_times(&run), axle_times(&without), "{name}");
    }

    // A train that stops at a signal with its first cars in the section
    // (head 10 m short of the cribs) and stands longer than it takes a
    // counter to start counting, run twice: the first time shows the count
    // right (the quiet rule), the second time the trusted count keeps the
    // standing axles however long they stand, and the train is one pass,
    // closed on the count.
    let stand = |sc: &mut wayside_sim_rig::Scenario, brake: f64, from_s: f64| {
        let v = sc.speed_kmh / 3.6;
        sc.phases = vec![
            wayside_sim_rig::Phase {
                at_s: from_s,
                duration_s: v / brake,
                accel_mps2: -brake,
            },
            wayside_sim_rig::Phase {
                at_s: from_s + v / brake + 40.0,
                duration_s: v / brake,
                accel_mps2: brake,
            },
        ];
        sc.max_duration_s += 60.0;
    };
    let stop_at_m = -10.0;
    let mut standing = twice(&slow);
    let v = standing.speed_kmh / 3.6;
    let x0 = -0.7 - v * standing.lead_in_s;
    stand(
        &mut standing,
        0.5,
        (stop_at_m - v * v / (2.0 * 0.5) - x0) / v,
    );
    let run = wayside_lab::accuracy::run_cores(&counted, &model, &standing, "stand").expect("run");
    let ends = pass_ends(&run);
    assert_eq!(
        ends.iter().map(|e| e.axle_count).collect::<Vec<_>>(),
        [16, 16]
    );
    assert!(close_delays(&run)[0] >= quiet_s);
    assert_eq!(run.detector_stats.counter_trusts, 1);
    assert_eq!(run.detector_stats.counter_closes, 1);
    assert_eq!(run.detector_stats.counter_resets, 0);

    // The same train already standing there when the detector starts: the
    // still section is taken as empty, though it holds the train's first
    // axles. Closed on that count, the pass would end that many axles
    // early and the rest would make a second pass; it waits for the quiet
    // rule instead, and the count is found short.
    let mut at_start = slow.clone();
    let brake = 1.0;
    at_start.lead_in_s = (-0.7 - (stop_at_m - v * v / (2.0 * brake))) / v;
    stand(&mut at_start, brake, 0.0);
    let run =
        wayside_lab::accuracy::run_cores(&counted, &model, &at_start, "at start").expect("run");
    let ends = pass_ends(&run);
    assert_eq!(ends.iter().map(|e| e.axle_count).collect::<Vec<_>>(), [16]);
    assert!(close_delays(&run)[0] >= quiet_s);
    assert_eq!(run.detector_stats.counter_trusts, 0);
    assert_eq!(run.detector_stats.counter_closes, 0);
    assert_eq!(run.detector_stats.counter_resets, 1);
    assert_eq!(counter_health(&counted, &run, "CNT-LO").0, "unknown");

    // With the library's usual lead-in (4 s), the counter has not been
    // still long enough to be trusted (at 20 km/h, the train is even across
    // it when the log starts, and its count is short): the quiet rule.
    let mut unseen = slow.clone();
    unseen.lead_in_s = 4.0;
    let run = wayside_lab::accuracy::run_cores(&counted, &model, &unseen, "unseen").expect("run");
    let d = close_delays(&run);
    assert_eq!(d.len(), 1, "{d:?}");
    assert!(d[0] >= quiet_s, "closed {:.3} s after the last axle", d[0]);
    assert_eq!(pass_ends(&run)[0].axle_count, 16);
    assert_eq!(run.detector_stats.counter_closes, 0);

    // An evaluator whose count froze (it reports, but counts nothing): the
    // train reaches the site uncounted, waits for the quiet rule, and the
    // section is not trusted again until it is next found empty.
    let mut frozen = commuter.clone();
    frozen
        .sensors
        .stuck_channels
        .push(wayside_sim_rig::StuckChannel {
            id: "CNT-LO".into(),
            value: 1234.0,
        });
    let run = wayside_lab::accuracy::run_cores(&counted, &model, &frozen, "frozen").expect("run");
    let d = close_delays(&run);
    assert!(d[0] >= quiet_s, "closed {:.3} s after the last axle", d[0]);
    assert_eq!(pass_ends(&run)[0].axle_count, 16);
    assert_eq!(run.detector_stats.counter_closes, 0);
    assert_eq!(run.detector_stats.counter_resets, 1);

    // A train that stops on the site and goes back out the way it came is
    // never closed early.
    let mut reverse = load("stop-and-reverse");
    lead_in(&mut reverse);
    let run = wayside_lab::accuracy::run_cores(&counted, &model, &reverse, "rev").expect("run");
    assert_eq!(run.detector_stats.counter_closes, 0);
    assert_eq!(pass_ends(&run).len(), 1);

    // Trains one after the other: each is a pass of its own with all its
    // axles; the first shows the count right, the others are closed on it.
    let mut two = load("two-trains-quick-succession");
    two.runs = 3;
    lead_in(&mut two);
    let run = wayside_lab::accuracy::run_cores(&counted, &model, &two, "two").expect("run");
    let ends = pass_ends(&run);
    let without = wayside_lab::accuracy::run_cores(&plain, &model, &two, "two").expect("run");
    let counts = |e: &[&wayside_types::payload::DetectorEvent]| -> Vec<u32> {
        e.iter().map(|e| e.axle_count).collect()
    };
    assert_eq!(counts(&ends), counts(&pass_ends(&without)));
    assert_eq!(ends.len(), 3, "{:?}", counts(&ends));
    assert_eq!(run.detector_stats.counter_trusts, 1);
    assert_eq!(run.detector_stats.counter_closes, 2);
}

/// An approach counter's trust and section in a run's last health snapshot.
fn counter_health(
    site: &LoadedSite,
    run: &wayside_lab::accuracy::CoreRun,
    id: &str,
) -> (&'static str, i32) {
    let h = run.detector_health.as_ref().expect("health");
    let idx = site
        .site
        .channels
        .iter()
        .position(|c| c.id == id)
        .expect("channel");
    let i = (0..h.n_channels as usize)
        .find(|&i| h.channel[i] as usize == idx)
        .unwrap_or_else(|| panic!("{id} not in the health snapshot"));
    (
        wayside_types::payload::counter_trust::name(h.counter_trust[i]),
        h.section_axles[i],
    )
}

/// Scenario logs one after the other on one clock, `gap_s` apart (no frames
/// in between), as a running appliance sees its traffic.
fn back_to_back(names: &[&str], gap_s: f64) -> String {
    let site = LoadedSite::reference().expect("site");
    let model = wayside_sim_rig::SiteModel::build(&site.site).expect("model");
    let mut out = String::new();
    let mut last: Option<f64> = None;
    for name in names {
        let sc =
            wayside_sim_rig::Scenario::from_file(&repo().join(format!("scenarios/{name}.toml")))
                .expect("scenario");
        let mut sink = wayside_sim_rig::LogSink { out: Vec::new() };
        wayside_sim_rig::generate_into(&site.site, &site.wire, &model, &sc, name, &mut sink)
            .expect("generate");
        let text = String::from_utf8(sink.out).expect("utf-8");
        let mut shift = None;
        for line in text.lines() {
            let Some((t, tail)) = line.strip_prefix('(').and_then(|r| r.split_once(')')) else {
                continue;
            };
            let Ok(t) = t.parse::<f64>() else { continue };
            let s = *shift.get_or_insert_with(|| last.map_or(0.0, |l| l + gap_s - t));
            let t = t + s;
            last = Some(last.map_or(t, |l| l.max(t)));
            out.push_str(&format!("({t:.6}){tail}\n"));
        }
    }
    out
}

#[test]
fn a_train_that_stopped_and_reversed_out_is_closed_before_the_next_train() {
    // The reversing train leaves wheels' pulses held while it stands; once it
    // has gone and the site has been quiet, its pass must end, not wait for
    // (and swallow) the next train.
    let site = LoadedSite::reference().expect("site");
    let text = back_to_back(&["stop-and-reverse", "commuter-4car-80kmh"], 150.0);
    let run = wayside::cores::run_log(&site, &text);
    let ends: Vec<(u32, String)> = run
        .events
        .iter()
        .filter(|e| e.event_kind() == Some(DetectorEventKind::PassEnd))
        .map(|e| {
            (
                e.axle_count,
                e.train.train_number_text().unwrap_or_default(),
            )
        })
        .collect();
    assert_eq!(
        ends,
        vec![(6, "941".to_string()), (16, "1234M".to_string())],
        "passes (axles, train)"
    );
}

/// `text` without the frames of bus `iface` from `from_s` to `to_s` after
/// its first frame: the bus was down.
fn without_bus(text: &str, iface: &str, from_s: f64, to_s: f64) -> String {
    let mut t0 = None;
    let mut out = String::with_capacity(text.len());
    for line in text.lines() {
        let t = line
            .strip_prefix('(')
            .and_then(|r| r.split_once(')'))
            .and_then(|(t, _)| t.parse::<f64>().ok());
        if let Some(t) = t {
            let rel = t - *t0.get_or_insert(t);
            if (from_s..to_s).contains(&rel) && line.split_whitespace().nth(1) == Some(iface) {
                continue;
            }
        }
        out.push_str(line);
        out.push('\n');
    }
    out
}

#[test]
fn a_bus_outage_in_the_middle_of_a_train_neither_merges_trains_nor_invents_one() {
    // can0 carries one rail's bridges. It goes down at moments spread over
    // the first commuter's time on the site (some with a wheel in a can0
    // crib), and comes back either 2 s later, in the middle of the train, or
    // only with the next commuter 9.5 s after the first one's log ended. The
    // standstill timeout is 10 s, as on the vcan rig, where a bridge that
    // went down under a wheel and resumed low with the next train dated the
    // first train's last wheel to the next train's arrival: the two merged.
    // A bridge back in the middle of a train saw only its last wheels, which
    // formed a pass without axles, reported as a train.
    let mut site = LoadedSite::reference().expect("site");
    site.site.detection.standstill_timeout_s = 10.0;
    let text = back_to_back(&["commuter-4car-80kmh", "commuter-4car-80kmh"], 9.5);
    // When the first train's axles crossed, after the log's first frame.
    let clean = wayside::cores::run_log(&site, &text);
    let t0 = text
        .lines()
        .next()
        .and_then(|l| l.strip_prefix('(')?.split_once(')')?.0.parse::<f64>().ok())
        .expect("first frame time");
    // (Each axle is published when it has crossed and again, corrected, at
    // the pass end.)
    let mut axles: Vec<f64> = clean
        .results
        .iter()
        .filter(|r| r.result_kind() == Some(ResultKind::Axle))
        .map(|r| r.t_ns as f64 * 1e-9 - t0)
        .collect();
    axles.sort_by(f64::total_cmp);
    axles.dedup();
    assert_eq!(axles.len(), 32, "two commuters of 16 axles");
    let (first_s, last_s) = (axles[0], axles[15]);
    // The bus comes back with the second log's first frames.
    let times: Vec<f64> = text
        .lines()
        .filter_map(|l| l.strip_prefix('(')?.split_once(')')?.0.parse::<f64>().ok())
        .collect();
    let next_train_s = times
        .windows(2)
        .find(|w| w[1] - w[0] > 5.0)
        .map(|w| w[1] - t0 - 0.001)
        .expect("the gap between the logs");
    let mut problems = Vec::new();
    for k in 0..16 {
        let down_s = first_s - 0.05 + (last_s - first_s) * k as f64 / 15.0;
        for up_s in [down_s + 2.0, next_train_s - 0.01] {
            let run = wayside::cores::run_log(&site, &without_bus(&text, "can0", down_s, up_s));
            let passes: Vec<_> = run
                .results
                .iter()
                .filter(|r| r.result_kind() == Some(ResultKind::Pass))
                .collect();
            let case = format!("can0 down {down_s:.2}-{up_s:.2} s");
            let [first, second] = passes.as_slice() else {
                problems.push(format!(
                    "{case}: {} passes reported ({:?} axles)",
                    passes.len(),
                    passes.iter().map(|p| p.axle_count).collect::<Vec<_>>()
                ));
                continue;
            };
            // The first train: its can0 wheels without data, said so.
            let cut = down_s < last_s && first.flags & result_flags::DATA_GAP == 0;
            if cut || first.train.train_number_text().as_deref() != Some("1234M") {
                problems.push(format!(
                    "{case}: the first train is not 1234M flagged data_gap (flags {:#x})",
                    first.flags
                ));
            }
            // The second: whole, untouched by the first.
            if second.axle_count != 16
                || second.flags & (result_flags::DATA_GAP | result_flags::CONSIST_MISMATCH) != 0
                || second.train.train_number_text().as_deref() != Some("1234M")
            {
                problems.push(format!(
                    "{case}: the second train has {} axles, flags {:#x}",
                    second.axle_count, second.flags
                ));
            }
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

/// `text` with the frames of bus `iface` whose times fall in
/// `[from_s, from_s + stall_s)` after the first frame delivered only at the
/// end of that window, after the other bus's frames (their times kept): the
/// bus's reader stalled and then read its socket's queue in a burst.
fn with_stalled_bus(text: &str, iface: &str, from_s: f64, stall_s: f64) -> String {
    let mut t0 = None;
    let mut lines: Vec<(f64, usize, &str)> = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let Some(t) = line
            .strip_prefix('(')
            .and_then(|r| r.split_once(')'))
            .and_then(|(t, _)| t.parse::<f64>().ok())
        else {
            continue;
        };
        let rel = t - *t0.get_or_insert(t);
        let stalled = (from_s..from_s + stall_s).contains(&rel)
            && line.split_whitespace().nth(1) == Some(iface);
        let delivered = if stalled { from_s + stall_s } else { rel };
        lines.push((delivered, k, line));
    }
    lines.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    lines.iter().map(|(_, _, l)| format!("{l}\n")).collect()
}

/// Vertical wheel loads by axle (rail A, rail B), the corrected axles
/// (published again at the pass end) replacing the first ones.
fn wheel_loads(run: &wayside::cores::LogRun) -> Vec<f32> {
    let mut by_axle = std::collections::BTreeMap::new();
    for r in run
        .results
        .iter()
        .filter(|r| r.result_kind() == Some(ResultKind::Axle))
    {
        by_axle.insert(r.axle_index, r.wheels.map(|w| w.vertical_kn));
    }
    by_axle.values().flatten().copied().collect()
}

/// Wheel loads of the `n`th pass of a run (in the order the passes ended),
/// axle by axle, rail A then B.
fn wheel_loads_of_pass(run: &wayside::cores::LogRun, n: usize) -> Vec<f32> {
    let Some(id) = run
        .events
        .iter()
        .filter(|e| e.event_kind() == Some(DetectorEventKind::PassEnd) && e.axle_count > 0)
        .nth(n)
        .map(|e| e.pass_id)
    else {
        return Vec::new();
    };
    let mut by_axle = std::collections::BTreeMap::new();
    for r in run
        .results
        .iter()
        .filter(|r| r.result_kind() == Some(ResultKind::Axle) && r.pass_id == id)
    {
        by_axle.insert(r.axle_index, r.wheels.map(|w| w.vertical_kn));
    }
    by_axle.values().flatten().copied().collect()
}

/// Wheel loads (axle by axle, rail A then B) that differ from the
/// reference's by more than 0.1 %, or one signal count of a vertical
/// bridge (0.2 uV/V at 0.36 kN per uV/V) where that is more.
fn load_differences(case: &str, got: &[f32], reference: &[f32]) -> Vec<String> {
    if got.len() != reference.len() {
        return vec![format!(
            "{case}: {} loads, not {}",
            got.len(),
            reference.len()
        )];
    }
    let count_kn = 0.2 * 0.36;
    got.iter()
        .zip(reference)
        .enumerate()
        .filter(|(_, (a, b))| (*a - *b).abs() > (1e-3 * b.abs()).max(count_kn + 1e-4))
        .map(|(i, (a, b))| {
            format!(
                "{case}: axle {} rail {}: {a:.3} kN, not {b:.3}",
                i / 2 + 1,
                ["A", "B"][i % 2]
            )
        })
        .collect()
}

#[test]
fn a_train_sent_moments_after_another_by_a_restarted_sender_is_measured_in_full() {
    // On the vcan rig the freight train is sent 1.8 s after the commuter by
    // a new `sim-rig live`, whose counters start afresh: counted on from
    // the old ones, the groups' samples sat up to 1.75 s from their
    // instants, and every freight wheel read 0 kN instead of 100. A
    // converter that restarts does the same. Its frames must start new
    // timelines: the freight's loads as when it is sent alone (live
    // blocks; within 0.1 %, or one signal count).
    let site = LoadedSite::reference().expect("site");
    let alone = wayside::cores::run_log_spanned(
        &site,
        &back_to_back(&["freight-no-beacon"], 0.0),
        Some(wayside_acquisition::LIVE_BLOCK_SPAN_NS),
    );
    let reference = wheel_loads_of_pass(&alone, 0);
    assert_eq!(reference.len(), 48);
    let mut problems = Vec::new();
    // From a few counter laps to just under the fill limit (beyond it a
    // gap always starts a new timeline).
    let commuter = back_to_back(&["commuter-4car-80kmh"], 0.0);
    let end = commuter
        .lines()
        .filter_map(|l| l.strip_prefix('(')?.split_once(')')?.0.parse::<f64>().ok())
        .fold(f64::NEG_INFINITY, f64::max);
    let freight = back_to_back(&["freight-no-beacon"], 0.0);
    // The new sender as on the rig: 20 ms late after its first frame, then
    // catching up at 75 us a frame (they are due every 83 us).
    let late_start = as_sent_by_a_slow_sender(&freight, 20.0, |_| 75.0);
    for (gap_s, sent) in [
        (0.3, &freight),
        (1.0, &freight),
        (1.7965, &freight),
        (1.95, &freight),
        (1.7965, &late_start),
    ] {
        let first = sent
            .lines()
            .find_map(|l| l.strip_prefix('(')?.split_once(')')?.0.parse::<f64>().ok())
            .expect("frames");
        let mut text = commuter.clone();
        for line in sent.lines() {
            let Some((t, tail)) = line.strip_prefix('(').and_then(|r| r.split_once(')')) else {
                continue;
            };
            let Ok(t) = t.parse::<f64>() else { continue };
            text.push_str(&format!("({:.6}){tail}\n", t - first + end + gap_s));
        }
        let case = if std::ptr::eq(sent, &late_start) {
            format!("gap {gap_s} s, the sender late at first")
        } else {
            format!("gap {gap_s} s")
        };
        let run = wayside::cores::run_log_spanned(
            &site,
            &text,
            Some(wayside_acquisition::LIVE_BLOCK_SPAN_NS),
        );
        if run.lost_frames != 0 {
            problems.push(format!("{case}: {} frames counted lost", run.lost_frames));
        }
        problems.extend(load_differences(
            &case,
            &wheel_loads_of_pass(&run, 1),
            &reference,
        ));
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn a_bus_delivered_late_in_a_burst_is_waited_for_not_dropped_from_the_pass() {
    // On the vcan rig can0 fell silent for 0.4 s in the middle of a
    // commuter (the guest under emulation) and the pass came out with 14
    // axles in 6 vehicles. A reader that stalls and then reads its queue
    // (the frames keep their kernel times) leaves the bridges of one bus
    // several axles behind the other's for a while: that alone must not
    // cost an axle or a wheel load. (It does not: what went wrong on the
    // rig is still open; this guards the delivery order.)
    let site = LoadedSite::reference().expect("site");
    let text = back_to_back(&["commuter-4car-80kmh"], 0.0);
    let clean = wayside::cores::run_log(&site, &text);
    let reference = wheel_loads(&clean);
    assert_eq!(reference.len(), 32);
    let first_s = {
        let t0 = text
            .lines()
            .next()
            .and_then(|l| l.strip_prefix('(')?.split_once(')')?.0.parse::<f64>().ok())
            .expect("first frame time");
        let t = clean
            .results
            .iter()
            .filter(|r| r.result_kind() == Some(ResultKind::Axle))
            .map(|r| r.t_ns)
            .min()
            .expect("axles");
        t as f64 * 1e-9 - t0
    };
    let mut problems = Vec::new();
    for stall_s in [0.2, 0.4, 0.7] {
        for k in 0..6 {
            let from_s = first_s - 0.2 + 0.5 * k as f64;
            let run =
                wayside::cores::run_log(&site, &with_stalled_bus(&text, "can0", from_s, stall_s));
            let case = format!("can0 stalled {stall_s} s from {from_s:.2} s");
            let passes: Vec<_> = run
                .results
                .iter()
                .filter(|r| r.result_kind() == Some(ResultKind::Pass))
                .collect();
            let [p] = passes.as_slice() else {
                problems.push(format!("{case}: {} passes", passes.len()));
                continue;
            };
            // Each vehicle is published twice: once its bogies are complete,
            // and corrected at the pass end.
            let vehicles = run
                .results
                .iter()
                .filter(|r| r.result_kind() == Some(ResultKind::Vehicle))
                .map(|r| r.vehicle_index)
                .collect::<std::collections::BTreeSet<_>>()
                .len();
            if p.axle_count != 16 || vehicles != 4 || p.flags & result_flags::CONSIST_MISMATCH != 0
            {
                problems.push(format!(
                    "{case}: {} axles, {vehicles} vehicles, flags {:#x}",
                    p.axle_count, p.flags
                ));
                continue;
            }
            let got = wheel_loads(&run);
            let worst = got
                .iter()
                .zip(&reference)
                .map(|(a, b)| ((a - b) / b).abs())
                .fold(0.0f32, f32::max);
            if got.len() != reference.len() || worst > 1e-3 {
                problems.push(format!(
                    "{case}: wheel loads differ by up to {:.3} %",
                    worst * 100.0
                ));
            }
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

/// The log as a sender that cannot keep up would put it on the buses:
/// frames in their order, none before its time, each `cost_us(k)` after the
/// previous one at the earliest (`k`: the frame's sample period), and the
/// second frame `stall_ms` late (the sender stalled right after its first).
fn as_sent_by_a_slow_sender(text: &str, stall_ms: f64, cost_us: impl Fn(i64) -> f64) -> String {
    let mut out = String::with_capacity(text.len());
    let mut t0 = None;
    let mut sent = f64::NEG_INFINITY;
    for (n, line) in text.lines().enumerate() {
        let Some((t, rest)) = line
            .strip_prefix('(')
            .and_then(|r| r.split_once(')'))
            .and_then(|(t, rest)| Some((t.parse::<f64>().ok()?, rest)))
        else {
            continue;
        };
        let k = ((t - *t0.get_or_insert(t)) / 0.0005) as i64;
        sent = match n {
            0 => t,
            1 => t + stall_ms * 1e-3,
            _ => t.max(sent + cost_us(k) * 1e-6),
        };
        out.push_str(&format!("({sent:.6}){rest}\n"));
    }
    out
}

#[test]
fn a_sender_that_falls_behind_and_catches_up_only_briefly_costs_no_wheel_load() {
    // On the vcan rig, with the emulated guest up to 1.9 s behind: the
    // simulator stalled right after its first frame and then fell behind
    // and caught up, on time only briefly each time. The buses' clocks
    // settled milliseconds apart, so each rail's crib windows slid off its
    // flat tops and every wheel of the commuter read up to 0.7 % low. The
    // clocks must settle on the earliest frames together: live blocks, the
    // loads within 0.1 % (or one signal count) of the log's own times.
    let site = LoadedSite::reference().expect("site");
    let text = back_to_back(&["commuter-4car-80kmh"], 0.0);
    let clean = wayside::cores::run_log(&site, &text);
    let reference = wheel_loads(&clean);
    assert_eq!(reference.len(), 32);
    let mut problems = Vec::new();
    // 90 us a frame (12 000 frames/s come every 83 us) for 435 ms of every
    // 500, then 30 us: 35 ms behind, then on time for about 20 ms. With 450
    // of every 500 ms slow, the sender is never on time again after its
    // first frame (before the warm-up anchor: 14 % low).
    for (stall_ms, slow_periods) in [(5.0, 870), (10.0, 870), (10.0, 900)] {
        let cost = |k: i64| if k % 1000 < slow_periods { 90.0 } else { 30.0 };
        let sent = as_sent_by_a_slow_sender(&text, stall_ms, cost);
        let run = wayside::cores::run_log_spanned(
            &site,
            &sent,
            Some(wayside_acquisition::LIVE_BLOCK_SPAN_NS),
        );
        let case = format!("stall {stall_ms} ms, slow {slow_periods}");
        problems.extend(load_differences(&case, &wheel_loads(&run), &reference));
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}
