//! The scenario library through the stage cores, every result compared
//! with the simulator's ground truth (`wayside-lab accuracy`).
//!
//! The cores (assembler, detector, analyser) are the same code the stages
//! run over iceoryx2; here they are chained in one thread
//! ([`wayside::cores`]) so that a whole library runs in seconds and the
//! comparison sees every event.

use std::path::{Path, PathBuf};

use serde::Serialize;
use wayside::cores::run_log;
use wayside_acquisition::LoadedSite;
use wayside_sim_rig::{
    GenerateError, LogSink, Scenario, ScenarioError, SiteModel, TrainTruth, Truth, generate_into,
    library,
};
use wayside_types::payload::{
    DetectorEvent, DetectorEventKind, ResultKind, ResultMessage, result_flags,
};

/// Why a scenario could not be run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AccuracyError {
    #[error("cannot list the scenarios in {0}")]
    List(PathBuf, #[source] std::io::Error),
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("simulating scenario {0}")]
    Generate(String, #[source] Box<GenerateError>),
    #[error("building the site model")]
    Model(#[source] Box<GenerateError>),
    #[error("the simulator wrote non-UTF-8 for scenario {0}")]
    Utf8(String),
}

/// Everything the cores produced for one scenario.
#[derive(Debug, Clone)]
pub struct CoreRun {
    pub truth: Truth,
    pub events: Vec<DetectorEvent>,
    /// For each of `events`, the source time the detector had samples up
    /// to when it emitted it ([`wayside_pass_detector::Detector::time_ns`]).
    pub emitted_at_ns: Vec<i64>,
    pub results: Vec<ResultMessage>,
    pub bad_lines: u64,
    pub unknown_ids: u64,
    pub lost_frames: u64,
    /// The detector's counters at the end of the log.
    pub detector_stats: wayside_pass_detector::DetectorStats,
    /// The detector's health snapshot at the end of the log.
    pub detector_health: Option<wayside_types::payload::ChannelHealth>,
}

/// Generates a scenario and runs it through the cores.
pub fn run_cores(
    site: &LoadedSite,
    model: &SiteModel,
    scenario: &Scenario,
    name: &str,
) -> Result<CoreRun, AccuracyError> {
    let mut sink = LogSink { out: Vec::new() };
    let truth = generate_into(&site.site, &site.wire, model, scenario, name, &mut sink)
        .map_err(|e| AccuracyError::Generate(name.to_string(), Box::new(e)))?;
    let text = String::from_utf8(sink.out).map_err(|_| AccuracyError::Utf8(name.to_string()))?;
    let r = run_log(site, &text);
    Ok(CoreRun {
        truth,
        events: r.events,
        emitted_at_ns: r.emitted_at_ns,
        results: r.results,
        bad_lines: r.bad_lines,
        unknown_ids: r.unknown_ids,
        lost_frames: r.lost_frames,
        detector_stats: r.detector_stats,
        detector_health: r.detector_health,
    })
}

/// Error statistics of one quantity.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Stat {
    pub n: usize,
    pub bias: f64,
    pub two_sigma: f64,
    pub max_abs: f64,
}

impl Stat {
    pub fn of(errors: &[f64]) -> Stat {
        let n = errors.len();
        if n == 0 {
            return Stat::default();
        }
        let mean = errors.iter().sum::<f64>() / n as f64;
        let var = errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n as f64;
        Stat {
            n,
            bias: mean,
            two_sigma: 2.0 * var.sqrt(),
            max_abs: errors.iter().map(|e| e.abs()).fold(0.0, f64::max),
        }
    }
}

