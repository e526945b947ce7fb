//! One train over one site: every wheel's loads, forces and box
//! temperature from the vehicle's state that day, measured with the
//! site's scatter and gain, as the site's train report v2.

use rand::Rng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use wayside_messages::{
    AxleReport, BogieReport, Methods, TRAIN_REPORT_SCHEMA, TrainInfo, TrainReport, Validity,
    VehicleReport, WheelReport,
};
use wayside_types::units::{Rail as SiteRail, STANDARD_GRAVITY, format_rfc3339_utc};
use wayside_vehicle::{Orientation, Rail, Side, WheelKey};

use super::roster::Vehicle;
use crate::generate::Curving;
use crate::scenario::Curve;

/// The impact increment of a fresh 50 mm flat under a 750 kg wheel on a
/// finite-element track (rail on discrete pad–sleeper–ballast supports),
/// kN over static, at 30, 60 and 100 km/h: the external reference of
/// `design/domain.md` §5 (peaks 238, 252, 335 kN at 100 kN static).
pub const FLAT_REFERENCE_KN: [(f64, f64); 3] = [(30.0, 138.0), (60.0, 152.0), (100.0, 235.0)];

/// The reference flat's length, mm.
pub const FLAT_REFERENCE_MM: f64 = 50.0;

/// Chance that a flat's impact falls fully inside a crib window; else the
/// bridges see a part of it (uniform 30 to 100 %).
pub const FLAT_CATCH: f64 = 0.6;

/// The impact increment of a flat `length_mm` long at `speed_kmh`, kN:
/// the reference by speed (linear between its points, and beyond them
/// along the nearest segment), scaled by length. Above the speed at
/// which the wheel leaves the rail the impact velocity is √(2·a·depth)
/// and the depth L²/(4D), so it grows as L; below it, as v·L/(2R): both
/// in proportion to L.
pub fn flat_increment_kn(length_mm: f64, speed_kmh: f64) -> f64 {
    let r = FLAT_REFERENCE_KN;
    let seg = if speed_kmh < r[1].0 {
        (r[0], r[1])
    } else {
        (r[1], r[2])
    };
    let (a, b) = seg;
    let at = a.1 + (b.1 - a.1) * (speed_kmh - a.0) / (b.0 - a.0);
    (at.max(0.0) * length_mm / FLAT_REFERENCE_MM).max(0.0)
}

/// One wheel's state that day, from the injected defects.
#[derive(Debug, Clone, Default)]
pub(super) struct WheelState {
    pub(super) flat_mm: Option<f64>,
    pub(super) warm_k: f64,
}

/// One vehicle's state that day.
#[derive(Debug, Clone, Default)]
pub(super) struct VehicleState {
    /// By axle from the A end and side (left, right).
    pub(super) wheels: [[WheelState; 2]; 4],
    pub(super) axle_load_t: Option<f64>,
    pub(super) lean: Option<f64>,
    pub(super) extra_qp: f64,
}

/// The site as this pass finds it.
pub(super) struct SiteNow<'a> {
    pub(super) id: &'a str,
    pub(super) curve: Option<Curve>,
    pub(super) gain: f64,
}

/// The train as it runs this pass.
pub(super) struct TrainNow<'a> {
    pub(super) vehicles: Vec<(&'a Vehicle, VehicleState, f64)>, // vehicle, state, axle load t
    pub(super) increasing: bool,
    /// An outbound run (the sets' vehicles in formed order and
    /// orientation); a return runs reversed.
    pub(super) outbound: bool,
    pub(super) speed_kmh: f64,
    pub(super) start_ns: i64,
    pub(super) train_number: String,
    pub(super) tag_missed: Vec<bool>,
}

