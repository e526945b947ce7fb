//! The stage cores chained in one thread, without iceoryx2: simulator frames
//! through the assembler, detector and analyser, checked against the truth.

use wayside_acquisition::LoadedSite;
use wayside_lab::accuracy::{CoreRun, run_cores};
use wayside_sim_rig::{Scenario, SiteModel};
use wayside_types::payload::{ResultKind, ResultMessage};

type Run = CoreRun;

fn run_scenario(file: &str) -> Run {
    let site = LoadedSite::reference().expect("reference site");
    let model = SiteModel::build(&site.site).expect("site model");
    let path = crate::repo().join("scenarios").join(file);
    let scenario = Scenario::from_file(&path).expect("scenario");
    run_cores(&site, &model, &scenario, file).expect("run")
}

fn check_loads(run: &Run, tol: f64) {
    // Each axle is published at once and corrected at the pass end; the
    // last result for an axle is the one that counts.
    let mut by_index = std::collections::BTreeMap::new();
    for r in run
        .results
        .iter()
        .filter(|r| r.result_kind() == Some(ResultKind::Axle))
    {
        by_index.insert(r.axle_index, r);
    }
    let axles: Vec<&ResultMessage> = by_index.into_values().collect();
    let truth = &run.truth.trains[0];
    assert_eq!(axles.len() as u32, truth.axle_count, "axle count");
    for (r, t) in axles.iter().zip(&truth.axles) {
        for k in 0..2 {
            let got = r.wheels[k].vertical_kn as f64;
            let want = t.wheels[k].vertical_kn;
            let err = (got - want) / want;
            assert!(
                err.abs() < tol,
                "axle {} rail {k}: {got:.2} kN vs {want:.2} kN",
                t.index
            );
        }
        let v_err = (r.speed_mps as f64 * 3.6 - t.speed_kmh).abs() / t.speed_kmh;
        assert!(
            v_err < 0.005,
            "axle {} speed {} vs {}",
            t.index,
            r.speed_mps * 3.6,
            t.speed_kmh
        );
    }
    let pass = run
        .results
        .iter()
        .find(|r| r.result_kind() == Some(ResultKind::Pass))
        .expect("a pass");
    let mass_err = (pass.mass_t as f64 - truth.mass_t) / truth.mass_t;
    assert!(
        mass_err.abs() < 0.005,
        "mass {} vs {}",
        pass.mass_t,
        truth.mass_t
    );
    // Each vehicle is published twice: once its bogies are complete,
    // and corrected at the pass end.
    let vehicles = run
        .results
        .iter()
        .filter(|r| r.result_kind() == Some(ResultKind::Vehicle))
        .map(|r| r.vehicle_index)
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    assert_eq!(vehicles, truth.vehicles.len(), "vehicle count");
}

#[test]
fn commuter_train_matches_truth() {
    let run = run_scenario("commuter-4car-80kmh.toml");
    check_loads(&run, 0.01);
    let pass = run
        .results
        .iter()
        .find(|r| r.result_kind() == Some(ResultKind::Pass))
        .expect("pass");
    assert_eq!(pass.train.train_number_text().as_deref(), Some("1234M"));
    assert_eq!(pass.direction, 1);
}

#[test]
fn freight_without_beacon_is_unidentified_and_reversed() {
    let run = run_scenario("freight-no-beacon.toml");
    check_loads(&run, 0.01);
    let pass = run
        .results
        .iter()
        .find(|r| r.result_kind() == Some(ResultKind::Pass))
        .expect("pass");
    assert!(!pass.train.is_identified());
    assert_eq!(pass.direction, -1);
}

#[test]
fn faulty_log_is_processed_with_bad_lines_counted() {
    let run = run_scenario("faulty-log-40kmh.toml");
    assert_eq!(run.bad_lines, run.truth.garbage_lines as u64);
    assert_eq!(run.unknown_ids, run.truth.unknown_id_frames as u64);
    assert!(run.bad_lines > 0 && run.unknown_ids > 0);
    check_loads(&run, 0.02);
}