/// How one truth train was detected.
#[derive(Debug, Clone, Serialize)]
pub struct TrainScore {
    pub scenario: String,
    pub run: u32,
    pub speed_kmh: f64,
    /// Passes the detector reported for this train.
    pub passes: usize,
    pub axles_true: u32,
    pub axles_found: u32,
    pub direction_ok: bool,
    pub identified_ok: bool,
    pub vehicles_ok: bool,
    /// km/h per axle: measured − true.
    pub speed_err_kmh: Vec<f64>,
    /// m per axle (from the second): measured − true.
    pub spacing_err_m: Vec<f64>,
    /// Percent per wheel: (measured − true) / true.
    pub wheel_err_pct: Vec<f64>,
    /// kN per wheel: lateral force measured − true.
    pub lateral_err_kn: Vec<f64>,
    /// Per wheel with at least 20 kN: derailment coefficient measured − true.
    pub qp_err: Vec<f64>,
    /// K per axlebox: measured − true temperature above ambient.
    pub box_err_k: Vec<f64>,
    /// Percentage points per vehicle: left/right imbalance measured − true.
    pub imbalance_err_pp: Vec<f64>,
    /// Percentage points per bogie: left/right and diagonal imbalance.
    pub bogie_imbalance_err_pp: Vec<f64>,
    pub bogie_diagonal_err_pp: Vec<f64>,
    /// Per axle: unloading ratio measured − true.
    pub unloading_err: Vec<f64>,
    /// Per wheel with at least 20 kN: peak derailment coefficient over the
    /// lateral flat tops, measured − true.
    pub qp_peak_err: Vec<f64>,
    /// Per wheel: circumference coverage measured (nominal diameter) − true.
    pub coverage_err: Vec<f64>,
    /// Rail-accelerometer envelope peaks, m/s², of wheels with a flat whose
    /// impact fell in the accelerometer's window and of healthy wheels.
    pub accel_flat_mps2: Vec<f64>,
    pub accel_healthy_mps2: Vec<f64>,
    /// Percent per flat wheel whose impact fell in a crib: dynamic peak
    /// measured against the peak the cribs could see.
    pub flat_peak_err_pct: Vec<f64>,
    pub mass_err_pct: Option<f64>,
}

/// Matches detected passes to truth trains and scores them.
pub fn score(run: &CoreRun) -> Vec<TrainScore> {
    let passes: Vec<&ResultMessage> = run
        .results
        .iter()
        .filter(|r| r.result_kind() == Some(ResultKind::Pass))
        .collect();
    run.truth
        .trains
        .iter()
        .map(|t| score_train(run, t, &passes))
        .collect()
}

