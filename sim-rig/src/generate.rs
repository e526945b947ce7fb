//! From a scenario to frames and ground truth.
//!
//! Signals come from physical models:
//! - every bridge reads the wheels through its influence line, computed from
//!   the rail as a beam on discrete sleeper supports ([`crate::track`]);
//! - a wheel's vertical force is its static load (with curving load transfer)
//!   plus, for a flat wheel, the impact force of the wheel–rail contact model
//!   ([`crate::contact`]) as the bridge bandwidth passes it;
//! - lateral forces come from a quasi-static curving model plus spikes;
//! - the instruments add gauge-factor and gain errors, cross-talk, zero drift
//!   with temperature, mains pickup, noise, quantisation and saturation (the
//!   DBC's range), dead and stuck channels;
//! - the CAN link loses, delays, reorders and bursts frames.

use std::collections::HashMap;
use std::io::Write;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;
use wayside_acquisition::{CanId, FrameRecord, WireFormat};
use wayside_types::config::{Channel, ChannelKind, SiteConfig, TravelDirection};
use wayside_types::units::{Rail, STANDARD_GRAVITY, Side, kmh_to_mps, kn_to_tonnes};

use crate::contact::{self, ContactParams, Flat, FlatShape};
use crate::motion::Motion;
use crate::scenario::{ResolvedVehicle, Scenario, ScenarioError, Sensors};
use crate::track::{InfluenceLine, RailSection, TrackModel, TrackParams};

/// Lateral bridge output per kN (rail-foot bridge, nominal).
pub const LATERAL_SENSITIVITY_UVV_PER_KN: f64 = 2.0;

/// Half-length of the zone around an IR scanner in which it sees an axlebox, m.
pub const BOX_GATE_HALF_M: f64 = 0.075;
/// Where the scanner's beam crosses the wheel web / brake disc, relative to
/// the axlebox zone (the classic false target, outside the box gate), m.
pub const WHEEL_SPOT_OFFSET_M: f64 = 0.35;

/// Bridge output per kN of shear difference for a rail profile, µV/V
/// (gauge factor 2, ±45° full bridge: GF/4 · γ, γ = V·Q/(I·t·G)).
pub fn shear_sensitivity_uvv_per_kn(profile: &str) -> f64 {
    let rail = RailSection::by_name(profile).unwrap_or_else(RailSection::uic60e1);
    crate::track::crib_bridge_uvv(1000.0, 0.0, &rail, 2.0)
}

/// A flat as the truth describes it.
#[derive(Debug, Clone, Serialize)]
pub struct TruthFlat {
    pub length_mm: f64,
    pub shape: String,
    pub depth_mm: f64,
    /// Highest vertical force of the wheel (static plus impact, through the
    /// bridges' bandwidth), kN.
    pub peak_kn: f64,
    /// Highest part of a bridge reading this wheel produced (its force
    /// times the crib's influence, through the bridge bandwidth): what the
    /// site could see, kN; `None` if no impact fell inside a crib.
    pub peak_in_view_kn: Option<f64>,
    /// Impacts that fell inside a crib window.
    pub impacts_in_view: u32,
    /// Impacts within 0.9 m of a rail accelerometer on the wheel's rail.
    pub impacts_near_accelerometer: u32,
    /// At least one impact near an accelerometer.
    pub heard_by_accelerometer: bool,
}

/// Ground truth of one wheel.
#[derive(Debug, Clone, Serialize)]
pub struct TruthWheel {
    pub rail: Rail,
    /// In the train's initial direction of travel.
    pub side: Side,
    /// Quasi-static vertical force, kN.
    pub vertical_kn: f64,
    /// Quasi-static lateral force, positive towards the rail's field side, kN.
    pub lateral_kn: f64,
    /// What the lateral bridges saw: the quasi-static force plus any short
    /// spike, as the median over the central half of each lateral crib
    /// window, averaged over the cribs, kN.
    pub lateral_seen_kn: f64,
    /// lateral / vertical.
    pub derailment_coefficient: f64,
    /// Highest lateral / vertical over the central halves of the lateral
    /// bridges' crib windows (spikes included).
    pub qp_peak_seen: f64,
    /// How long lateral / vertical stayed above the site's base limit, s
    /// (0 if never; infinite when the quasi-static ratio alone exceeds it).
    pub qp_event_s: f64,
    pub wheel_diameter_m: f64,
    pub flat: Option<TruthFlat>,
    pub box_above_ambient_k: f64,
    pub hot_wheel_above_ambient_k: Option<f64>,
    /// Fraction of the circumference that passed over crib windows.
    pub coverage: f64,
}

/// Ground truth of one axle.
#[derive(Debug, Clone, Serialize)]
pub struct TruthAxle {
    /// 1-based from the front of the train in its initial direction of travel.
    pub index: u32,
    pub vehicle: u32,
    pub bogie: u32,
    /// Distance behind the train's front, m.
    pub offset_from_front_m: f64,
    /// Distance to the previous axle, m (0 for the first).
    pub spacing_m: f64,
    /// Speed when first over the first station it reached, km/h.
    pub speed_kmh: f64,
    /// Every time the axle was over the centre of each vertical-bridge
    /// station (stations ordered by position), seconds since the UNIX epoch.
    pub station_times_s: Vec<Vec<f64>>,
    /// `[rail A, rail B]`.
    pub wheels: [TruthWheel; 2],
}

/// Ground truth of one vehicle.
#[derive(Debug, Clone, Serialize)]
pub struct TruthVehicle {
    pub index: u32,
    pub label: String,
    pub first_axle: u32,
    pub axle_count: u32,
    pub length_m: f64,
    pub load_kn: f64,
    pub mass_t: f64,
    /// |ΣL − ΣR| / Σ, percent.
    pub imbalance_percent: f64,
}

/// Train identification as the beacon sent it.
#[derive(Debug, Clone, Serialize)]
pub struct TruthTrain {
    pub identified: bool,
    pub operator: Option<u8>,
    pub train_number: Option<String>,
    pub operation_number: Option<u16>,
}

/// One pass of the train over the site.
#[derive(Debug, Clone, Serialize)]
pub struct TrainTruth {
    pub run: u32,
    pub direction: TravelDirection,
    pub speed_kmh: f64,
    pub start_s: f64,
    pub end_s: f64,
    pub first_axle_s: f64,
    pub last_axle_s: f64,
    pub axle_count: u32,
    /// The train stopped on the site / reversed.
    pub stops: bool,
    pub reverses: bool,
    /// Axles that stood still inside a vertical crib window (their cribs
    /// stay loaded while the train stands).
    pub standing_in_crib: Vec<u32>,
    pub train: TruthTrain,
    pub total_load_kn: f64,
    pub mass_t: f64,
    pub vehicles: Vec<TruthVehicle>,
    pub axles: Vec<TruthAxle>,
}

/// Everything the simulator knows about what it generated.
#[derive(Debug, Clone, Serialize)]
pub struct Truth {
    pub scenario: String,
    pub purpose: String,
    pub site_id: String,
    pub start_s: f64,
    pub end_s: f64,
    pub trains: Vec<TrainTruth>,
    pub frames: u64,
    pub dropped_frames: u64,
    pub burst_lost_frames: u64,
    pub reordered_frames: u64,
    pub garbage_lines: u32,
    pub unknown_id_frames: u32,
    pub dead_channels: Vec<String>,
    pub stuck_channels: Vec<String>,
    /// Worst-case load of each bus while the scenario runs, percent.
    pub bus_load_percent: Vec<(String, f64)>,
}

