//! The fleet's month fed into a depot store as its sites would send it,
//! with the repairs at their times, and what the depot then says, as
//! figures against the truth. Shared by the fleet tests (which assert on
//! the figures) and `benches/fleet.rs` (which prints them for many
//! seeds).

use std::path::PathBuf;

use wayside_depot::StoreUrl;
use wayside_depot::cases::sites::SiteBias;
use wayside_depot::cases::{
    self, Act, ActionKind, CaseKind, CaseRow, act_on_case, list_cases, load_limits, site_health,
    site_subtract,
};
use wayside_depot::testing::Ingest;
use wayside_sim_rig::fleet::{DefectTruth, FleetPlan, FleetTruth, generate};

pub const DAY: i64 = 86_400_000_000_000;

pub fn scenario(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios/fleet")
        .join(name)
}

pub fn plan() -> FleetPlan {
    FleetPlan::from_file(&scenario("network-30d.toml")).expect("the fleet plan")
}

pub fn defect<'a>(truth: &'a FleetTruth, kind: &str) -> &'a DefectTruth {
    truth
        .defects
        .iter()
        .find(|d| d.kind == kind)
        .unwrap_or_else(|| panic!("the plan injects a {kind}"))
}

/// The time of the first reported reading of `d` that `hit` picks.
pub fn first(d: &DefectTruth, hit: impl Fn(&(i64, f64, f64)) -> bool) -> i64 {
    d.readings
        .iter()
        .find(|r| hit(r))
        .unwrap_or_else(|| panic!("{}: no reading reaches the limit", d.kind))
        .0
}

/// A person's repair, recorded when the sites' reports reach its time.
struct Repair {
    time_ns: i64,
    kind: CaseKind,
    vehicle: String,
    subject: Option<String>,
    repair: &'static str,
}

/// What was seen while the reports went in.
pub struct Seen {
    /// The flat's case a week before its simulated crossing of 356 kN.
    pub flat_ahead: Option<CaseRow>,
    pub repairs: Vec<CaseRow>,
    pub seconds: f64,
}

fn repairs(truth: &FleetTruth) -> Vec<Repair> {
    let flat = defect(truth, "flat");
    let bearing = defect(truth, "warm_bearing");
    let bogie = defect(truth, "stiff_bogie");
    let mut r = vec![
        Repair {
            time_ns: flat.until_ns.expect("changed"),
            kind: CaseKind::WheelImpact,
            vehicle: flat.vehicle_number.clone(),
            subject: flat.wheel_key.clone(),
            repair: "wheel_change",
        },
        Repair {
            time_ns: bearing.until_ns.expect("changed"),
            kind: CaseKind::HotBearing,
            vehicle: bearing.vehicle_number.clone(),
            subject: bearing.wheel_key.clone(),
            repair: "bearing_change",
        },
        Repair {
            time_ns: bogie.until_ns.expect("repaired"),
            kind: CaseKind::HighQp,
            vehicle: bogie.vehicle_number.clone(),
            subject: None,
            repair: "bogie_repair",
        },
    ];
    r.sort_by_key(|r| r.time_ns);
    r
}

/// Records `r` on every open case it ends, as the depot's staff would.
fn record(store: &StoreUrl, r: &Repair) -> Vec<CaseRow> {
    let open = list_cases(store, true, Some(r.kind), Some(&r.vehicle)).expect("cases");
    open.iter()
        .filter(|c| r.subject.as_ref().is_none_or(|s| *s == c.subject))
        .map(|c| {
            let act = Act {
                case_id: c.case_id.clone(),
                who: "depot fitter".into(),
                kind: ActionKind::Repair(r.repair.into()),
                comment: Some("from the fleet's truth".into()),
                time_ns: r.time_ns,
                recorded_ns: r.time_ns + 3_600_000_000_000,
            };
            act_on_case(store, &act).unwrap_or_else(|e| panic!("{store}: {e}"))
        })
        .collect()
}

/// Stores every report of the plan into `store` in time order, with the
/// repairs at their times, and the flat's case a week before it crosses.
pub fn feed(store: &StoreUrl, plan: &FleetPlan, truth: &FleetTruth) -> Seen {
    let limits = scenario("limits.toml");
    let text = std::fs::read_to_string(&limits).expect("the limits file");
    load_limits(store, &text, &limits).expect("limits loaded");
    let ahead = flat_crossing(truth) - 7 * DAY;
    let flat_key = defect(truth, "flat").wheel_key.clone();
    let mut pending = repairs(truth).into_iter().peekable();
    let mut seen = Seen {
        flat_ahead: None,
        repairs: Vec::new(),
        seconds: 0.0,
    };
    let mut ingest = Ingest::open(store.clone());
    let started = std::time::Instant::now();
    generate(plan, |r| {
        let t = cases::parse_time(r.start_time.as_deref().expect("a start")).expect("a time");
        while let Some(rep) = pending.next_if(|p| p.time_ns <= t) {
            seen.repairs.extend(record(store, &rep));
        }
        if seen.flat_ahead.is_none() && t >= ahead {
            let open = list_cases(store, true, Some(CaseKind::WheelImpact), None).expect("cases");
            seen.flat_ahead = open
                .into_iter()
                .find(|c| Some(&c.subject) == flat_key.as_ref());
        }
        assert!(
            ingest.train_report(r),
            "{store}: {} stored twice",
            r.message_id
        );
        Ok::<(), std::convert::Infallible>(())
    })
    .expect("the fleet");
    seen.seconds = started.elapsed().as_secs_f64();
    seen
}

