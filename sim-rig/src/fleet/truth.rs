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
        let day_ns = |d: f64| start_ns + (d * 86_400e9) as i64;
        let defects =
            plan.defects
                .iter()
                .map(|d| {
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
                        Defect::Imbalance { until_day, .. }
                        | Defect::StiffBogie { until_day, .. } => (None, 0.0, Some(*until_day)),
                    };
                    DefectTruth {
                        kind: d.kind().to_string(),
                        vehicle_number: number,
                        wheel_key: key,
                        from_ns: day_ns(from),
                        until_ns: until.map(day_ns),
                        readings: Vec::new(),
                    }
                })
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