impl Truth {
    /// The wheel loads as a calibration vehicle's instrumented wheelsets
    /// measured them over the lateral bridges: one CSV row per wheel
    /// (`run,axle,rail,vertical_kn,lateral_kn`), axles numbered from the
    /// front of the train. This is the reference `wayside calibrate` fits
    /// the bridges' cross-talk against.
    pub fn reference_loads_csv(&self) -> String {
        let mut s = String::from(
            "# reference wheel loads (instrumented wheelsets), kN; lateral positive towards the field side\nrun,axle,rail,vertical_kn,lateral_kn\n",
        );
        for t in &self.trains {
            for a in &t.axles {
                for w in &a.wheels {
                    s.push_str(&format!(
                        "{},{},{},{:.4},{:.4}\n",
                        t.run,
                        a.index,
                        w.rail.as_str(),
                        w.vertical_kn,
                        w.lateral_seen_kn
                    ));
                }
            }
        }
        s
    }

    /// The first (often only) train.
    pub fn train(&self) -> Option<&TrainTruth> {
        self.trains.first()
    }
}

/// Why a scenario could not be generated.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GenerateError {
    #[error("writing the output failed: {0}")]
    Io(#[from] std::io::Error),
    #[error(
        "the scenario needs {needed:.1} % of bus {bus}, more than its {limit:.1} % limit; the bus cannot carry it"
    )]
    BusOverload {
        bus: String,
        needed: f64,
        limit: f64,
    },
    #[error("the site has no vertical-bridge stations")]
    NoStations,
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("the track model: {0}")]
    Track(String),
    #[error("the contact model: {0}")]
    Contact(String),
    #[error("channel {0:?} named by the scenario is not configured at the site")]
    UnknownChannel(String),
    #[error("the train never leaves the site within max_duration_s ({0} s)")]
    NeverLeaves(f64),
}

/// Where generated frames go: a log, or live interfaces.
pub trait FrameSink {
    fn frame(&mut self, f: &FrameRecord, iface: &str) -> std::io::Result<()>;
    /// A line that is not a frame (only logs can carry it).
    fn garbage(&mut self, line: &str) -> std::io::Result<()>;
    fn flush(&mut self) -> std::io::Result<()>;
}

/// Writes `candump -L` lines.
#[derive(Debug)]
pub struct LogSink<W: Write> {
    pub out: W,
}