/// What the pass was, besides its report: each reading's truth.
#[derive(Debug, Clone, Default)]
pub(super) struct PassTruth {
    /// (wheel key, time, peak kN, box K) of every keyed wheel.
    pub(super) wheels: Vec<(String, i64, f64, f64)>,
    /// (class, running axle 1's noiseless Q/P on the outer rail) per
    /// vehicle, at a curve site.
    pub(super) qp: Vec<(&'static str, f64)>,
}

struct Noise {
    unit: Normal<f64>,
}

impl Noise {
    fn n(&self, rng: &mut StdRng, sd: f64) -> f64 {
        self.unit.sample(rng) * sd
    }
}

/// The report of `train` over `site`, with message and pass IDs given.
pub(super) fn report(
    site: &SiteNow<'_>,
    train: &TrainNow<'_>,
    ids: (String, String),
    rng: &mut StdRng,
) -> (TrainReport, PassTruth) {
    let v_mps = train.speed_kmh / 3.6;
    // The site's rail A is on the train's left when it runs the way the
    // site's positions increase.
    let left_rail = if train.increasing {
        SiteRail::A
    } else {
        SiteRail::B
    };
    let mut pass = Pass {
        site,
        train,
        noise: Noise {
            unit: Normal::new(0.0, 1.0).expect("a spread"),
        },
        v_mps,
        left_rail,
        curving: site
            .curve
            .as_ref()
            .map(|c| Curving::with_gauge(c, 1.435, left_rail, v_mps)),
        rng,
        truth: PassTruth::default(),
    };
    let order: Vec<usize> = if train.outbound {
        (0..train.vehicles.len()).collect()
    } else {
        (0..train.vehicles.len()).rev().collect()
    };
    let mut vehicles = Vec::new();
    let mut axles = Vec::new();
    let mut front_m = 0.0;
    // The previous vehicle's last axle to its rear end, m.
    let mut tail_m = 0.0;
    for (pos, &vi) in order.iter().enumerate() {
        vehicles.push(pass.vehicle(vi, pos as i64 + 1, (front_m, tail_m), &mut axles));
        let (length, offsets) = train.vehicles[vi].0.make.geometry();
        front_m += length;
        tail_m = length - offsets[3];
    }
    let truth = std::mem::take(&mut pass.truth);
    let end_ns = train.start_ns + ((front_m + 5.0) / v_mps * 1e9) as i64;
    let total: f64 = vehicles.iter().filter_map(|v| v.load_kn).sum();
    let report = TrainReport {
        schema: TRAIN_REPORT_SCHEMA.into(),
        message_id: ids.0,
        site_id: site.id.to_string(),
        pass_id: ids.1,
        train: TrainInfo {
            identified: true,
            operator: Some(80),
            train_number: Some(train.train_number.clone()),
            operation_number: None,
        },
        start_time: Some(format_rfc3339_utc(train.start_ns - 2_000_000_000)),
        end_time: Some(format_rfc3339_utc(end_ns)),
        direction: Some(
            if train.increasing {
                "increasing"
            } else {
                "decreasing"
            }
            .into(),
        ),
        speed_kmh: Some(round(train.speed_kmh, 2)),
        axle_count: axles.len() as i64,
        vehicle_count: vehicles.len() as i64,
        total_load_kn: Some(round(total, 2)),
        mass_t: Some(round(total / STANDARD_GRAVITY, 2)),
        validity: Validity {
            valid: true,
            flags: Vec::new(),
        },
        methods: methods(),
        vehicles,
        axles,
        software_version: Some(format!("sim-rig fleet {}", env!("CARGO_PKG_VERSION"))),
        calibration_version: Some(format!("cal-{:016x}", site.gain.to_bits())),
    };
    (report, truth)
}

/// One pass being made: the site, the train, and the pass's random
/// stream (drawn in a fixed order, so a seed gives one fleet).
struct Pass<'a, 'r> {
    site: &'a SiteNow<'a>,
    train: &'a TrainNow<'a>,
    noise: Noise,
    v_mps: f64,
    /// The site's rail under the train's left wheels.
    left_rail: SiteRail,
    curving: Option<Curving<'a>>,
    rng: &'r mut StdRng,
    truth: PassTruth,
}

/// A vehicle's place and name in the pass.
struct Placed<'v> {
    vehicle: &'v Vehicle,
    state: &'v VehicleState,
    o: Orientation,
    named: bool,
}

