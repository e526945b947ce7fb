//! The fleet simulator (issue #26): named vehicles in train sets running
//! a network's lines for many days, and the train report v2 each site
//! would uplink for every pass, with a ground truth of the degradations
//! injected into them.
//!
//! It does not go through the site pipeline (a day through it takes a
//! minute of CPU per train): each wheel's reading is made the way the
//! site would report it, from the vehicle's load, the curving forces
//! (the pass generator's quasi-static curving), the flat's impact
//! ([`flat_increment_kn`], from an external finite-element reference) and
//! a box temperature, with the scatter of a real site. The depot takes
//! the reports like any site's.
//!
//! ```
//! use wayside_sim_rig::fleet::{FleetPlan, generate};
//! let plan = FleetPlan::from_toml_str(r#"
//!     seed = 1
//!     start = "2026-11-01"
//!     days = 1
//!     [[site]]
//!     id = "A"
//!     [[site]]
//!     id = "B"
//!     [[line]]
//!     name = "L"
//!     sites = ["A", "B"]
//!     minutes = [10.0]
//!     speed_kmh = [100.0, 80.0]
//!     [[train]]
//!     name = "E"
//!     kind = "emu"
//!     sets = 2
//!     cars = 4
//!     line = "L"
//!     departures_h = [6.0, 14.0]
//! "#, "doc").unwrap();
//! let mut reports = Vec::new();
//! let truth = generate(&plan, |r| { reports.push(r.clone()); Ok::<_, std::io::Error>(()) }).unwrap();
//! assert_eq!(reports.len(), 2 * 2 * 2); // sets × runs × sites
//! assert_eq!(truth.vehicles.len(), 8);
//! ```

mod pass;
mod plan;
mod roster;
mod truth;

use std::path::PathBuf;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use wayside_messages::TrainReport;

pub use pass::{FLAT_CATCH, FLAT_REFERENCE_KN, FLAT_REFERENCE_MM, flat_increment_kn};
pub use plan::{Defect, Drift, FleetPlan, LinePlan, Lubrication, SitePlan, TrainKind, TrainPlan};
pub use truth::{DefectTruth, FlatReference, FleetTruth, QpDay, VehicleTruth};

use pass::{SiteNow, TrainNow, VehicleState};

/// Why a fleet was not made.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FleetError {
    #[error("fleet plan {path}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("fleet plan {origin}: not a plan")]
    Toml {
        origin: String,
        #[source]
        source: Box<toml::de::Error>,
    },
    #[error("fleet plan {origin}: {what}")]
    Plan { origin: String, what: String },
    #[error("fleet plan: vehicle number {what}")]
    Number {
        what: String,
        #[source]
        source: wayside_vehicle::VehicleNumberError,
    },
    #[error("fleet: the report sink failed")]
    Sink(#[source] Box<dyn std::error::Error + Send + Sync>),
}

const DAY_NS: f64 = 86_400e9;

/// One train over one site, scheduled.
struct Scheduled {
    time_ns: i64,
    set: usize,
    run: u64,
    site: usize,
    increasing: bool,
    outbound: bool,
    line_speed_kmh: f64,
}

/// Makes every report of the plan in time order, giving each to `sink`,
/// and returns the truth.
pub fn generate<E>(
    plan: &FleetPlan,
    mut sink: impl FnMut(&TrainReport) -> Result<(), E>,
) -> Result<FleetTruth, FleetError>
where
    E: std::error::Error + Send + Sync + 'static,
{
    plan.check("the plan given")?;
    let start_ns = plan.start_ns().ok_or_else(|| FleetError::Plan {
        origin: "the plan given".into(),
        what: "no start".into(),
    })?;
    let mut rng = StdRng::seed_from_u64(plan.seed);
    let (vehicles, sets) = roster::build(plan, &mut rng)?;
    let schedule = schedule(plan, &sets, start_ns, &mut rng);
    let mut truth = FleetTruth::new(plan, start_ns, &vehicles, &sets);
    let mut pass_rng = StdRng::seed_from_u64(plan.seed ^ 0x5eed_f1ee7);
    for (n, s) in schedule.iter().enumerate() {
        let set = &sets[s.set];
        let tplan = &plan.trains[set.plan];
        let t_day = (s.time_ns - start_ns) as f64 / DAY_NS;
        let mut run_rng = StdRng::seed_from_u64(mix(plan.seed, s.set as u64, s.run));
        let members = set
            .vehicles
            .iter()
            .enumerate()
            .map(|(i, &vi)| {
                let state = vehicle_state(plan, &set.name, i as u32 + 1, t_day);
                let load = vehicles[vi].draw_axle_load_t(&mut run_rng);
                let load = state.axle_load_t.unwrap_or(load);
                (&vehicles[vi], state, load)
            })
            .collect::<Vec<_>>();
        let site_plan = &plan.sites[s.site];
        let site = SiteNow {
            id: &site_plan.id,
            curve: site_plan.curve.clone().map(|mut c| {
                if let Some(l) = plan
                    .lubrications
                    .iter()
                    .find(|l| l.site == site_plan.id && t_day >= l.from_day)
                {
                    c.friction = l.friction;
                }
                c
            }),
            gain: site_gain(plan, &site_plan.id, t_day),
        };
        let scatter: f64 = Normal::new(0.0, 1.0)
            .expect("a spread")
            .sample(&mut pass_rng);
        // About the line speed, never over the train's top speed.
        let speed =
            (s.line_speed_kmh * (1.0 + 0.05 * scatter).clamp(0.8, 1.12)).min(tplan.max_speed_kmh);
        let train = TrainNow {
            tag_missed: members
                .iter()
                .map(|_| pass_rng.random::<f64>() < plan.tag_miss)
                .collect(),
            vehicles: members,
            increasing: s.increasing,
            outbound: s.outbound,
            speed_kmh: speed,
            start_ns: s.time_ns,
            train_number: format!("{}-{}", set.name, s.run),
        };
        let ids = (
            uuid(plan.seed, 2 * n as u64),
            uuid(plan.seed, 2 * n as u64 + 1),
        );
        let (report, pass_truth) = pass::report(&site, &train, ids, &mut pass_rng);
        truth.add(&report, &pass_truth, t_day, &site_plan.id);
        sink(&report).map_err(|e| FleetError::Sink(Box::new(e)))?;
    }
    truth.finish();
    Ok(truth)
}