impl<W: Write> FrameSink for LogSink<W> {
    fn frame(&mut self, f: &FrameRecord, iface: &str) -> std::io::Result<()> {
        writeln!(self.out, "{}", f.to_candump_line(iface))
    }
    fn garbage(&mut self, line: &str) -> std::io::Result<()> {
        writeln!(self.out, "{line}")
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

// ---------------------------------------------------------------------------
// The train
// ---------------------------------------------------------------------------

/// A periodic impact pattern: force increment against rolling distance.
#[derive(Debug, Clone)]
struct ImpactPattern {
    /// ΔF in N at rolling distance `i · ds` within one revolution.
    delta_n: Vec<f64>,
    ds: f64,
    circumference: f64,
    /// Rolling distance of the flat's centre at s = 0.
    flat_at: f64,
}

impl ImpactPattern {
    fn at(&self, rolling: f64) -> f64 {
        let u = rolling.rem_euclid(self.circumference) / self.ds;
        let i = u.floor() as usize % self.delta_n.len();
        let j = (i + 1) % self.delta_n.len();
        let f = u - u.floor();
        self.delta_n[i] * (1.0 - f) + self.delta_n[j] * f
    }
}

#[derive(Debug, Clone)]
struct SimWheel {
    rail: Rail,
    side: Side,
    vertical_n: f64,
    lateral_n: f64,
    impact: Option<ImpactPattern>,
    flat: Option<(f64, String, f64)>,
    box_k: f64,
    hot_wheel_k: Option<f64>,
    spike: Option<(f64, f64, Option<f64>)>, // (peak N, duration s, centre m)
}

#[derive(Debug, Clone)]
struct SimAxle {
    offset_m: f64,
    vehicle: u32,
    bogie: u32,
    diameter_m: f64,
    wheels: [SimWheel; 2],
}

fn side_from(s: &str) -> Side {
    if s == "left" { Side::Left } else { Side::Right }
}

fn run_value(values: &[f64], run: u32) -> f64 {
    values
        .get(run as usize)
        .or_else(|| values.first())
        .copied()
        .unwrap_or(0.0)
}

/// (vehicle index, label, first axle, axle count, length m)
type VehicleLayout = (u32, String, u32, u32, f64);

/// Builds the axles of the train for one run.
#[allow(clippy::too_many_arguments)]
fn build_axles(
    consist: &[ResolvedVehicle],
    site: &SiteConfig,
    direction: TravelDirection,
    speed_mps: f64,
    curve: Option<&crate::scenario::Curve>,
    run: u32,
    bandwidth_hz: f64,
) -> Result<(Vec<SimAxle>, Vec<VehicleLayout>), GenerateError> {
    let left_rail = site.site.left_rail(direction);
    let rail_of = |side: Side| {
        if side == Side::Left {
            left_rail
        } else {
            left_rail.other()
        }
    };
    let mut axles = Vec::new();
    let mut vehicles = Vec::new();
    let mut front = 0.0;
    let mut bogie_no = 0u32;
    let contact_base = site.track.gauge_m + 0.07;
    // Net lateral acceleration in the curve (cant deficiency).
    let a_ny = curve
        .map(|c| {
            speed_mps * speed_mps / c.radius_m
                - STANDARD_GRAVITY * (c.cant_mm / 1000.0) / contact_base
        })
        .unwrap_or(0.0);
    for (vi, v) in consist.iter().enumerate() {
        let vi = vi as u32 + 1;
        let apb = v.axles_per_bogie as usize;
        let bogie_len = v.wheelbase_m * (apb - 1) as f64;
        let overhang = (v.length_m - v.bogie_centres_m - bogie_len) / 2.0;
        let mut local = Vec::new();
        for b in 0..2 {
            let start = overhang + b as f64 * v.bogie_centres_m;
            for k in 0..apb {
                local.push(start + k as f64 * v.wheelbase_m);
            }
        }
        let first = axles.len() as u32 + 1;
        for (k, x) in local.iter().enumerate() {
            let bogie = bogie_no + 1 + (k / apb) as u32;
            let leading = k % apb == 0;
            let axle_in_vehicle = k as u32 + 1;
            let mut loads_n = [v.wheel_loads_kn[k][0] * 1e3, v.wheel_loads_kn[k][1] * 1e3];
            let mut lateral_n = [v.lateral_kn * 1e3; 2];
            if let Some(c) = curve {
                let w = loads_n[0] + loads_n[1];
                let outer = if c.outer_rail == "A" {
                    Rail::A
                } else {
                    Rail::B
                };
                let outer_side = if rail_of(Side::Left) == outer { 0 } else { 1 };
                let inner_side = 1 - outer_side;
                let transfer = w * a_ny / STANDARD_GRAVITY * c.cg_height_m / contact_base;
                loads_n[outer_side] += transfer;
                loads_n[inner_side] -= transfer;
                let sum_y = w * a_ny / STANDARD_GRAVITY;
                if leading {
                    // The flanging leading axle: the outer flange carries the
                    // net force plus the inner wheel's saturated creep force.
                    let creep = c.friction * loads_n[inner_side].max(0.0);
                    lateral_n[outer_side] += sum_y + creep;
                    lateral_n[inner_side] += creep;
                } else {
                    lateral_n[outer_side] += sum_y / 2.0;
                    lateral_n[inner_side] -= sum_y / 2.0;
                }
            }
            let mut wheels = Vec::with_capacity(2);
            for (si, side) in [Side::Left, Side::Right].into_iter().enumerate() {
                let flat = v
                    .flats
                    .iter()
                    .find(|f| f.axle == axle_in_vehicle && side_from(&f.side) == side);
                let (impact, flat_info) = match flat {
                    Some(f) => {
                        let shape = if f.shape == "worn" {
                            FlatShape::Worn
                        } else {
                            FlatShape::Fresh
                        };
                        let flat = Flat {
                            length_m: f.length_mm / 1000.0,
                            shape,
                            angle_rad: f.angle_deg.to_radians(),
                        };
                        let pattern =
                            impact_pattern(&flat, v, loads_n[si], speed_mps, bandwidth_hz)?;
                        let depth = flat.depth_m(v.wheel_diameter_m) * 1000.0;
                        (Some(pattern), Some((f.length_mm, f.shape.clone(), depth)))
                    }
                    None => (None, None),
                };
                let hot = |list: &[crate::scenario::HotSpot]| {
                    list.iter()
                        .find(|h| h.axle == axle_in_vehicle && side_from(&h.side) == side)
                        .map(|h| run_value(&h.above_ambient_k, run))
                };
                let spike = v
                    .lateral_spikes
                    .iter()
                    .find(|s| s.axle == axle_in_vehicle && side_from(&s.side) == side)
                    .map(|s| (s.peak_kn * 1e3, s.duration_ms / 1000.0, s.at_m));
                wheels.push(SimWheel {
                    rail: rail_of(side),
                    side,
                    vertical_n: loads_n[si],
                    lateral_n: lateral_n[si],
                    impact,
                    flat: flat_info,
                    box_k: hot(&v.hot_boxes).unwrap_or(v.box_above_ambient_k),
                    hot_wheel_k: hot(&v.hot_wheels),
                    spike,
                });
            }
            // Index wheels by rail: [A, B].
            let (wa, wb) = if wheels[0].rail == Rail::A {
                (wheels[0].clone(), wheels[1].clone())
            } else {
                (wheels[1].clone(), wheels[0].clone())
            };
            axles.push(SimAxle {
                offset_m: front + x,
                vehicle: vi,
                bogie,
                diameter_m: v.wheel_diameter_m,
                wheels: [wa, wb],
            });
        }
        bogie_no += 2;
        vehicles.push((vi, v.label.clone(), first, local.len() as u32, v.length_m));
        front += v.length_m;
    }
    Ok((axles, vehicles))
}

/// The periodic force increment of a flat wheel, as the bridges see it.
fn impact_pattern(
    flat: &Flat,
    v: &ResolvedVehicle,
    load_n: f64,
    speed_mps: f64,
    bandwidth_hz: f64,
) -> Result<ImpactPattern, GenerateError> {
    let params = ContactParams {
        wheel_diameter_m: v.wheel_diameter_m,
        unsprung_kg: v.unsprung_kg,
        static_load_n: load_n,
        ..ContactParams::default()
    };
    let circumference = std::f64::consts::PI * v.wheel_diameter_m;
    let speed = speed_mps.max(0.5);
    let revolution_s = circumference / speed;
    let rate = 100_000.0;
    // Four revolutions: the first settles, the last is the periodic pattern.
    let hist = contact::simulate_contact(
        &params,
        std::slice::from_ref(flat),
        speed,
        4.0 * revolution_s,
        rate,
    )
    .map_err(|e| GenerateError::Contact(format!("{e:?}")))?;
    let filtered = contact::low_pass(&hist.force_n, hist.rate_hz, bandwidth_hz);
    let per_rev = (revolution_s * hist.rate_hz).round() as usize;
    let n = filtered.len();
    if per_rev < 8 || n < per_rev {
        return Err(GenerateError::Contact("history too short".into()));
    }
    // Last revolution, indexed by rolling distance from s = 0 (history start).
    let start = n - per_rev;
    let ds = speed / hist.rate_hz;
    let mut delta = vec![0.0; per_rev];
    for (k, f) in filtered[start..].iter().enumerate() {
        let rolling = (start + k) as f64 * ds;
        let slot = ((rolling.rem_euclid(circumference)) / ds) as usize % per_rev;
        delta[slot] = f - load_n;
    }
    Ok(ImpactPattern {
        delta_n: delta,
        ds,
        circumference,
        flat_at: 0.0,
    })
}

// ---------------------------------------------------------------------------
// Instruments
// ---------------------------------------------------------------------------

/// An axle counter's count when a simulation starts.
const COUNTER_START: i64 = 32_700;

#[derive(Debug, Clone)]
enum ChannelModel {
    /// Crib bridge (vertical or lateral): influence line, µV/V per N.
    Bridge {
        vertical: bool,
        il: InfluenceLine,
        reach_m: f64,
        uvv_per_n: f64,
        gain: f64,
        crosstalk: f64,
        zero_uvv: f64,
        mains_phase: f64,
    },
    Accelerometer {
        deflection: InfluenceLine,
        reach_m: f64,
    },
    Scanner,
    Ambient,
    /// Approach axle counter: the net count of axles past it towards
    /// increasing position, from the counter's value before this run
    /// (`World::counter_base`, by slot).
    Counter {
        slot: usize,
    },
}

#[derive(Debug, Clone)]
struct ChannelSim {
    x: f64,
    rail: Rail,
    model: ChannelModel,
    dead: bool,
    stuck: Option<f64>,
}

impl ChannelSim {
    /// Channel `c` as `model`, dead or stuck where the scenario says.
    fn new(c: &Channel, s: &Sensors, model: ChannelModel) -> ChannelSim {
        ChannelSim {
            x: c.position_m.unwrap_or(0.0),
            rail: c.rail.unwrap_or(Rail::A),
            model,
            dead: s.dead_channels.contains(&c.id),
            stuck: s
                .stuck_channels
                .iter()
                .find(|k| k.id == c.id)
                .map(|k| k.value),
        }
    }
}

/// Bridge excitation, amplifier and converter: µV/V in, µV/V out, quantised
/// to the converter's step and clipped at its range.
#[derive(Debug, Clone, Copy)]
struct Adc {
    /// Volts at the converter per µV/V at the bridge.
    volts_per_uvv: f64,
    step_v: f64,
    range_v: f64,
}

impl Adc {
    fn convert(&self, uvv: f64) -> f64 {
        let v = (uvv * self.volts_per_uvv).clamp(-self.range_v, self.range_v - self.step_v);
        (v / self.step_v).round() * self.step_v / self.volts_per_uvv
    }
}

struct World<'a> {
    adc: Adc,
    axles: Vec<SimAxle>,
    motion: &'a Motion,
    dir: f64,
    x0: f64,
    noise_kn: f64,
    acc_noise: f64,
    ambient_c: f64,
    mains_uvv: f64,
    drift_uvv_per_k: f64,
    temp_ramp_k: f64,
    t_start: f64,
    t_span: f64,
    track_mass_kg: f64,
    /// Per axle counter: its count less the axles of this run's train above
    /// it (a train coming from below counts up from the value the last run
    /// left, one coming from above counts down to it as if it had arrived
    /// from beyond the counter).
    counter_base: Vec<i64>,
}

impl World<'_> {
    fn axle_x(&self, a: &SimAxle, s: f64) -> f64 {
        self.x0 + self.dir * (s - a.offset_m)
    }

    /// This run's axles at a position above `x` after the train has run `s`.
    fn axles_above(&self, x: f64, s: f64) -> usize {
        // x_a = x0 + dir (s − off) > x  ⇔  dir·off < dir·s − (x − x0)
        let reach = s - self.dir * (x - self.x0);
        if self.dir > 0.0 {
            self.axles.partition_point(|a| a.offset_m < reach)
        } else {
            self.axles.len() - self.axles.partition_point(|a| a.offset_m <= reach)
        }
    }

    /// Axles within `reach` of position `x` (offsets sorted ascending).
    fn near(&self, x: f64, s: f64, reach: f64) -> std::ops::Range<usize> {
        // x_a = x0 + dir (s − off)  ⇒  off = s − dir (x_a − x0)
        let centre = s - self.dir * (x - self.x0);
        let lo = self.axles.partition_point(|a| a.offset_m < centre - reach);
        let hi = self.axles.partition_point(|a| a.offset_m <= centre + reach);
        lo..hi
    }

    fn vertical_force(&self, w: &SimWheel, s: f64) -> f64 {
        w.vertical_n
            + w.impact
                .as_ref()
                .map(|p| p.at(s + p.flat_at))
                .unwrap_or(0.0)
    }