fn score_train(run: &CoreRun, t: &TrainTruth, passes: &[&ResultMessage]) -> TrainScore {
    let (t0, t1) = ((t.start_s * 1e9) as i64, (t.end_s * 1e9) as i64);
    let mine: Vec<&&ResultMessage> = passes
        .iter()
        .filter(|p| p.start_t_ns >= t0 && p.start_t_ns <= t1)
        .collect();
    let mut s = TrainScore {
        scenario: run.truth.scenario.clone(),
        run: t.run,
        speed_kmh: t.speed_kmh,
        passes: mine.len(),
        axles_true: t.axle_count,
        axles_found: 0,
        direction_ok: false,
        identified_ok: false,
        vehicles_ok: false,
        speed_err_kmh: Vec::new(),
        spacing_err_m: Vec::new(),
        wheel_err_pct: Vec::new(),
        lateral_err_kn: Vec::new(),
        qp_err: Vec::new(),
        box_err_k: Vec::new(),
        imbalance_err_pp: Vec::new(),
        bogie_imbalance_err_pp: Vec::new(),
        bogie_diagonal_err_pp: Vec::new(),
        unloading_err: Vec::new(),
        qp_peak_err: Vec::new(),
        coverage_err: Vec::new(),
        accel_flat_mps2: Vec::new(),
        accel_healthy_mps2: Vec::new(),
        flat_peak_err_pct: Vec::new(),
        mass_err_pct: None,
    };
    // A train that reverses shows only the axles that reached the site.
    if t.reverses {
        s.axles_true = t
            .axles
            .iter()
            .filter(|a| a.station_times_s.iter().any(|x| !x.is_empty()))
            .count() as u32;
    }
    let [p] = mine.as_slice() else { return s };
    s.axles_found = p.axle_count;
    let want_dir = t.direction.sign() as i8;
    s.direction_ok = p.direction == want_dir || (t.reverses && p.direction != 0);
    s.identified_ok = p.train.is_identified() == t.train.identified
        && (!t.train.identified || p.train.train_number_text() == t.train.train_number);
    // The analysers correct each axle at the pass end: the last result counts.
    let mut by_index: std::collections::BTreeMap<u32, &ResultMessage> = Default::default();
    for r in run
        .results
        .iter()
        .filter(|r| r.result_kind() == Some(ResultKind::Axle) && r.pass_id == p.pass_id)
    {
        by_index.insert(r.axle_index, r);
    }
    let axles: Vec<&ResultMessage> = by_index.into_values().collect();
    // A vehicle is published once its bogies are known complete, and again,
    // corrected, at the pass end: the last result counts.
    let mut vehicles_by_index: std::collections::BTreeMap<u32, &ResultMessage> = Default::default();
    for r in run
        .results
        .iter()
        .filter(|r| r.result_kind() == Some(ResultKind::Vehicle) && r.pass_id == p.pass_id)
    {
        vehicles_by_index.insert(r.vehicle_index, r);
    }
    let vehicles: Vec<&ResultMessage> = vehicles_by_index.values().copied().collect();
    s.vehicles_ok = t.reverses
        || vehicles.len() == t.vehicles.len()
            && vehicles
                .iter()
                .zip(&t.vehicles)
                .all(|(v, tv)| v.axle_index == tv.first_axle && v.axle_count == tv.axle_count);
    if p.axle_count == t.axle_count && !t.reverses {
        for (a, ta) in axles.iter().zip(&t.axles) {
            s.speed_err_kmh
                .push(a.speed_mps as f64 * 3.6 - ta.speed_kmh);
            if ta.index > 1 {
                s.spacing_err_m.push(a.spacing_m as f64 - ta.spacing_m);
            }
            for k in 0..2 {
                let want = ta.wheels[k].vertical_kn;
                let got = a.wheels[k].vertical_kn as f64;
                if a.wheels[k].flags & wayside_types::payload::wheel_flags::NO_DATA == 0 {
                    s.wheel_err_pct.push(100.0 * (got - want) / want);
                }
                let w = &a.wheels[k];
                let tw = &ta.wheels[k];
                if w.lateral_kn.is_finite() {
                    s.lateral_err_kn
                        .push(w.lateral_kn as f64 - tw.lateral_seen_kn);
                }
                if w.derailment_coefficient.is_finite() && tw.vertical_kn >= 20.0 {
                    s.qp_err.push(
                        w.derailment_coefficient as f64 - tw.lateral_seen_kn / tw.vertical_kn,
                    );
                }
                if w.box_above_ambient_k.is_finite() {
                    s.box_err_k
                        .push(w.box_above_ambient_k as f64 - tw.box_above_ambient_k);
                }
                if w.qp_peak.is_finite() && tw.vertical_kn >= 20.0 && tw.qp_peak_seen.is_finite() {
                    s.qp_peak_err.push(w.qp_peak as f64 - tw.qp_peak_seen);
                }
                if w.coverage.is_finite() {
                    s.coverage_err.push(w.coverage as f64 - tw.coverage);
                }
                if let Some(seen) = tw.flat.as_ref().and_then(|f| f.peak_in_view_kn)
                    && w.flags & wayside_types::payload::wheel_flags::NO_DATA == 0
                {
                    s.flat_peak_err_pct
                        .push(100.0 * (w.peak_kn as f64 - seen) / seen);
                }
                if w.accel_peak_mps2.is_finite() {
                    match &tw.flat {
                        Some(f) if f.heard_by_accelerometer => {
                            s.accel_flat_mps2.push(w.accel_peak_mps2 as f64)
                        }
                        Some(_) => {}
                        None => s.accel_healthy_mps2.push(w.accel_peak_mps2 as f64),
                    }
                }
            }
            let (pa, pb) = (ta.wheels[0].vertical_kn, ta.wheels[1].vertical_kn);
            if a.unloading_ratio.is_finite() {
                s.unloading_err
                    .push(a.unloading_ratio as f64 - (pa - pb).abs() / (pa + pb));
            }
        }
        s.mass_err_pct = Some(100.0 * (p.mass_t as f64 - t.mass_t) / t.mass_t);
        for (v, tv) in vehicles.iter().zip(&t.vehicles) {
            if v.imbalance_percent.is_finite() {
                s.imbalance_err_pp
                    .push(v.imbalance_percent as f64 - tv.imbalance_percent);
            }
            // The truth of each bogie half from the truth axles.
            let mine: Vec<_> = t.axles.iter().filter(|a| a.vehicle == tv.index).collect();
            let half = mine.len() / 2;
            if half >= 2 {
                for (k, bogie) in [&mine[..half], &mine[half..]].into_iter().enumerate() {
                    let sa: f64 = bogie.iter().map(|a| a.wheels[0].vertical_kn).sum();
                    let sb: f64 = bogie.iter().map(|a| a.wheels[1].vertical_kn).sum();
                    let (lead, trail) = (bogie[0], bogie[bogie.len() - 1]);
                    let d = (lead.wheels[0].vertical_kn + trail.wheels[1].vertical_kn)
                        - (lead.wheels[1].vertical_kn + trail.wheels[0].vertical_kn);
                    if v.bogie_imbalance_percent[k].is_finite() {
                        s.bogie_imbalance_err_pp.push(
                            v.bogie_imbalance_percent[k] as f64
                                - 100.0 * (sa - sb).abs() / (sa + sb),
                        );
                    }
                    if v.bogie_diagonal_percent[k].is_finite() {
                        s.bogie_diagonal_err_pp
                            .push(v.bogie_diagonal_percent[k] as f64 - 100.0 * d.abs() / (sa + sb));
                    }
                }
            }
        }
    }
    let _ = result_flags::LOW_SPEED;
    s
}