impl Pass<'_, '_> {
    /// Vehicle `vi` of the set, `index`th over the site, its front
    /// `front_m` behind the train's and `tail_m` behind the previous
    /// vehicle's last axle; its axles go onto `axles`.
    fn vehicle(
        &mut self,
        vi: usize,
        index: i64,
        (front_m, tail_m): (f64, f64),
        axles: &mut Vec<AxleReport>,
    ) -> VehicleReport {
        let (vehicle, state, axle_load_t) = &self.train.vehicles[vi];
        let a_leads = vehicle.a_leads_out == self.train.outbound;
        let v = Placed {
            vehicle,
            state,
            o: if a_leads {
                Orientation::ALeading
            } else {
                Orientation::BLeading
            },
            named: !self.train.tag_missed[vi],
        };
        let (_, offsets) = vehicle.make.geometry();
        let lean = state.lean.unwrap_or(vehicle.lean);
        let dynamic = 1.0 + self.noise.n(self.rng, 0.01);
        let first_axle = axles.len() as i64 + 1;
        let mut sums = [0.0f64; 2]; // by site rail A, B
        let mut bogies = Vec::new();
        for (k, off) in offsets.iter().enumerate() {
            let axle_from_a = if a_leads { k + 1 } else { 4 - k };
            let (loads, lateral) = self.axle_forces(&v, k, axle_load_t * dynamic, lean);
            let time_ns = self.train.start_ns + ((front_m + off) / self.v_mps * 1e9) as i64;
            let mut wheels = Vec::new();
            for (ti, rail) in [Rail::Left, Rail::Right].into_iter().enumerate() {
                let (w, vertical) = self.wheel(
                    &v,
                    (k, axle_from_a, rail),
                    (loads[ti], lateral[ti]),
                    time_ns,
                );
                sums[usize::from(w.rail == "B")] += vertical;
                wheels.push(w);
            }
            // Wheels in site rail order, A first.
            wheels.sort_by(|a, b| a.rail.cmp(&b.rail));
            let (a, b) = (
                wheels[0].vertical_kn.unwrap_or(0.0),
                wheels[1].vertical_kn.unwrap_or(0.0),
            );
            let unloading = (a - b).abs() / (a + b);
            axles.push(AxleReport {
                index: axles.len() as i64 + 1,
                vehicle: Some(index),
                time: format_rfc3339_utc(time_ns),
                speed_kmh: Some(round(self.train.speed_kmh, 2)),
                spacing_m: Some(if axles.is_empty() {
                    0.0
                } else {
                    round(offsets_gap(&offsets, k, tail_m), 3)
                }),
                acceleration_mps2: None,
                imbalance_percent: Some(round(unloading * 100.0, 2)),
                unloading_ratio: Some(round(unloading, 4)),
                unloaded_rail: Some(if a < b { "A" } else { "B" }.into()),
                valid: true,
                wheels,
                axle_in_vehicle: v.named.then_some(axle_from_a as i64),
            });
            if k % 2 == 1 {
                bogies.push(bogie(&axles[axles.len() - 2..]));
            }
        }
        let load = sums[0] + sums[1];
        VehicleReport {
            index,
            first_axle,
            axle_count: 4,
            load_kn: Some(round(load, 2)),
            mass_t: Some(round(load / STANDARD_GRAVITY, 2)),
            load_rail_a_kn: Some(round(sums[0], 2)),
            load_rail_b_kn: Some(round(sums[1], 2)),
            imbalance_percent: Some(round((sums[0] - sums[1]).abs() / load * 100.0, 2)),
            diagonal_imbalance_percent: None,
            imbalance_convention: Some("abs(L-R)/(L+R)".into()),
            unloading_ratio: bogies
                .iter()
                .filter_map(|b| b.unloading_ratio)
                .reduce(f64::max),
            bogies,
            position: Some(index),
            number: v.named.then(|| vehicle.number.compact()),
            class: v.named.then(|| vehicle.make.class().to_string()),
            owner: v
                .named
                .then(|| vehicle.number.aar().map(|a| a.mark().to_string()))
                .flatten(),
            orientation: v
                .named
                .then(|| if a_leads { "a_leading" } else { "b_leading" }.into()),
            identity_source: Some(if v.named { "tag" } else { "none" }.into()),
            tag_reads: Some(i64::from(v.named)),
        }
    }