    fn lateral_force(&self, w: &SimWheel, a: &SimAxle, s: f64, site_centre: f64) -> f64 {
        let mut q = w.lateral_n;
        if let Some((peak, dur, at)) = w.spike {
            // A triangular spike centred on the site (or where the scenario says).
            let v = self.motion.speed(self.t_start).abs().max(0.1);
            let dt = (self.axle_x(a, s) - at.unwrap_or(site_centre)).abs() / v;
            if dt < dur / 2.0 {
                q += peak * (1.0 - 2.0 * dt / dur);
            }
        }
        q
    }

    fn sample(&self, ch: &ChannelSim, t: f64, site_centre: f64, rng: &mut StdRng) -> f64 {
        if let Some(v) = ch.stuck {
            return v;
        }
        if ch.dead {
            // An open bridge drives the converter to its negative rail.
            return f64::NEG_INFINITY;
        }
        let s = self.motion.distance(t);
        let gauss = |rng: &mut StdRng| -> f64 { StandardNormal.sample(rng) };
        match &ch.model {
            ChannelModel::Bridge {
                vertical,
                il,
                reach_m,
                uvv_per_n,
                gain,
                crosstalk,
                zero_uvv,
                mains_phase,
            } => {
                let mut main = 0.0;
                let mut cross = 0.0;
                for a in &self.axles[self.near(ch.x, s, *reach_m)] {
                    let w = &a.wheels[ch.rail.index()];
                    let k = il.at(self.axle_x(a, s));
                    if k == 0.0 {
                        continue;
                    }
                    let p = self.vertical_force(w, s);
                    let q = self.lateral_force(w, a, s, site_centre);
                    let (m, c) = if *vertical { (p, q) } else { (q, p) };
                    main += k * m;
                    cross += k * c;
                }
                let temp = self.temp_ramp_k * ((t - self.t_start) / self.t_span).clamp(0.0, 1.0);
                let signal = (main + crosstalk * cross) * uvv_per_n * gain;
                let uvv = signal
                    + zero_uvv
                    + self.drift_uvv_per_k * temp
                    + self.mains_uvv * (2.0 * std::f64::consts::PI * 50.0 * t + mains_phase).sin()
                    + self.noise_kn * 1e3 * uvv_per_n * gauss(rng);
                self.adc.convert(uvv)
            }
            ChannelModel::Accelerometer {
                deflection,
                reach_m,
            } => {
                // Quasi-static: the second time derivative of the rail's
                // deflection under the moving loads; dynamic: the impact
                // force increments accelerate the track mass, attenuated
                // with distance like the deflection.
                let v = self.motion.speed(t);
                let mut acc = 0.0;
                let w0 = deflection.at(ch.x).abs().max(1e-15);
                for a in &self.axles[self.near(ch.x, s, *reach_m)] {
                    let w = &a.wheels[ch.rail.index()];
                    let x = self.axle_x(a, s);
                    let h = 0.005;
                    let d2 = (deflection.at(x + h) - 2.0 * deflection.at(x) + deflection.at(x - h))
                        / (h * h);
                    acc += w.vertical_n * v * v * d2;
                    if let Some(p) = &w.impact {
                        acc += p.at(s + p.flat_at) / self.track_mass_kg * (deflection.at(x) / w0);
                    }
                }
                acc + self.acc_noise * gauss(rng)
            }
            ChannelModel::Scanner => {
                let mut temp = self.ambient_c + 1.0;
                for a in &self.axles[self.near(ch.x, s, 1.0)] {
                    let w = &a.wheels[ch.rail.index()];
                    let u = self.axle_x(a, s) - ch.x;
                    if u.abs() < BOX_GATE_HALF_M {
                        temp = temp.max(self.ambient_c + w.box_k);
                    }
                    if let Some(k) = w.hot_wheel_k
                        && (u - WHEEL_SPOT_OFFSET_M * self.dir).abs() < 0.06
                    {
                        temp = temp.max(self.ambient_c + k);
                    }
                }
                temp + 0.2 * gauss(rng)
            }
            ChannelModel::Ambient => self.ambient_c + 0.02 * gauss(rng),
            ChannelModel::Counter { slot } => {
                let count = self.counter_base[*slot] + self.axles_above(ch.x, s) as i64;
                // The evaluator's 16-bit signed count wraps.
                ((count + 32_768).rem_euclid(65_536) - 32_768) as f64
            }
        }
    }
}

fn track_model(site: &SiteConfig, lateral: bool) -> Result<TrackModel, GenerateError> {
    let rail = RailSection::by_name(&site.track.rail_profile).unwrap_or_else(RailSection::uic60e1);
    let t = &site.track;
    let mut rail = rail;
    let (pad, ballast) = if lateral {
        // Lateral bending of the rail (about its vertical axis) on the
        // fastenings' lateral stiffness.
        rail.i_m4 = rail.iz_m4;
        (t.lateral_fastening_stiffness_mn_m * 1e6, 1e13)
    } else {
        (t.pad_stiffness_mn_m * 1e6, t.ballast_stiffness_mn_m * 1e6)
    };
    let sleepers = 70;
    // The centre of the instruments on the site (the approach axle
    // counters stand out on the approaches).
    let positions: Vec<f64> = site.instrument_positions().collect();
    let mid = positions.iter().sum::<f64>() / positions.len().max(1) as f64;
    let first = t.sleeper_origin_m
        + ((mid - t.sleeper_origin_m) / t.sleeper_spacing_m).round() * t.sleeper_spacing_m
        - (sleepers / 2) as f64 * t.sleeper_spacing_m;
    TrackModel::new(TrackParams {
        rail,
        sleeper_spacing_m: t.sleeper_spacing_m,
        pad_stiffness_n_m: pad,
        ballast_stiffness_n_m: ballast,
        sleepers,
        elements_per_bay: 8,
        first_sleeper_x_m: first,
    })
    .map_err(|e| GenerateError::Track(format!("{e:?}")))
}

/// How far from `x` an influence line is worth evaluating (beyond, |value|
/// stays below 1e-6 of its peak).
fn reach(line: &InfluenceLine, x: f64) -> f64 {
    let peak = line.values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    line.values
        .iter()
        .enumerate()
        .filter(|(_, v)| v.abs() > 1e-6 * peak)
        .map(|(i, _)| (line.x0_m + i as f64 * line.dx_m - x).abs())
        .fold(0.0, f64::max)
        + line.dx_m
}

/// Convolves an influence line with a raised-cosine load spread of half-width `a`.
fn spread(line: &InfluenceLine, a: f64) -> InfluenceLine {
    let n = (a / line.dx_m).ceil() as i64;
    let weights: Vec<f64> = (-n..=n)
        .map(|k| {
            let u = k as f64 * line.dx_m / a;
            if u.abs() < 1.0 {
                1.0 + (std::f64::consts::PI * u).cos()
            } else {
                0.0
            }
        })
        .collect();
    let total: f64 = weights.iter().sum();
    let len = line.values.len() as i64;
    let values = (0..len)
        .map(|i| {
            weights
                .iter()
                .enumerate()
                .map(|(j, w)| {
                    let k = i + j as i64 - n;
                    if (0..len).contains(&k) {
                        w * line.values[k as usize]
                    } else {
                        0.0
                    }
                })
                .sum::<f64>()
                / total
        })
        .collect();
    InfluenceLine {
        x0_m: line.x0_m,
        dx_m: line.dx_m,
        values,
    }
}

/// Influence lines of the site's channels (computed once per site).
#[derive(Debug, Clone)]
pub struct SiteModel {
    /// Per site channel: (crib influence for bridges, deflection for accelerometers).
    lines: HashMap<usize, InfluenceLine>,
    /// µV/V per N of shear difference for the vertical bridges at GF 2.
    vertical_uvv_per_n: f64,
}

