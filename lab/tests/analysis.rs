//! The analysers' accuracy over the scenario library against the ground
//! truth (the acceptance figures of the analyser issue that are built).

use wayside_acquisition::LoadedSite;
use wayside_lab::accuracy::{Stat, evaluate_library, run_cores};
use wayside_sim_rig::{Scenario, SiteModel};
use wayside_types::payload::{
    DetectorEvent, ResultKind, ResultMessage, alarm_codes, result_flags, wheel_flags,
};

use crate::repo;

#[test]
fn library_results_are_within_the_stated_tolerances() {
    let site = LoadedSite::reference().expect("site");
    let runs = evaluate_library(&site, &repo().join("scenarios")).expect("library");
    let scores: Vec<_> = runs.iter().flat_map(|(_, _, s)| s.iter()).collect();
    let pooled = |f: &dyn Fn(&wayside_lab::accuracy::TrainScore) -> &Vec<f64>| {
        Stat::of(
            &scores
                .iter()
                .flat_map(|t| f(t).iter().copied())
                .collect::<Vec<_>>(),
        )
    };
    // Vertical wheel load from 5 to 250 km/h: bias below 0.5 %, 2σ below 2 %.
    let w = pooled(&|t| &t.wheel_err_pct);
    assert!(w.n > 1000, "{} wheels", w.n);
    assert!(w.bias.abs() < 0.5 && w.two_sigma < 2.0, "wheel load {w:?}");
    // Train mass within 0.5 % (the silent-bus scenario has one rail only).
    for t in scores.iter().filter(|t| t.scenario != "silent-bus") {
        if let Some(m) = t.mass_err_pct {
            assert!(
                m.abs() < 0.5,
                "{} run {}: mass {m:+.3} %",
                t.scenario,
                t.run
            );
        }
    }
    // Lateral force within 2 % of a 100 kN full scale + 1 kN; Q/P within 0.03
    // where the wheel carries at least 20 kN.
    let l = pooled(&|t| &t.lateral_err_kn);
    assert!(l.n > 1000 && l.max_abs < 3.0, "lateral {l:?}");
    let q = pooled(&|t| &t.qp_err);
    assert!(q.n > 1000 && q.max_abs < 0.03, "Q/P {q:?}");
    // Vehicle imbalance within 1 percentage point; axlebox temperature within 3 K.
    let i = pooled(&|t| &t.imbalance_err_pp);
    assert!(i.n > 100 && i.max_abs < 1.0, "imbalance {i:?}");
    let b = pooled(&|t| &t.box_err_k);
    assert!(b.n > 1000 && b.max_abs < 3.0, "box temperature {b:?}");
    // Per bogie: left/right and diagonal imbalance within 1 point, except
    // the bogies carrying a flat wheel (its impacts disturb the flat tops;
    // its vertical load is within 5 %).
    for t in scores.iter().filter(|t| !t.scenario.starts_with("flat-")) {
        for e in t
            .bogie_imbalance_err_pp
            .iter()
            .chain(&t.bogie_diagonal_err_pp)
        {
            assert!(
                e.abs() < 1.0,
                "{} run {}: bogie {e:+.2} pp",
                t.scenario,
                t.run
            );
        }
    }
    let bi = pooled(&|t| &t.bogie_imbalance_err_pp);
    assert!(bi.n > 200 && bi.max_abs < 1.5, "bogie imbalance {bi:?}");
    // Unloading ratio per axle within 0.03 (same wheel loads).
    let u = pooled(&|t| &t.unloading_err);
    assert!(u.n > 500 && u.max_abs < 0.03, "unloading {u:?}");
    // Peak derailment coefficient over the lateral flat tops: within 0.1 (the
    // peak of noisy samples sits above the true peak; light empty wagons).
    let qp = pooled(&|t| &t.qp_peak_err);
    assert!(
        qp.n > 1000 && qp.max_abs < 0.1 && qp.bias.abs() < 0.03,
        "peak Q/P {qp:?}"
    );
    // Circumference coverage at the nominal diameter: within 0.06 of what the
    // truth diameter gives, where no frames were lost.
    for t in scores
        .iter()
        .filter(|t| !["can-burst-loss", "faulty-log-40kmh"].contains(&t.scenario.as_str()))
    {
        let c = Stat::of(&t.coverage_err);
        assert!(c.max_abs < 0.06, "{} coverage {c:?}", t.scenario);
    }
    // Flats: the dynamic peak within 10 % of the peak the cribs could see.
    let fp = pooled(&|t| &t.flat_peak_err_pct);
    assert!(fp.n >= 2 && fp.max_abs < 10.0, "flat peak {fp:?}");
    // Rail accelerometer: every flat that struck near it stands well above
    // every healthy wheel's envelope.
    let flats: Vec<f64> = scores
        .iter()
        .flat_map(|t| t.accel_flat_mps2.clone())
        .collect();
    let healthy = pooled(&|t| &t.accel_healthy_mps2);
    let threshold = site.site.thresholds.flat_rail_acceleration_mps2;
    assert!(
        !flats.is_empty() && flats.iter().all(|f| *f > threshold),
        "{flats:?}"
    );
    assert!(healthy.n > 1000, "{healthy:?}");
    // No axle the detector timed over the whole site contradicts its
    // detection (light empty wagons, unloaded wheels in curves and flats
    // included), and no pass is flagged. (An axle that reached only the
    // first stations before its train reversed has no load to measure.)
    let partial = result_flags::INCOMPLETE_STATIONS | result_flags::DIRECTION_UNKNOWN;
    for (_, run, _) in &runs {
        for r in &run.results {
            if r.flags & result_flags::IMPLAUSIBLE_LOADS != 0 {
                assert!(
                    r.result_kind() == Some(ResultKind::Axle) && r.flags & partial != 0,
                    "{}: {:?} {} flagged implausible ({:#x})",
                    run.truth.scenario,
                    r.result_kind(),
                    r.axle_index,
                    r.flags
                );
            }
        }
    }
}