/// Every train's passes over the sites of its line, in time order.
fn schedule(
    plan: &FleetPlan,
    sets: &[roster::TrainSet],
    start_ns: i64,
    rng: &mut StdRng,
) -> Vec<Scheduled> {
    let unit = Normal::new(0.0, 1.0).expect("a spread");
    let mut out = Vec::new();
    for (si, set) in sets.iter().enumerate() {
        let p = &plan.trains[set.plan];
        let line = plan
            .lines
            .iter()
            .find(|l| l.name == p.line)
            .expect("checked: the line exists");
        let index: Vec<usize> = line
            .sites
            .iter()
            .map(|id| {
                plan.sites
                    .iter()
                    .position(|s| &s.id == id)
                    .expect("checked")
            })
            .collect();
        let set_no = plan.trains[..set.plan].iter().map(|t| t.sets).sum::<u32>();
        let stagger_h = f64::from(si as u32 - set_no) / 3.0;
        let mut run = 0u64;
        for day in 0..plan.days {
            for h in &p.departures_h {
                let outbound = run.is_multiple_of(2);
                let depart = f64::from(day) * 24.0 + h + stagger_h + unit.sample(rng) * 0.05;
                let mut t_h = depart;
                let stops: Vec<usize> = if outbound {
                    (0..index.len()).collect()
                } else {
                    (0..index.len()).rev().collect()
                };
                for (k, &i) in stops.iter().enumerate() {
                    if k > 0 {
                        let leg = line.minutes[if outbound { i - 1 } else { i }];
                        t_h += leg / 60.0 * (1.0 + 0.03 * unit.sample(rng));
                    }
                    out.push(Scheduled {
                        time_ns: start_ns + (t_h * 3.6e12) as i64,
                        set: si,
                        run,
                        site: index[i],
                        increasing: outbound,
                        outbound,
                        line_speed_kmh: line.speed_kmh[i],
                    });
                }
                run += 1;
            }
        }
    }
    out.sort_by_key(|s| (s.time_ns, s.set, s.site));
    out
}

/// Vehicle `position` of set `train` on day `t_day`, from the defects.
fn vehicle_state(plan: &FleetPlan, train: &str, position: u32, t_day: f64) -> VehicleState {
    let mut state = VehicleState::default();
    for d in &plan.defects {
        let t = d.target();
        if t.train != train || t.vehicle != position {
            continue;
        }
        match d {
            Defect::Flat {
                axle,
                side,
                from_day,
                until_day,
                length_mm,
                ..
            } if (*from_day..*until_day).contains(&t_day) => {
                let f = (t_day - from_day) / (until_day - from_day);
                state.wheels[usize::from(*axle) - 1][usize::from(side == "R")].flat_mm =
                    Some(length_mm[0] + (length_mm[1] - length_mm[0]) * f);
            }
            Defect::WarmBearing {
                axle,
                side,
                from_day,
                until_day,
                k_at_4_days,
                ..
            } if (*from_day..*until_day).contains(&t_day) => {
                state.wheels[usize::from(*axle) - 1][usize::from(side == "R")].warm_k =
                    k_at_4_days * ((t_day - from_day) / 4.0).powi(2);
            }
            Defect::Overload { axle_load_t, .. } => state.axle_load_t = Some(*axle_load_t),
            Defect::Imbalance {
                percent, until_day, ..
            } if t_day < *until_day => state.lean = Some(percent / 100.0),
            Defect::StiffBogie {
                extra_qp,
                until_day,
                ..
            } if t_day < *until_day => state.extra_qp = *extra_qp,
            _ => {}
        }
    }
    state
}

/// The site's vertical gain on day `t_day` (1 without a drift).
pub fn site_gain(plan: &FleetPlan, site: &str, t_day: f64) -> f64 {
    plan.drifts
        .iter()
        .filter(|d| d.site == site)
        .map(|d| {
            let f = ((t_day - d.from_day) / (d.to_day - d.from_day).max(1e-9)).clamp(0.0, 1.0);
            1.0 + d.percent / 100.0 * f
        })
        .product()
}

fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

fn mix(a: u64, b: u64, c: u64) -> u64 {
    splitmix(splitmix(splitmix(a) ^ b) ^ c)
}

/// A UUIDv7-shaped ID, the same for the same seed and number.
fn uuid(seed: u64, n: u64) -> String {
    let a = mix(seed, 0x1d, n);
    let b = splitmix(a);
    format!(
        "{:08x}-{:04x}-7{:03x}-{:04x}-{:012x}",
        a >> 32,
        (a >> 16) & 0xffff,
        a & 0xfff,
        0x8000 | (b >> 48) & 0x3fff,
        b & 0xffff_ffff_ffff
    )
}

#[cfg(test)]
mod tests;