impl SiteModel {
    pub fn build(site: &SiteConfig) -> Result<SiteModel, GenerateError> {
        let rail =
            RailSection::by_name(&site.track.rail_profile).unwrap_or_else(RailSection::uic60e1);
        // With no sleeper between its stations a crib bridge reads exactly the
        // load between them (an ideal box). A real wheel load reaches the
        // neutral axis spread over about one rail height, which rounds the
        // box's edges; the web gauges see it through that spread.
        let spread_half_m = rail.height_m / 2.0;
        let bay = site.track.sleeper_spacing_m;
        let vertical = track_model(site, false)?;
        let lateral = track_model(site, true)?;
        let mut lines = HashMap::new();
        for c in &site.channels {
            let Some(x) = c.position_m else { continue };
            let l = c.crib_length_m.unwrap_or(0.3);
            let line = match c.kind {
                // Beyond one bay from the crib the shear difference vanishes
                // (below 1e-12 of the load), so the table stops there.
                ChannelKind::VerticalBridge => vertical.crib_shear_influence(
                    x - l / 2.0,
                    x + l / 2.0,
                    x - l / 2.0 - bay,
                    x + l / 2.0 + bay,
                    0.002,
                ),
                ChannelKind::LateralBridge => lateral.crib_shear_influence(
                    x - l / 2.0,
                    x + l / 2.0,
                    x - l / 2.0 - bay,
                    x + l / 2.0 + bay,
                    0.002,
                ),
                ChannelKind::RailAccelerometer => {
                    vertical.deflection_influence(x, x - 4.0, x + 4.0, 0.005)
                }
                _ => continue,
            };
            let line = match c.kind {
                ChannelKind::VerticalBridge | ChannelKind::LateralBridge => {
                    spread(&line, spread_half_m)
                }
                _ => line,
            };
            lines.insert(c.index.as_usize(), line);
        }
        Ok(SiteModel {
            lines,
            vertical_uvv_per_n: crate::track::crib_bridge_uvv(1.0, 0.0, &rail, 2.0),
        })
    }

    /// The influence line of a channel.
    pub fn influence(&self, channel: usize) -> Option<&InfluenceLine> {
        self.lines.get(&channel)
    }
}

// ---------------------------------------------------------------------------
// Generation
// ---------------------------------------------------------------------------

/// Generates the scenario on the site into `sink`.
pub fn generate_into(
    site: &SiteConfig,
    wire: &WireFormat,
    model: &SiteModel,
    scenario: &Scenario,
    scenario_name: &str,
    sink: &mut dyn FrameSink,
) -> Result<Truth, GenerateError> {
    for load in wire.bus_loads(site) {
        if load.load_fraction > load.max_load_fraction {
            return Err(GenerateError::BusOverload {
                bus: load.name,
                needed: load.load_fraction * 100.0,
                limit: load.max_load_fraction * 100.0,
            });
        }
    }
    let consist = scenario.consist(scenario_name)?;
    let direction = if scenario.direction == "decreasing" {
        TravelDirection::Decreasing
    } else {
        TravelDirection::Increasing
    };
    let dir = direction.sign();
    let v0 = kmh_to_mps(scenario.speed_kmh);
    let stations: Vec<f64> = site.stations.iter().map(|s| s.position_m).collect();
    if stations.is_empty() {
        return Err(GenerateError::NoStations);
    }
    let (site_min, site_max) = site
        .instrument_extent_m()
        .map_or((f64::INFINITY, f64::NEG_INFINITY), |(a, b)| {
            (a - 1.0, b + 1.0)
        });
    let site_centre = 0.5 * (stations[0] + stations[stations.len() - 1]);
    let mut rng = StdRng::seed_from_u64(scenario.seed);

    // Instruments.
    let s = &scenario.sensors;
    for id in s
        .dead_channels
        .iter()
        .chain(s.stuck_channels.iter().map(|c| &c.id))
    {
        if !site.channels.iter().any(|c| &c.id == id) {
            return Err(GenerateError::UnknownChannel(id.clone()));
        }
    }
    let gf_scale = s.gauge_factor / 2.0;
    let mut channels: HashMap<usize, ChannelSim> = HashMap::new();
    // Axle counters by slot: position, and the count before the next run
    // (an evaluator that has counted for years, close to its wrap).
    let mut counter_x: Vec<f64> = Vec::new();
    let mut counter_value: Vec<i64> = Vec::new();
    for c in &site.channels {
        let x = c.position_m.unwrap_or(0.0);
        if c.kind == ChannelKind::AxleCounter {
            // A digital count: no gain, noise or mains pickup (and no draw
            // from the noise generator, whose sequence the other
            // instruments keep).
            let model = ChannelModel::Counter {
                slot: counter_x.len(),
            };
            channels.insert(c.index.as_usize(), ChannelSim::new(c, s, model));
            counter_x.push(x);
            counter_value.push(COUNTER_START);
            continue;
        }
        let gain = 1.0 + s.gain_error_percent / 100.0 * rng.sample::<f64, _>(StandardNormal);
        let phase = rng.random::<f64>() * std::f64::consts::TAU;
        let model_ch = match c.kind {
            ChannelKind::VerticalBridge | ChannelKind::LateralBridge => {
                let vertical = c.kind == ChannelKind::VerticalBridge;
                let Some(il) = model.influence(c.index.as_usize()) else {
                    continue;
                };
                let uvv_per_n = if vertical {
                    model.vertical_uvv_per_n * gf_scale
                } else {
                    LATERAL_SENSITIVITY_UVV_PER_KN / 1000.0 * gf_scale
                };
                ChannelModel::Bridge {
                    vertical,
                    il: il.clone(),
                    reach_m: reach(il, x),
                    uvv_per_n,
                    gain,
                    crosstalk: if vertical {
                        s.crosstalk_l_to_v
                    } else {
                        s.crosstalk_v_to_l
                    },
                    zero_uvv: s.bridge_zero_kn * 1e3 * uvv_per_n,
                    mains_phase: phase,
                }
            }
            ChannelKind::RailAccelerometer => {
                let Some(il) = model.influence(c.index.as_usize()) else {
                    continue;
                };
                ChannelModel::Accelerometer {
                    deflection: il.clone(),
                    reach_m: reach(il, x).min(3.9),
                }
            }
            ChannelKind::AxleboxScanner => ChannelModel::Scanner,
            ChannelKind::AmbientTemperature => ChannelModel::Ambient,
            ChannelKind::AxleCounter | ChannelKind::Beacon => continue,
        };
        channels.insert(c.index.as_usize(), ChannelSim::new(c, s, model_ch));
    }
    // The bridges see forces through their amplifiers' anti-aliasing filters,
    // a quarter of the sample rate (500 Hz at the reference site's 2 kHz).
    let bandwidth_hz = 0.25
        * site
            .channels_of(ChannelKind::VerticalBridge)
            .map(|c| c.sample_rate_hz)
            .fold(f64::INFINITY, f64::min);

    // Frame timing state, shared across runs so counters keep counting.
    let mut emitter = Emitter::new(wire, site, scenario, &mut rng);
    let mut trains = Vec::new();
    let mut t_run = scenario.start_unix_s;
    let entry = if dir > 0.0 { site_min } else { site_max };
    for run in 0..scenario.runs {
        // The bus keeps talking between runs: the gap is extra quiet lead-in.
        let lead_in = scenario.lead_in_s + if run > 0 { scenario.run_gap_s } else { 0.0 };
        let x0 = entry - dir * v0 * lead_in;
        let motion = Motion::integrate(t_run, v0, &scenario.phases, scenario.max_duration_s);
        let (axles, vehicles) = build_axles(
            &consist,
            site,
            direction,
            v0,
            scenario.curve.as_ref(),
            run,
            bandwidth_hz,
        )?;
        let train_len = axles.last().map(|a| a.offset_m).unwrap_or(0.0);
        let n_axles = axles.len();
        // The run ends lead_out after every axle has left the site for good.
        let outside = |s: f64| {
            let head = x0 + dir * s;
            let tail = x0 + dir * (s - train_len);
            let (lo, hi) = (head.min(tail), head.max(tail));
            hi < site_min || lo > site_max
        };
        let left_at = motion
            .settled_after(|s| {
                outside(s) && {
                    let head = x0 + dir * s;
                    (head - x0).abs() > 1.0
                }
            })
            .ok_or(GenerateError::NeverLeaves(scenario.max_duration_s))?;
        let t_end = (left_at + scenario.lead_out_s).min(motion.end_s());
        let world = World {
            adc: Adc {
                volts_per_uvv: 1e-6 * s.excitation_v * s.amplifier_gain,
                step_v: 2.0 * s.adc_range_v / 2f64.powi(s.adc_bits.clamp(8, 32) as i32),
                range_v: s.adc_range_v,
            },
            axles,
            motion: &motion,
            dir,
            x0,
            noise_kn: s.bridge_noise_kn,
            acc_noise: s.accelerometer_noise_mps2,
            ambient_c: s.ambient_c,
            mains_uvv: s.mains_uvv,
            drift_uvv_per_k: s.zero_drift_uvv_per_k,
            temp_ramp_k: s.temperature_ramp_k,
            t_start: t_run,
            t_span: (t_end - t_run).max(1.0),
            track_mass_kg: ContactParams::default().track_mass_kg,
            counter_base: counter_value
                .iter()
                .map(|&c| if dir > 0.0 { c } else { c - n_axles as i64 })
                .collect(),
        };
        // Beacon telegrams, before the train reaches the site.
        let world_axle_count = world.axles.len();
        let mut beacon = Vec::new();
        if let (Some(b), Some(spec)) = (&scenario.beacon, &wire.beacon) {
            let t0 = (t_run + lead_in - b.lead_s).max(t_run + 0.05);
            for k in 0..b.repeats {
                let mut data = vec![0u8; spec.len];
                spec.seq
                    .insert_raw(&mut data, ((k + run * b.repeats) % 256) as i64);
                spec.operator.insert_raw(&mut data, b.operator as i64);
                spec.train_number
                    .insert_raw(&mut data, b.train_number as i64);
                let suffix = b.suffix.bytes().next().unwrap_or(0);
                spec.suffix.insert_raw(&mut data, suffix as i64);
                spec.operation_number
                    .insert_raw(&mut data, b.operation_number as i64);
                beacon.push((t0 + 0.1 * k as f64, data, false));
                if b.consist
                    && let Some(cs) = &wire.consist
                {
                    let mut data = vec![0u8; cs.len];
                    let axles = b.consist_axles.unwrap_or(world_axle_count as u16);
                    let vehicles = b.consist_vehicles.unwrap_or(consist.len() as u8);
                    cs.axle_count.insert_raw(&mut data, axles as i64);
                    cs.vehicle_count.insert_raw(&mut data, vehicles as i64);
                    beacon.push((t0 + 0.1 * k as f64 + 0.001, data, true));
                }
            }
        }
        let first_axle_s = station_crossings(
            &world,
            &world.axles[0],
            stations[if dir > 0.0 { 0 } else { stations.len() - 1 }],
        )
        .first()
        .copied()
        .unwrap_or(t_run);
        emitter.run(
            &world,
            &channels,
            site_centre,
            t_run,
            t_end,
            first_axle_s,
            &beacon,
            sink,
            &mut rng,
        )?;
        let s_end = motion.distance(t_end);
        for (slot, value) in counter_value.iter_mut().enumerate() {
            *value = world.counter_base[slot] + world.axles_above(counter_x[slot], s_end) as i64;
        }
        trains.push(train_truth(
            &world,
            &vehicles,
            scenario,
            site,
            model,
            &stations,
            site_centre,
            direction,
            run,
            t_run,
            t_end,
            first_axle_s,
        ));
        t_run = t_end;
    }
    sink.flush()?;
    Ok(Truth {
        scenario: scenario_name.to_string(),
        purpose: scenario.purpose.clone(),
        site_id: site.site.id.clone(),
        start_s: scenario.start_unix_s,
        end_s: trains
            .last()
            .map(|t| t.end_s)
            .unwrap_or(scenario.start_unix_s),
        trains,
        frames: emitter.frames,
        dropped_frames: emitter.dropped,
        burst_lost_frames: emitter.burst_lost,
        reordered_frames: emitter.reordered,
        garbage_lines: emitter.garbage_written,
        unknown_id_frames: emitter.unknown_written,
        dead_channels: s.dead_channels.clone(),
        stuck_channels: s.stuck_channels.iter().map(|c| c.id.clone()).collect(),
        bus_load_percent: wire
            .bus_loads(site)
            .into_iter()
            .map(|l| (l.name, l.load_fraction * 100.0))
            .collect(),
    })
}