/// Detector events that disagree with the samples (the samples' timing gone
/// wrong, as when acquisition put a group's samples off their instants):
/// each wheel's window falls between the wheels and reads about nothing.
/// Those loads are flagged implausible, raise no alarm, and the report is
/// not valid; the same train timed right has no such flag.
#[test]
fn loads_that_contradict_their_detection_are_flagged_not_reported_as_measured() {
    let site = LoadedSite::reference().expect("site");
    let model = SiteModel::build(&site.site).expect("model");
    // The unevenly loaded freight (60 km/h): timed right, it raises
    // imbalance alarms.
    let sc =
        Scenario::from_file(&repo().join("scenarios/freight-40-uneven.toml")).expect("scenario");
    let mut sink = wayside_sim_rig::LogSink { out: Vec::new() };
    wayside_sim_rig::generate_into(&site.site, &site.wire, &model, &sc, "f", &mut sink)
        .expect("generate");
    let text = String::from_utf8(sink.out).expect("utf-8");
    let kinds = |run: &wayside::cores::LogRun, kind: ResultKind| -> Vec<ResultMessage> {
        run.results
            .iter()
            .filter(|r| r.result_kind() == Some(kind))
            .copied()
            .collect()
    };
    let right = wayside::cores::run_log(&site, &text);
    let axles = kinds(&right, ResultKind::Axle);
    assert!(axles.len() >= 24, "{} axle results", axles.len());
    assert!(
        right
            .results
            .iter()
            .all(|r| r.flags & result_flags::IMPLAUSIBLE_LOADS == 0),
        "flagged when timed right"
    );
    assert!(
        !kinds(&right, ResultKind::Alarm).is_empty(),
        "the freight raises alarms"
    );

    // Every axle's times 55 ms late: at 60 km/h the wheels have run 0.92 m
    // on, and the windows fall midway between the wheels of a bogie (1.8
    // and 1.9 m apart) or in the gap behind it.
    let late = 55_000_000;
    let wrong = wayside::cores::run_log_edited(&site, &text, None, &mut |e| {
        if e.event_kind() == Some(wayside_types::payload::DetectorEventKind::Axle) {
            e.t_ns += late;
            for t in &mut e.station_t_ns[..e.n_stations as usize] {
                if *t != DetectorEvent::NO_TIME {
                    *t += late;
                }
            }
        }
    });
    // The last published result of each axle (corrected at the pass end).
    let mut last: std::collections::BTreeMap<u32, ResultMessage> = Default::default();
    for r in kinds(&wrong, ResultKind::Axle) {
        last.insert(r.axle_index, r);
    }
    let indexes: std::collections::BTreeSet<u32> = axles.iter().map(|r| r.axle_index).collect();
    assert_eq!(last.len(), indexes.len());
    let on = site.site.detection.wheel_on_kn as f32;
    for r in last.values() {
        let sum = r.wheels[0].vertical_kn + r.wheels[1].vertical_kn;
        assert!(
            sum < on,
            "axle {}: {sum} kN between the wheels",
            r.axle_index
        );
        assert_ne!(
            r.flags & result_flags::IMPLAUSIBLE_LOADS,
            0,
            "axle {}",
            r.axle_index
        );
        assert!(
            r.wheels
                .iter()
                .all(|w| w.flags & wheel_flags::IMPLAUSIBLE != 0),
            "axle {}",
            r.axle_index
        );
        assert!(r.imbalance_percent.is_nan(), "axle {}", r.axle_index);
    }
    let alarms = kinds(&wrong, ResultKind::Alarm);
    assert!(
        alarms.is_empty(),
        "alarms from implausible loads: {:?}",
        alarms.iter().map(|a| a.alarm.code).collect::<Vec<_>>()
    );
    let pass = kinds(&wrong, ResultKind::Pass);
    assert_eq!(pass.len(), 1);
    assert_ne!(pass[0].flags & result_flags::IMPLAUSIBLE_LOADS, 0);
    for v in kinds(&wrong, ResultKind::Vehicle) {
        assert!(
            v.imbalance_percent.is_nan() || v.imbalance_percent == 0.0,
            "vehicle {}",
            v.vehicle_index
        );
    }
}

