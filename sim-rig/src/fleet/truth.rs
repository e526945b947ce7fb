//! What the fleet simulator injected, for checking the depot against:
//! every vehicle by name, each defect with its wheel and the readings the
//! sites reported of it, the drifts and lubrication, and the noiseless
//! Q/P of every curve pass.

use std::collections::BTreeMap;

use serde::Serialize;
use wayside_messages::TrainReport;

use super::pass::PassTruth;
use super::plan::{Defect, FleetPlan};
use super::roster::{TrainSet, Vehicle};

/// A vehicle of the fleet.
#[derive(Debug, Clone, Serialize)]
pub struct VehicleTruth {
    pub number: String,
    pub class: String,
    pub owner: Option<String>,
    pub train: String,
    pub position: u32,
}

/// An injected defect and what the sites reported of it.
#[derive(Debug, Clone, Serialize)]
pub struct DefectTruth {
    /// `flat`, `warm_bearing`, `overload`, `imbalance` or `stiff_bogie`.
    pub kind: String,
    pub vehicle_number: String,
    /// The wheel (a flat) or the bearing's wheel (a warm bearing).
    pub wheel_key: Option<String>,
    pub from_ns: i64,
    /// When the wheel or bearing was changed, the load or bogie put
    /// right (`None`: never).
    pub until_ns: Option<i64>,
    /// Every keyed reading of the wheel: (time ns, peak kN, box K above
    /// ambient), as reported.
    pub readings: Vec<(i64, f64, f64)>,
    /// A flat's noiseless peak: fully loaded, at the train's highest line
    /// speed, caught whole (readings scatter about it with the speed, the
    /// load and the site's gain).
    pub flat: Option<FlatReference>,
}

/// The noiseless course of a flat's peak.
#[derive(Debug, Clone, Serialize)]
pub struct FlatReference {
    pub static_kn: f64,
    pub speed_kmh: f64,
    pub from_ns: i64,
    pub until_ns: i64,
    pub length_mm: [f64; 2],
}

impl FlatReference {
    /// The peak at `t_ns`, kN (`None` outside the flat's life).
    pub fn peak_kn(&self, t_ns: i64) -> Option<f64> {
        if !(self.from_ns..self.until_ns).contains(&t_ns) {
            return None;
        }
        let f = (t_ns - self.from_ns) as f64 / (self.until_ns - self.from_ns) as f64;
        let l = self.length_mm[0] + (self.length_mm[1] - self.length_mm[0]) * f;
        Some(self.static_kn + super::flat_increment_kn(l, self.speed_kmh))
    }

    /// When the peak first reaches `limit_kn` (it grows linearly), if it
    /// does.
    pub fn crossing_ns(&self, limit_kn: f64) -> Option<i64> {
        let a = self.peak_kn(self.from_ns)?;
        let b = self.peak_kn(self.until_ns - 1)?;
        if a >= limit_kn {
            return Some(self.from_ns);
        }
        (limit_kn <= b).then(|| {
            let f = (limit_kn - a) / (b - a);
            self.from_ns + ((self.until_ns - self.from_ns) as f64 * f) as i64
        })
    }
}

/// A day's noiseless Q/P of running axle 1 on a curve's outer rail.
#[derive(Debug, Clone, Serialize)]
pub struct QpDay {
    pub site: String,
    pub day: u32,
    pub class: String,
    pub direction: String,
    pub n: u64,
    pub sum: f64,
}

/// The whole truth of a fleet run.
#[derive(Debug, Clone, Serialize)]
pub struct FleetTruth {
    pub start_ns: i64,
    pub days: u32,
    pub reports: u64,
    pub vehicle_passes: u64,
    pub wheel_readings: u64,
    pub vehicles: Vec<VehicleTruth>,
    pub defects: Vec<DefectTruth>,
    pub curve_qp: Vec<QpDay>,
    #[serde(skip)]
    qp: BTreeMap<(String, u32, String, String), (u64, f64)>,
}

impl FleetTruth {
    pub(super) fn new(
        plan: &FleetPlan,
        start_ns: i64,
        vehicles: &[Vehicle],
        sets: &[TrainSet],
    ) -> FleetTruth {
        let mut list = Vec::new();
        for s in sets {
            for (i, &vi) in s.vehicles.iter().enumerate() {
                let v = &vehicles[vi];
                list.push(VehicleTruth {
                    number: v.number.compact(),
                    class: v.make.class().to_string(),
                    owner: v.number.aar().map(|a| a.mark().to_string()),
                    train: s.name.clone(),
                    position: i as u32 + 1,
                });
            }
        }
        let defects = plan
            .defects
            .iter()
            .map(|d| defect_truth(plan, start_ns, (vehicles, sets), &list, d))
            .collect();
        FleetTruth {
            start_ns,
            days: plan.days,
            reports: 0,
            vehicle_passes: 0,
            wheel_readings: 0,
            vehicles: list,
            defects,
            curve_qp: Vec::new(),
            qp: BTreeMap::new(),
        }
    }