/// Generates the scenario as a `candump -L` log.
pub fn generate(
    site: &SiteConfig,
    wire: &WireFormat,
    scenario: &Scenario,
    scenario_name: &str,
    log: &mut dyn Write,
) -> Result<Truth, GenerateError> {
    let model = SiteModel::build(site)?;
    let mut sink = LogSink { out: log };
    generate_into(site, wire, &model, scenario, scenario_name, &mut sink)
}

/// The range of travelled distance in which axle `a` can be over a crib.
fn crib_span(w: &World, a: &SimAxle, cribs: &[(f64, f64)], lo: f64, hi: f64) -> (f64, f64) {
    let xs = cribs.iter().flat_map(|(x, l)| [x - l, x + l]);
    let (mut s_min, mut s_max) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in xs {
        let s = a.offset_m + w.dir * (x - w.x0);
        s_min = s_min.min(s);
        s_max = s_max.max(s);
    }
    (s_min.max(lo), s_max.min(hi))
}

fn station_crossings(w: &World, a: &SimAxle, x: f64) -> Vec<f64> {
    // x = x0 + dir (s − off)  ⇒  s = off + dir (x − x0)
    w.motion.crossings(a.offset_m + w.dir * (x - w.x0))
}

#[allow(clippy::too_many_arguments)]
fn train_truth(
    w: &World,
    vehicles: &[VehicleLayout],
    scenario: &Scenario,
    site: &SiteConfig,
    model: &SiteModel,
    stations: &[f64],
    site_centre: f64,
    direction: TravelDirection,
    run: u32,
    t_start: f64,
    t_end: f64,
    first_axle_s: f64,
) -> TrainTruth {
    let (lo, hi) = w.motion.range();
    let reverses = lo < -1e-6 || (w.motion.distance(w.motion.end_s()) < hi - 1e-3);
    let stops = (0..((t_end - t_start) * 100.0) as usize)
        .map(|k| t_start + k as f64 * 0.01)
        .any(|t| w.motion.speed(t).abs() < 0.01);
    let cribs: Vec<(f64, f64)> = site
        .channels_of(ChannelKind::VerticalBridge)
        .filter_map(|c| Some((c.position_m?, c.crib_length_m?)))
        .collect();
    // The vertical bridges' influence lines by rail: what a wheel's force
    // contributes to each reading.
    let lines: Vec<(Rail, &InfluenceLine)> = site
        .channels_of(ChannelKind::VerticalBridge)
        .filter_map(|c| Some((c.rail?, model.influence(c.index.as_usize())?)))
        .collect();
    let mut axles = Vec::new();
    let mut prev: Option<f64> = None;
    for (i, a) in w.axles.iter().enumerate() {
        let station_times: Vec<Vec<f64>> = stations
            .iter()
            .map(|&x| station_crossings(w, a, x))
            .collect();
        let first_time = station_times
            .iter()
            .flatten()
            .copied()
            .fold(f64::INFINITY, f64::min);
        let speed_kmh = if first_time.is_finite() {
            w.motion.speed(first_time).abs() * 3.6
        } else {
            0.0
        };
        let wheel = |k: usize| -> TruthWheel {
            let wh = &a.wheels[k];
            let circumference = std::f64::consts::PI * a.diameter_m;
            // Coverage: rolling distance spent over the crib windows (where
            // the bridge reads more than half of the wheel's force).
            let mut covered = vec![false; 360];
            let (s_lo, s_hi) = crib_span(w, a, &cribs, lo, hi);
            let mut s = s_lo;
            while s <= s_hi {
                let x = w.axle_x(a, s);
                if cribs.iter().any(|(cx, l)| (x - cx).abs() < l / 2.0) {
                    let slot =
                        ((s.rem_euclid(circumference)) / circumference * 360.0) as usize % 360;
                    covered[slot] = true;
                }
                s += circumference / 720.0;
            }
            let coverage = covered.iter().filter(|c| **c).count() as f64 / 360.0;
            let flat = wh.flat.as_ref().map(|(len, shape, depth)| {
                let p = wh.impact.as_ref();
                let peak = p
                    .map(|p| p.delta_n.iter().copied().fold(f64::NEG_INFINITY, f64::max))
                    .unwrap_or(0.0);
                let mut in_view: Option<f64> = None;
                let mut impacts = 0u32;
                let mut near_acc = 0u32;
                let accs: Vec<f64> = site
                    .channels_of(ChannelKind::RailAccelerometer)
                    .filter(|c| c.rail == Some(wh.rail))
                    .filter_map(|c| c.position_m)
                    .collect();
                if let Some(p) = p {
                    let mut s = s_lo;
                    let mut last_hit = f64::NEG_INFINITY;
                    let mut last_acc_hit = f64::NEG_INFINITY;
                    while s <= s_hi {
                        let x = w.axle_x(a, s);
                        if accs.iter().any(|xa| (x - xa).abs() < 0.9) {
                            let f = p.at(s + p.flat_at);
                            if f > 0.5 * peak && peak > 0.0 {
                                if s - last_acc_hit > 0.5 {
                                    near_acc += 1;
                                }
                                last_acc_hit = s;
                            }
                        }
                        let k = lines
                            .iter()
                            .filter(|(r, _)| *r == wh.rail)
                            .map(|(_, il)| il.at(x))
                            .fold(0.0, f64::max);
                        if k > 0.5 {
                            let f = p.at(s + p.flat_at);
                            if f > 0.5 * peak && peak > 0.0 {
                                if s - last_hit > 0.5 {
                                    impacts += 1;
                                }
                                last_hit = s;
                            }
                        }
                        if k > 0.01 {
                            // This wheel's part of the bridge reading.
                            let f = k * (wh.vertical_n + p.at(s + p.flat_at));
                            in_view = Some(in_view.map_or(f, |v: f64| v.max(f)));
                        }
                        s += 0.002;
                    }
                }
                TruthFlat {
                    length_mm: *len,
                    shape: shape.clone(),
                    depth_mm: *depth,
                    peak_kn: (wh.vertical_n + peak) / 1e3,
                    peak_in_view_kn: in_view.filter(|_| impacts > 0).map(|f| f / 1e3),
                    impacts_in_view: impacts,
                    impacts_near_accelerometer: near_acc,
                    heard_by_accelerometer: near_acc > 0,
                }
            });
            // Per lateral crib, the median of the force over the central half
            // of its window (what an ideal flat-top reading is), then the
            // mean over the cribs.
            let seen: Vec<f64> = site
                .channels_of(ChannelKind::LateralBridge)
                .filter(|c| c.rail == Some(wh.rail))
                .filter_map(|c| c.position_m.map(|x| (x, c.crib_length_m.unwrap_or(0.3))))
                .map(|(x, l)| {
                    let mut q: Vec<f64> = (-50..=50)
                        .map(|k| {
                            let xs = x + l / 4.0 * k as f64 / 50.0;
                            let s = a.offset_m + w.dir * (xs - w.x0);
                            w.lateral_force(wh, a, s, site_centre)
                        })
                        .collect();
                    q.sort_by(|p, r| p.total_cmp(r));
                    q[q.len() / 2]
                })
                .collect();
            // The ratio over the flat tops of the lateral cribs, and the
            // spike's time above the base limit.
            let mut qp_peak_seen = f64::NAN;
            for c in site
                .channels_of(ChannelKind::LateralBridge)
                .filter(|c| c.rail == Some(wh.rail))
            {
                let (Some(x), l) = (c.position_m, c.crib_length_m.unwrap_or(0.3)) else {
                    continue;
                };
                for k in -50..=50 {
                    let xs = x + l / 4.0 * k as f64 / 50.0;
                    let s = a.offset_m + w.dir * (xs - w.x0);
                    let qp = w.lateral_force(wh, a, s, site_centre) / wh.vertical_n;
                    qp_peak_seen = if qp_peak_seen.is_nan() {
                        qp
                    } else {
                        qp_peak_seen.max(qp)
                    };
                }
            }
            let limit_n = site.thresholds.derailment_coefficient[1] * wh.vertical_n;
            let qp_event_s = if wh.lateral_n > limit_n {
                f64::INFINITY
            } else {
                match wh.spike {
                    Some((peak, dur, _)) if peak > limit_n - wh.lateral_n => {
                        dur * (1.0 - (limit_n - wh.lateral_n) / peak)
                    }
                    _ => 0.0,
                }
            };
            let lateral_seen = if seen.is_empty() {
                wh.lateral_n
            } else {
                seen.iter().sum::<f64>() / seen.len() as f64
            };
            TruthWheel {
                rail: wh.rail,
                side: wh.side,
                vertical_kn: wh.vertical_n / 1e3,
                lateral_kn: wh.lateral_n / 1e3,
                lateral_seen_kn: lateral_seen / 1e3,
                derailment_coefficient: wh.lateral_n / wh.vertical_n,
                qp_peak_seen,
                qp_event_s,
                wheel_diameter_m: a.diameter_m,
                flat,
                box_above_ambient_k: wh.box_k,
                hot_wheel_above_ambient_k: wh.hot_wheel_k,
                coverage,
            }
        };
        axles.push(TruthAxle {
            index: i as u32 + 1,
            vehicle: a.vehicle,
            bogie: a.bogie,
            offset_from_front_m: a.offset_m,
            spacing_m: prev.map(|p| a.offset_m - p).unwrap_or(0.0),
            speed_kmh,
            station_times_s: station_times,
            wheels: [wheel(0), wheel(1)],
        });
        prev = Some(a.offset_m);
    }
    let total: f64 = w
        .axles
        .iter()
        .map(|a| (a.wheels[0].vertical_n + a.wheels[1].vertical_n) / 1e3)
        .sum();
    let truth_vehicles = vehicles
        .iter()
        .map(|(idx, label, first, n, len)| {
            let mine: Vec<&SimAxle> = w.axles.iter().filter(|a| a.vehicle == *idx).collect();
            let left: f64 = mine
                .iter()
                .flat_map(|a| a.wheels.iter())
                .filter(|w| w.side == Side::Left)
                .map(|w| w.vertical_n / 1e3)
                .sum();
            let right: f64 = mine
                .iter()
                .flat_map(|a| a.wheels.iter())
                .filter(|w| w.side == Side::Right)
                .map(|w| w.vertical_n / 1e3)
                .sum();
            TruthVehicle {
                index: *idx,
                label: label.clone(),
                first_axle: *first,
                axle_count: *n,
                length_m: *len,
                load_kn: left + right,
                mass_t: kn_to_tonnes(left + right),
                imbalance_percent: 100.0 * (left - right).abs() / (left + right),
            }
        })
        .collect();
    let train = match &scenario.beacon {
        Some(b) => TruthTrain {
            identified: true,
            operator: Some(b.operator),
            train_number: Some(format!("{}{}", b.train_number, b.suffix)),
            operation_number: Some(b.operation_number),
        },
        None => TruthTrain {
            identified: false,
            operator: None,
            train_number: None,
            operation_number: None,
        },
    };
    let last_axle_s = axles
        .last()
        .and_then(|a| a.station_times_s.iter().flatten().copied().reduce(f64::min))
        .unwrap_or(first_axle_s);
    let mut standing_in_crib = Vec::new();
    if stops {
        let mut t = t_start;
        while t < t_end {
            if w.motion.speed(t).abs() < 0.01 {
                let sd = w.motion.distance(t);
                for (i, a) in w.axles.iter().enumerate() {
                    let x = w.axle_x(a, sd);
                    let idx = i as u32 + 1;
                    if cribs.iter().any(|(cx, l)| (x - cx).abs() < l / 2.0)
                        && !standing_in_crib.contains(&idx)
                    {
                        standing_in_crib.push(idx);
                    }
                }
            }
            t += 0.1;
        }
    }
    TrainTruth {
        run: run + 1,
        standing_in_crib,
        direction,
        speed_kmh: scenario.speed_kmh,
        start_s: t_start,
        end_s: t_end,
        first_axle_s,
        last_axle_s,
        axle_count: axles.len() as u32,
        stops,
        reverses,
        train,
        total_load_kn: total,
        mass_t: kn_to_tonnes(total),
        vehicles: truth_vehicles,
        axles,
    }
}