    /// Axle `k` (in passage) of `v`: its travel-frame [left, right]
    /// loads and lateral forces, N, at axle load `axle_load_t` leaning
    /// `lean` to the vehicle's left.
    fn axle_forces(
        &mut self,
        v: &Placed<'_>,
        k: usize,
        axle_load_t: f64,
        lean: f64,
    ) -> ([f64; 2], [f64; 2]) {
        let mut loads = [0.0; 2];
        for (ti, rail) in [Rail::Left, Rail::Right].into_iter().enumerate() {
            let sign = if v.o.side_over(rail) == Side::Left {
                1.0
            } else {
                -1.0
            };
            loads[ti] = axle_load_t * 1000.0 * STANDARD_GRAVITY / 2.0 * (1.0 + sign * lean);
        }
        let mut lateral = [0.0; 2];
        let Some(c) = &self.curving else {
            return (loads, lateral);
        };
        let bogie_leading = k.is_multiple_of(2);
        c.apply(bogie_leading, &mut loads, &mut lateral);
        let outer = outer_index(self.site, self.left_rail);
        let a_end_bogie = (k < 2) == (v.o == Orientation::ALeading);
        if bogie_leading && a_end_bogie && v.state.extra_qp > 0.0 {
            lateral[outer] += v.state.extra_qp * loads[outer];
        }
        if k == 0 {
            self.truth
                .qp
                .push((v.vehicle.make.class(), lateral[outer] / loads[outer]));
        }
        (loads, lateral)
    }

    /// The wheel on travel-frame `rail` of axle `k` (in passage; `axle`
    /// from the A end) under `load` and `lateral` N, as the site reports
    /// it, and its vertical load unrounded.
    fn wheel(
        &mut self,
        v: &Placed<'_>,
        (k, axle, rail): (usize, usize, Rail),
        (load, lateral): (f64, f64),
        time_ns: i64,
    ) -> (WheelReport, f64) {
        let (noise, rng, speed) = (&self.noise, &mut *self.rng, self.train.speed_kmh);
        let side = usize::from(v.o.side_over(rail) == Side::Right);
        let ws = &v.state.wheels[axle - 1][side];
        let site_rail = if (rail == Rail::Left) == (self.left_rail == SiteRail::A) {
            "A"
        } else {
            "B"
        };
        let p_kn = load / 1000.0;
        let vertical = p_kn * self.site.gain * (1.0 + noise.n(rng, 0.03));
        let lateral_kn = if self.curving.is_some() {
            lateral / 1000.0 * (1.0 + noise.n(rng, 0.05)) + noise.n(rng, 1.0)
        } else {
            noise.n(rng, 0.03 * p_kn)
        };
        let qp = lateral_kn.abs() / vertical;
        let (impact, accel) = match ws.flat_mm {
            Some(l) => {
                let catch = if rng.random::<f64>() < FLAT_CATCH {
                    1.0
                } else {
                    rng.random_range(0.3..1.0)
                };
                let inc = catch * flat_increment_kn(l, speed) * self.site.gain;
                (inc, 3.0 + inc * 0.25)
            }
            None => (
                vertical * noise.n(rng, 0.04).abs(),
                3.0 + noise.n(rng, 0.5).abs(),
            ),
        };
        let peak = vertical + impact;
        let box_k = (12.0
            + 0.12 * speed
            + v.vehicle.bearing_k[axle - 1][side]
            + noise.n(rng, 4.0)
            + ws.warm_k)
            .max(0.0);
        let key = v.named.then(|| {
            WheelKey::at_site(v.vehicle.number, k as u8, 4, v.o, rail)
                .expect("four axles")
                .to_key_text()
        });
        if let Some(key) = &key {
            self.truth.wheels.push((key.clone(), time_ns, peak, box_k));
        }
        let report = WheelReport {
            rail: site_rail.into(),
            side: Some(if rail == Rail::Left { "left" } else { "right" }.into()),
            vertical_kn: Some(round(vertical, 2)),
            peak_kn: Some(round(peak, 2)),
            lateral_kn: Some(round(lateral_kn, 2)),
            derailment_coefficient: Some(round(qp, 4)),
            box_above_ambient_k: Some(round(box_k, 1)),
            impact_kn: Some(round(impact, 2)),
            dynamic_ratio: Some(round(peak / vertical, 3)),
            qp_peak: Some(round(qp * 1.08, 4)),
            qp_event_ms: Some(0.0),
            qp_event_unbounded: false,
            qp_limit: Some(0.8),
            qp_sliding_mean: Some(round(qp, 4)),
            coverage: Some(0.4),
            accel_peak_mps2: Some(round(accel, 2)),
            cribs: 4,
            valid: true,
            flags: Vec::new(),
            key,
        };
        (report, vertical)
    }
}