/// Runs every scenario of a folder and scores it.
pub fn evaluate_library(
    site: &LoadedSite,
    dir: &Path,
) -> Result<Vec<(PathBuf, CoreRun, Vec<TrainScore>)>, AccuracyError> {
    let model = SiteModel::build(&site.site).map_err(|e| AccuracyError::Model(Box::new(e)))?;
    let mut out = Vec::new();
    for file in library(dir).map_err(|e| AccuracyError::List(dir.to_path_buf(), e))? {
        let name = file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let scenario = Scenario::from_file(&file)?;
        let run = run_cores(site, &model, &scenario, &name)?;
        let scores = score(&run);
        out.push((file, run, scores));
    }
    Ok(out)
}

/// The table `wayside-lab accuracy` prints.
pub fn table(scores: &[TrainScore]) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<26} {:>3} {:>6} {:>5} {:>9} {:>4} {:>4} {:>4} {:>10} {:>10} {:>15} {:>8} {:>7} {:>6} {:>6} {:>6}",
        "scenario",
        "run",
        "km/h",
        "pass",
        "axles",
        "dir",
        "id",
        "veh",
        "speed max",
        "spacing",
        "wheel b/2s/max%",
        "mass %",
        "lat kN",
        "Q/P",
        "box K",
        "imb pp"
    );
    for t in scores {
        let sp = Stat::of(&t.speed_err_kmh);
        let spc = Stat::of(&t.spacing_err_m);
        let w = Stat::of(&t.wheel_err_pct);
        let _ = writeln!(
            s,
            "{:<26} {:>3} {:>6.1} {:>5} {:>4}/{:<4} {:>4} {:>4} {:>4} {:>10.3} {:>10.3} {:>5.2}/{:>4.2}/{:>4.1} {:>8} {:>7.2} {:>6.3} {:>6.2} {:>6.2}",
            t.scenario.chars().take(26).collect::<String>(),
            t.run,
            t.speed_kmh,
            t.passes,
            t.axles_found,
            t.axles_true,
            if t.direction_ok { "ok" } else { "BAD" },
            if t.identified_ok { "ok" } else { "BAD" },
            if t.vehicles_ok { "ok" } else { "BAD" },
            sp.max_abs,
            spc.max_abs,
            w.bias,
            w.two_sigma,
            w.max_abs,
            t.mass_err_pct
                .map(|m| format!("{m:+.3}"))
                .unwrap_or_else(|| "-".into()),
            Stat::of(&t.lateral_err_kn).max_abs,
            Stat::of(&t.qp_err).max_abs,
            Stat::of(&t.box_err_k).max_abs,
            Stat::of(&t.imbalance_err_pp).max_abs,
        );
    }
    let all_w: Vec<f64> = scores
        .iter()
        .flat_map(|t| t.wheel_err_pct.iter().copied())
        .collect();
    let w = Stat::of(&all_w);
    let exact = scores
        .iter()
        .filter(|t| t.passes == 1 && t.axles_found == t.axles_true)
        .count();
    let _ = writeln!(
        s,
        "\nall: {exact}/{} trains with the exact axle count; wheel load error bias {:+.3} %, 2σ {:.3} %, max {:.2} % over {} wheels",
        scores.len(),
        w.bias,
        w.two_sigma,
        w.max_abs,
        w.n
    );
    let all = |f: &dyn Fn(&TrainScore) -> &Vec<f64>| -> Stat {
        Stat::of(
            &scores
                .iter()
                .flat_map(|t| f(t).iter().copied())
                .collect::<Vec<f64>>(),
        )
    };
    for (name, unit, st) in [
        ("lateral force", "kN", all(&|t| &t.lateral_err_kn)),
        (
            "derailment coefficient (P >= 20 kN)",
            "",
            all(&|t| &t.qp_err),
        ),
        ("axlebox temperature", "K", all(&|t| &t.box_err_k)),
        ("vehicle L/R imbalance", "pp", all(&|t| &t.imbalance_err_pp)),
        (
            "bogie L/R imbalance",
            "pp",
            all(&|t| &t.bogie_imbalance_err_pp),
        ),
        (
            "bogie diagonal imbalance",
            "pp",
            all(&|t| &t.bogie_diagonal_err_pp),
        ),
        ("axle unloading ratio", "", all(&|t| &t.unloading_err)),
        (
            "peak derailment coefficient (P >= 20 kN)",
            "",
            all(&|t| &t.qp_peak_err),
        ),
        ("circumference coverage", "", all(&|t| &t.coverage_err)),
        ("flat wheel peak load", "%", all(&|t| &t.flat_peak_err_pct)),
    ] {
        let _ = writeln!(
            s,
            "{name}: bias {:+.3} {unit}, 2σ {:.3} {unit}, max {:.3} {unit} over {}",
            st.bias, st.two_sigma, st.max_abs, st.n
        );
    }
    let flat = all(&|t| &t.accel_flat_mps2);
    let healthy = all(&|t| &t.accel_healthy_mps2);
    let min_flat = scores
        .iter()
        .flat_map(|t| t.accel_flat_mps2.iter().copied())
        .fold(f64::NAN, f64::min);
    let _ = writeln!(
        s,
        "rail accelerometer envelope: flats near it min {:.1} m/s² (n {}); healthy wheels max {:.1} m/s² (n {})",
        min_flat, flat.n, healthy.max_abs, healthy.n
    );
    s
}