/// Writes frames with the link's faults.
struct Emitter<'a> {
    wire: &'a WireFormat,
    site: &'a SiteConfig,
    scenario: &'a Scenario,
    seq: Vec<u64>,
    frames: u64,
    dropped: u64,
    burst_lost: u64,
    reordered: u64,
    garbage_written: u32,
    unknown_written: u32,
    garbage_every: u64,
    unknown_every: u64,
    last_t: Vec<i64>,
}

impl<'a> Emitter<'a> {
    fn new(
        wire: &'a WireFormat,
        site: &'a SiteConfig,
        scenario: &'a Scenario,
        _rng: &mut StdRng,
    ) -> Self {
        let rate: f64 = wire.groups.iter().map(|g| g.sample_rate_hz).sum();
        let est = rate * (scenario.lead_in_s + scenario.lead_out_s + 20.0) * scenario.runs as f64;
        let every = |n: u32| {
            if n > 0 {
                (est / n as f64).max(1.0) as u64
            } else {
                u64::MAX
            }
        };
        Emitter {
            wire,
            site,
            scenario,
            seq: vec![0; wire.groups.len()],
            frames: 0,
            dropped: 0,
            burst_lost: 0,
            reordered: 0,
            garbage_written: 0,
            unknown_written: 0,
            garbage_every: every(scenario.faults.garbage_lines),
            unknown_every: every(scenario.faults.unknown_id_frames),
            last_t: vec![i64::MIN; site.buses.len()],
        }
    }