/// A bogie from its two axles' reports.
fn bogie(pair: &[AxleReport]) -> BogieReport {
    let load = |r: &str| {
        pair.iter()
            .flat_map(|x| &x.wheels)
            .filter(|w| w.rail == r)
            .filter_map(|w| w.vertical_kn)
            .sum::<f64>()
    };
    let (la, lb) = (load("A"), load("B"));
    BogieReport {
        load_kn: Some(round(la + lb, 2)),
        imbalance_percent: Some(round((la - lb).abs() / (la + lb) * 100.0, 2)),
        diagonal_imbalance_percent: None,
        unloading_ratio: pair
            .iter()
            .filter_map(|x| x.unloading_ratio)
            .reduce(f64::max),
    }
}

/// Index of the curve's outer rail in the train's [left, right].
fn outer_index(site: &SiteNow<'_>, left_rail: SiteRail) -> usize {
    let outer_is_a = site.curve.as_ref().is_some_and(|c| c.outer_rail == "A");
    usize::from(outer_is_a != (left_rail == SiteRail::A))
}

/// The distance from the previous axle to axle `i` of a vehicle (its
/// first axle: from the previous vehicle's last, `tail_m` from its end).
fn offsets_gap(offsets: &[f64; 4], i: usize, tail_m: f64) -> f64 {
    match i {
        0 => offsets[0] + tail_m,
        _ => offsets[i] - offsets[i - 1],
    }
}

fn round(x: f64, places: i32) -> f64 {
    let f = 10f64.powi(places);
    (x * f).round() / f
}

fn methods() -> Methods {
    let m = |s: &str| format!("sim-rig fleet: {s}");
    Methods {
        lateral_force: m("curving forces"),
        derailment_coefficient: m("lateral over vertical"),
        axlebox_temperature: m("box above ambient"),
        vertical_load: m("static load with scatter"),
        speed: m("line speed with scatter"),
        vehicle_grouping: m("roster"),
        derailment_coefficient_rule: "quasi_static".into(),
        derailment_coefficient_short_event: m("none"),
        derailment_coefficient_sliding_mean: m("none"),
        unloading_ratio: m("per axle"),
        coverage: m("fixed"),
        flat_rail_acceleration: m("proportional to the impact"),
    }
}