/// When the simulated flat's peak crosses 356 kN: noiselessly, fully
/// loaded, at the train's top line speed, caught whole. Readings scatter
/// about that course (speed, load, gain), and the first past the limit
/// comes by chance, a day or two either side.
pub fn flat_crossing(truth: &FleetTruth) -> i64 {
    defect(truth, "flat")
        .flat
        .as_ref()
        .and_then(|f| f.crossing_ns(356.0))
        .expect("the plan's flat crosses 356 kN")
}

/// The case kind each injected defect must open.
pub fn expected_kind(defect: &str) -> CaseKind {
    match defect {
        "flat" => CaseKind::WheelImpact,
        "warm_bearing" => CaseKind::HotBearing,
        "overload" => CaseKind::Overload,
        "imbalance" => CaseKind::Imbalance,
        _ => CaseKind::HighQp,
    }
}

/// The cases no injected defect explains: on a healthy vehicle, or of
/// another kind than its defect's on a sick one.
pub fn false_cases<'c>(all: &'c [CaseRow], truth: &FleetTruth) -> Vec<&'c CaseRow> {
    all.iter()
        .filter(|c| {
            !truth.defects.iter().any(|d| {
                d.vehicle_number == c.vehicle_number && expected_kind(&d.kind).as_str() == c.kind
            })
        })
        .collect()
}

/// The flat's predicted crossing of 356 kN a week ahead, less the
/// simulated one, in days (`None`: no prediction then).
pub fn prediction_error_days(truth: &FleetTruth, seen: &Seen) -> Option<f64> {
    let crossing = flat_crossing(truth);
    let case = seen.flat_ahead.as_ref()?;
    (case.predicted_level == Some(2))
        .then_some(case.predicted_ns)
        .flatten()
        .map(|p| (p - crossing) as f64 / DAY as f64)
}

/// Site health at the end of each day from its last 24 h of traffic.
pub struct HealthDay {
    pub day: u32,
    /// The drifting site's estimate, and its true drift in per cent.
    pub drifting: Option<SiteBias>,
    pub true_percent: f64,
    /// Other sites flagged that day.
    pub others_flagged: Vec<String>,
}

pub fn health(store: &StoreUrl, truth: &FleetTruth, plan: &FleetPlan) -> Vec<HealthDay> {
    let drift = &plan.drifts[0];
    (2..=truth.days)
        .map(|d| {
            let end = truth.start_ns + i64::from(d) * DAY;
            let sites = site_health(store, end - DAY, end).expect("site health");
            HealthDay {
                day: d,
                drifting: sites.iter().find(|s| s.site_id == drift.site).cloned(),
                true_percent: (wayside_sim_rig::fleet::site_gain(
                    plan,
                    &drift.site,
                    f64::from(d) - 0.5,
                ) - 1.0)
                    * 100.0,
                others_flagged: sites
                    .iter()
                    .filter(|s| s.site_id != drift.site && s.flagged)
                    .map(|s| s.site_id.clone())
                    .collect(),
            }
        })
        .collect()
}

/// The day the drift passes 1 %.
pub fn one_percent_day(plan: &FleetPlan) -> f64 {
    let d = &plan.drifts[0];
    d.from_day + (d.to_day - d.from_day) / d.percent
}

/// The lubrication's Q/P change at the curve, on the flanging axle on
/// the outer rail, nine days before the day before it against nine from
/// the day after: (class, direction, measured, true) per group.
pub fn lubrication(
    store: &StoreUrl,
    truth: &FleetTruth,
    plan: &FleetPlan,
) -> Vec<(String, String, Option<f64>, f64)> {
    let lube = &plan.lubrications[0];
    let from = lube.from_day as u32;
    let (a, b) = ((from - 10, from - 1), (from + 1, from + 10));
    let ns = |p: (u32, u32)| {
        (
            truth.start_ns + i64::from(p.0) * DAY,
            truth.start_ns + i64::from(p.1) * DAY,
        )
    };
    let groups = site_subtract(store, &lube.site, ns(a), ns(b)).expect("subtract");
    let before = truth.mean_curve_qp(&lube.site, a.0, a.1);
    let after = truth.mean_curve_qp(&lube.site, b.0, b.1);
    let outer = plan
        .sites
        .iter()
        .find(|s| s.id == lube.site)
        .and_then(|s| s.curve.as_ref())
        .map(|c| c.outer_rail.clone())
        .expect("a curve");
    before
        .iter()
        .map(|((class, direction), qp_a)| {
            let truth_drop = after[&(class.clone(), direction.clone())] - qp_a;
            let measured = groups
                .iter()
                .find(|g| {
                    g.class.as_ref() == Some(class)
                        && g.direction.as_ref() == Some(direction)
                        && g.rail == outer
                        && g.running_axle == Some(1)
                })
                .map(|g| g.difference);
            (class.clone(), direction.clone(), measured, truth_drop)
        })
        .collect()
}