/// Kinds of detector events, for tests.
pub fn count_events(run: &CoreRun, kind: DetectorEventKind) -> usize {
    run.events
        .iter()
        .filter(|e| e.event_kind() == Some(kind))
        .count()
}

/// One alarm, as the comparison with the truth keys it: (scenario, run,
/// kind, axle or vehicle index, rail index or 255).
pub type AlarmKey = (String, u32, &'static str, u32, u8);

/// Raised alarms against the alarms the ground truth calls for.
#[derive(Debug, Clone, Default)]
pub struct AlarmComparison {
    /// What the truth calls for.
    pub expected: std::collections::BTreeSet<AlarmKey>,
    /// Within the tolerance band of a threshold: an alarm there is neither
    /// required nor false (a vehicle at 9 % against a 10 % rule, a flat
    /// shorter than 30 mm, a flat below 30 km/h).
    pub tolerated: std::collections::BTreeSet<AlarmKey>,
    pub raised: std::collections::BTreeSet<AlarmKey>,
    /// Wheels (or vehicles) that could have raised each kind.
    pub candidates: std::collections::BTreeMap<&'static str, usize>,
}

impl AlarmComparison {
    pub fn missed(&self) -> Vec<&AlarmKey> {
        self.expected.difference(&self.raised).collect()
    }

    pub fn false_alarms(&self) -> Vec<&AlarmKey> {
        self.raised
            .iter()
            .filter(|k| !self.expected.contains(*k) && !self.tolerated.contains(*k))
            .collect()
    }
}

/// Library scenarios whose instruments are broken on purpose: they report
/// what they can, and their alarms are not compared with the truth.
pub const FAULT_SCENARIOS: &[&str] = &["silent-bus", "broken-gauge"];

/// The alarm kinds the truth is compared on.
pub const COMPARED_ALARMS: [&str; 6] = [
    "wheel_flat",
    "hot_box",
    "axle_imbalance",
    "vehicle_imbalance",
    "derailment_coefficient",
    "wheel_load",
];

/// Compares the alarms of a library run with its ground truth. Scenarios
/// named in `skip` (instruments broken on purpose) and reversing trains are
/// left out.
pub fn compare_alarms(
    runs: &[(PathBuf, CoreRun, Vec<TrainScore>)],
    th: &wayside_types::config::Thresholds,
    skip: &[&str],
) -> AlarmComparison {
    use wayside_types::payload::alarm_codes;
    let mut c = AlarmComparison::default();
    // Tolerance bands below each threshold (the accuracy the issue asks for).
    const IMBALANCE_BAND_PP: f64 = 2.0;
    const BOX_BAND_K: f64 = 3.0;
    const QP_BAND: f64 = 0.03;
    const LOAD_BAND_PCT: f64 = 2.0;
    for (_, run, _) in runs {
        let name = run.truth.scenario.clone();
        if skip.contains(&name.as_str()) {
            continue;
        }
        for train in &run.truth.trains {
            if train.reverses {
                continue;
            }
            let (t0, t1) = ((train.start_s * 1e9) as i64, (train.end_s * 1e9) as i64);
            for r in run.results.iter().filter(|r| {
                r.result_kind() == Some(ResultKind::Alarm) && r.t_ns >= t0 && r.t_ns <= t1
            }) {
                let key = if r.alarm.code == alarm_codes::VEHICLE_IMBALANCE {
                    r.vehicle_index
                } else {
                    r.axle_index
                };
                c.raised.insert((
                    name.clone(),
                    train.run,
                    alarm_codes::name(r.alarm.code),
                    key,
                    r.alarm.rail,
                ));
            }
            let mut flats: Vec<(AlarmKey, bool)> = Vec::new();
            let mut put =
                |kind: &'static str, index: u32, rail: u8, value: f64, limit: f64, band: f64| {
                    *c.candidates.entry(kind).or_default() += 1;
                    let k = (name.clone(), train.run, kind, index, rail);
                    if value >= limit {
                        c.expected.insert(k);
                    } else if value >= limit - band {
                        c.tolerated.insert(k);
                    }
                };
            for v in &train.vehicles {
                put(
                    "vehicle_imbalance",
                    v.index,
                    255,
                    v.imbalance_percent,
                    th.imbalance_percent,
                    IMBALANCE_BAND_PP,
                );
            }
            for a in &train.axles {
                let (pa, pb) = (a.wheels[0].vertical_kn, a.wheels[1].vertical_kn);
                put(
                    "axle_imbalance",
                    a.index,
                    255,
                    100.0 * (pa - pb).abs() / (pa + pb),
                    th.imbalance_percent,
                    IMBALANCE_BAND_PP,
                );
                for (k, w) in a.wheels.iter().enumerate() {
                    let rail = k as u8;
                    put(
                        "hot_box",
                        a.index,
                        rail,
                        w.box_above_ambient_k,
                        th.hot_box_above_ambient_k[0],
                        BOX_BAND_K,
                    );
                    put(
                        "wheel_load",
                        a.index,
                        rail,
                        w.vertical_kn,
                        th.wheel_load_kn[0],
                        th.wheel_load_kn[0] * LOAD_BAND_PCT / 100.0,
                    );
                    // The advisory level is the lowest Q/P alarm of any rule.
                    put(
                        "derailment_coefficient",
                        a.index,
                        rail,
                        if w.vertical_kn >= th.min_vertical_for_qp_kn {
                            w.qp_peak_seen
                        } else {
                            f64::NAN
                        },
                        th.derailment_coefficient[0],
                        QP_BAND,
                    );
                    let fk = (name.clone(), train.run, "wheel_flat", a.index, rail);
                    // A real flat below the rule's size or speed, or out of
                    // the cribs' view, is tolerated: reporting it is right too.
                    if let Some(f) = &w.flat {
                        flats.push((
                            fk,
                            f.length_mm >= 30.0
                                && a.speed_kmh >= 30.0
                                && f.peak_in_view_kn.is_some(),
                        ));
                    } else {
                        flats.push((fk, false));
                    }
                }
            }
            for (k, flat) in flats {
                *c.candidates.entry("wheel_flat").or_default() += 1;
                match flat {
                    true => c.expected.insert(k),
                    false if run_has_flat(train, &k) => c.tolerated.insert(k),
                    false => false,
                };
            }
        }
    }
    c
}