    fn in_burst(&self, bus: usize, t: f64, first_axle_s: f64) -> bool {
        self.scenario.faults.bursts.iter().any(|b| {
            let from = first_axle_s + b.at_s;
            let on_bus = b.bus.as_ref().is_none_or(|name| {
                self.site.buses[bus].name == *name || self.site.buses[bus].interface == *name
            });
            on_bus && t >= from && t < from + b.duration_ms / 1000.0
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn run(
        &mut self,
        world: &World,
        channels: &HashMap<usize, ChannelSim>,
        site_centre: f64,
        t_start: f64,
        t_end: f64,
        first_axle_s: f64,
        beacon: &[(f64, Vec<u8>, bool)],
        sink: &mut dyn FrameSink,
        rng: &mut StdRng,
    ) -> Result<(), GenerateError> {
        let wire = self.wire;
        let faults = &self.scenario.faults;
        let mut next_k: Vec<u64> = vec![0; wire.groups.len()];
        let phase: Vec<f64> = (0..wire.groups.len()).map(|i| i as f64 * 37e-6).collect();
        let mut beacon_idx = 0;
        let mut held: Option<(FrameRecord, String)> = None;
        let mut data = [0u8; 64];
        loop {
            let mut best: Option<(usize, f64)> = None;
            for (gi, g) in wire.groups.iter().enumerate() {
                let t = t_start + phase[gi] + next_k[gi] as f64 / g.sample_rate_hz;
                if best.is_none_or(|(_, bt)| t < bt) {
                    best = Some((gi, t));
                }
            }
            let Some((gi, t)) = best else { break };
            if t >= t_end {
                break;
            }
            while beacon_idx < beacon.len() && beacon[beacon_idx].0 <= t {
                let (bt, d, is_consist) = &beacon[beacon_idx];
                let target = if *is_consist {
                    wire.consist.as_ref().map(|c| (c.bus, c.id))
                } else {
                    wire.beacon.as_ref().map(|b| (b.bus, b.id))
                };
                if let Some((bus, id)) = target
                    && !self.in_burst(bus, *bt, first_axle_s)
                    && let Some(f) = FrameRecord::new(secs_to_ns(*bt), bus, id, d)
                {
                    sink.frame(&f, &self.site.buses[bus].interface)?;
                    self.frames += 1;
                }
                beacon_idx += 1;
            }
            let g = &wire.groups[gi];
            next_k[gi] += 1;
            let seq = self.seq[gi];
            self.seq[gi] += 1;
            let buf = &mut data[..g.len];
            buf.fill(0);
            g.seq.insert_raw(buf, (seq % g.seq_modulus()) as i64);
            for col in &g.columns {
                let Some(ch) = channels.get(&col.channel.as_usize()) else {
                    continue;
                };
                let v = world.sample(ch, t, site_centre, rng);
                col.signal.encode(buf, v);
            }
            if self.in_burst(g.bus, t, first_axle_s) {
                self.burst_lost += 1;
                continue;
            }
            if faults.drop_fraction > 0.0 && rng.random::<f64>() < faults.drop_fraction {
                self.dropped += 1;
                continue;
            }
            let jitter = if faults.timestamp_jitter_us > 0.0 {
                rng.random::<f64>() * faults.timestamp_jitter_us * 1e-6
            } else {
                0.0
            };
            let mut t_ns = secs_to_ns(t + jitter);
            t_ns = t_ns.max(self.last_t[g.bus].saturating_add(1000));
            self.last_t[g.bus] = t_ns;
            let iface = self.site.buses[g.bus].interface.clone();
            let Some(f) = FrameRecord::new(t_ns, g.bus, g.id, buf) else {
                continue;
            };
            if faults.reorder_fraction > 0.0
                && held.is_none()
                && rng.random::<f64>() < faults.reorder_fraction
            {
                held = Some((f, iface));
                self.reordered += 1;
                continue;
            }
            sink.frame(&f, &iface)?;
            self.frames += 1;
            if let Some((h, hi)) = held.take() {
                // The held frame arrives after its successor, keeping the
                // receive timestamps in order.
                let mut h = h;
                h.t_ns = f.t_ns + 1000;
                self.last_t[h.bus] = h.t_ns;
                sink.frame(&h, &hi)?;
                self.frames += 1;
            }
            if self.frames % self.garbage_every == self.garbage_every / 2
                && self.garbage_written < faults.garbage_lines
            {
                sink.garbage(&format!(
                    "garbage ### line {} not a frame",
                    self.garbage_written
                ))?;
                self.garbage_written += 1;
            }
            if self.frames % self.unknown_every == self.unknown_every / 3
                && self.unknown_written < faults.unknown_id_frames
                && let Some(id) = CanId::standard(0x7E0)
                && let Some(u) = FrameRecord::new(t_ns + 500, g.bus, id, &[0xDE, 0xAD])
            {
                self.last_t[g.bus] = t_ns + 500;
                sink.frame(&u, &iface)?;
                self.unknown_written += 1;
            }
        }
        if let Some((h, hi)) = held.take() {
            sink.frame(&h, &hi)?;
            self.frames += 1;
        }
        Ok(())
    }
}

fn secs_to_ns(t: f64) -> i64 {
    (t * 1e9).round() as i64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sensitivity_matches_domain_figure() {
        // 27.8 µV/V per 10 kN for 60E1 at gauge factor 2, within 5 %.
        let s = shear_sensitivity_uvv_per_kn("60E1") * 10.0;
        assert!((s - 27.8).abs() / 27.8 < 0.05, "{s}");
    }
}