    pub(super) fn add(&mut self, report: &TrainReport, pass: &PassTruth, t_day: f64, site: &str) {
        self.reports += 1;
        self.vehicle_passes += report.vehicles.len() as u64;
        self.wheel_readings += report
            .axles
            .iter()
            .map(|a| a.wheels.len() as u64)
            .sum::<u64>();
        for d in self.defects.iter_mut().filter(|d| d.wheel_key.is_some()) {
            let key = d.wheel_key.as_deref();
            d.readings.extend(
                pass.wheels
                    .iter()
                    .filter(|w| Some(w.0.as_str()) == key)
                    .map(|w| (w.1, w.2, w.3)),
            );
        }
        let direction = report.direction.clone().unwrap_or_default();
        for (class, qp) in &pass.qp {
            let e = self
                .qp
                .entry((
                    site.to_string(),
                    t_day as u32,
                    class.to_string(),
                    direction.clone(),
                ))
                .or_default();
            e.0 += 1;
            e.1 += qp;
        }
    }

    /// Closes the daily Q/P sums into [`FleetTruth::curve_qp`].
    pub(super) fn finish(&mut self) {
        self.curve_qp = self
            .qp
            .iter()
            .map(|((site, day, class, direction), (n, sum))| QpDay {
                site: site.clone(),
                day: *day,
                class: class.clone(),
                direction: direction.clone(),
                n: *n,
                sum: *sum,
            })
            .collect();
    }

    /// The noiseless mean Q/P of running axle 1 on the outer rail at
    /// `site` over days `from..to` (half open), by class and direction.
    pub fn mean_curve_qp(&self, site: &str, from: u32, to: u32) -> BTreeMap<(String, String), f64> {
        let mut acc: BTreeMap<(String, String), (u64, f64)> = BTreeMap::new();
        for d in self
            .curve_qp
            .iter()
            .filter(|d| d.site == site && (from..to).contains(&d.day))
        {
            let e = acc
                .entry((d.class.clone(), d.direction.clone()))
                .or_default();
            e.0 += d.n;
            e.1 += d.sum;
        }
        acc.into_iter()
            .map(|(k, (n, s))| (k, s / n as f64))
            .collect()
    }
}

/// One defect's truth, before any reading.
fn defect_truth(
    plan: &FleetPlan,
    start_ns: i64,
    (vehicles, sets): (&[Vehicle], &[TrainSet]),
    list: &[VehicleTruth],
    d: &Defect,
) -> DefectTruth {
    let day_ns = |d: f64| start_ns + (d * 86_400e9) as i64;
    let t = d.target();
    let number = list
        .iter()
        .find(|v| v.train == t.train && v.position == t.vehicle)
        .map(|v| v.number.clone())
        .unwrap_or_default();
    let (key, from, until) = match d {
        Defect::Flat {
            axle,
            side,
            from_day,
            until_day,
            ..
        }
        | Defect::WarmBearing {
            axle,
            side,
            from_day,
            until_day,
            ..
        } => (
            Some(format!("{number}:{axle}:{side}")),
            *from_day,
            Some(*until_day),
        ),
        Defect::Overload { .. } => (None, 0.0, None),
        Defect::Imbalance { until_day, .. } | Defect::StiffBogie { until_day, .. } => {
            (None, 0.0, Some(*until_day))
        }
    };
    let flat = match d {
        Defect::Flat {
            from_day,
            until_day,
            length_mm,
            ..
        } => flat_reference(plan, sets, vehicles, &t).map(|(static_kn, speed_kmh)| FlatReference {
            static_kn,
            speed_kmh,
            from_ns: day_ns(*from_day),
            until_ns: day_ns(*until_day),
            length_mm: *length_mm,
        }),
        _ => None,
    };
    DefectTruth {
        kind: d.kind().to_string(),
        vehicle_number: number,
        wheel_key: key,
        from_ns: day_ns(from),
        until_ns: until.map(day_ns),
        readings: Vec::new(),
        flat,
    }
}

/// A flat vehicle's wheel load fully loaded, kN, and its train's highest
/// speed over the sites of its line, km/h.
fn flat_reference(
    plan: &FleetPlan,
    sets: &[TrainSet],
    vehicles: &[Vehicle],
    t: &super::plan::Target,
) -> Option<(f64, f64)> {
    let set = sets.iter().find(|s| s.name == t.train)?;
    let v = &vehicles[*set.vehicles.get(t.vehicle as usize - 1)?];
    let p = &plan.trains[set.plan];
    let line = plan.lines.iter().find(|l| l.name == p.line)?;
    let speed = line
        .speed_kmh
        .iter()
        .fold(0.0f64, |m, s| m.max(s.min(p.max_speed_kmh)));
    let static_kn = v.make.full_axle_t() * wayside_types::units::STANDARD_GRAVITY / 2.0;
    Some((static_kn, speed))
}