fn run_has_flat(train: &TrainTruth, k: &AlarmKey) -> bool {
    train
        .axles
        .iter()
        .find(|a| a.index == k.3)
        .and_then(|a| a.wheels.get(k.4 as usize))
        .is_some_and(|w| w.flat.is_some())
}

/// The detection and false-alarm table `wayside-lab accuracy` prints.
pub fn alarm_table(c: &AlarmComparison) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<24} {:>8} {:>8} {:>8} {:>10} {:>8} {:>12}",
        "alarm", "expected", "detected", "missed", "detection", "false", "false rate"
    );
    let kinds: std::collections::BTreeSet<&str> = COMPARED_ALARMS
        .iter()
        .copied()
        .chain(c.raised.iter().map(|k| k.2))
        .collect();
    for kind in kinds {
        let exp = c.expected.iter().filter(|k| k.2 == kind).count();
        let det = c
            .expected
            .iter()
            .filter(|k| k.2 == kind && c.raised.contains(*k))
            .count();
        let fa = c.false_alarms().into_iter().filter(|k| k.2 == kind).count();
        let cand = c.candidates.get(kind).copied().unwrap_or(0);
        let _ = writeln!(
            s,
            "{:<24} {:>8} {:>8} {:>8} {:>10} {:>8} {:>12}",
            kind,
            exp,
            det,
            exp - det,
            if exp > 0 {
                format!("{:.1} %", 100.0 * det as f64 / exp as f64)
            } else {
                "-".into()
            },
            fa,
            if cand > 0 {
                format!("{:.3} %", 100.0 * fa as f64 / cand as f64)
            } else {
                format!("{fa} (no truth)")
            },
        );
    }
    s
}