/// The curve scenario's short flange hit over a lateral crib: the Japanese
/// short-event rule bounds the event by the samples on either side and
/// relaxes the limit to 0.04 / t; the advisory level is raised, the limit
/// level is not.
#[test]
fn a_short_flange_hit_is_judged_by_the_short_event_rule() {
    let site = LoadedSite::reference().expect("site");
    let model = SiteModel::build(&site.site).expect("model");
    let scenario =
        Scenario::from_file(&repo().join("scenarios/curve-400m-lateral.toml")).expect("scenario");
    let run = run_cores(&site, &model, &scenario, "curve").expect("run");
    let train = &run.truth.trains[0];
    let th = &site.site.thresholds;
    let mut axles = std::collections::BTreeMap::new();
    for r in run
        .results
        .iter()
        .filter(|r| r.result_kind() == Some(ResultKind::Axle))
    {
        axles.insert(r.axle_index, *r);
    }
    let mut checked = 0;
    for ta in &train.axles {
        for (k, tw) in ta.wheels.iter().enumerate() {
            // Events the lateral cribs saw (a spike between them is not).
            if !(tw.qp_event_s > 0.0
                && tw.qp_event_s.is_finite()
                && tw.qp_peak_seen > th.derailment_coefficient[1])
            {
                continue;
            }
            let w = axles[&ta.index].wheels[k];
            let period_s = 1.0 / 2000.0;
            assert!(w.flags & wheel_flags::QP_EVENT_UNBOUNDED == 0, "{w:?}");
            let event_s = w.qp_event_ms as f64 / 1e3;
            // The bound is never shorter than the truth (it would relax the
            // limit too far) and at most two sample periods longer.
            assert!(
                event_s >= tw.qp_event_s - 0.2 * period_s
                    && event_s <= tw.qp_event_s + 2.0 * period_s + 0.5e-3,
                "event {event_s} s against {} s: {w:?} {tw:?}",
                tw.qp_event_s
            );
            let want_limit = th.qp_short_event_coefficient_s / event_s;
            assert!((w.qp_limit as f64 - want_limit).abs() < 1e-3 && w.qp_limit > 0.8);
            assert!(
                (w.qp_peak as f64 - tw.qp_peak_seen).abs() < 0.05,
                "{w:?} {tw:?}"
            );
            let raised: Vec<u8> = run
                .results
                .iter()
                .filter(|r| {
                    r.result_kind() == Some(ResultKind::Alarm)
                        && r.axle_index == ta.index
                        && r.alarm.rail == k as u8
                        && r.alarm.code == alarm_codes::DERAILMENT_COEFFICIENT
                })
                .map(|r| r.alarm.level)
                .collect();
            assert!(raised.contains(&1) && !raised.contains(&3), "{raised:?}");
            checked += 1;
        }
    }
    assert_eq!(checked, 1, "the scenario has one short event");
}
