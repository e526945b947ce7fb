//! Scenario files: a train, how it runs over the site, what is wrong with it,
//! and what goes wrong with the instruments and the bus.
//!
//! A scenario names its vehicles inline (`[[vehicle]]`) or from a fleet file
//! of vehicle types (`fleet = "fleet.toml"` and `type = "..."`). Every field
//! has a unit in its name.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// A scenario as written in `scenarios/*.toml`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// One line: what the scenario is for.
    pub purpose: String,
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Wall-clock time at which the log starts, seconds since the UNIX epoch.
    #[serde(default = "default_start")]
    pub start_unix_s: f64,
    /// Speed when the train approaches the site.
    pub speed_kmh: f64,
    /// `"increasing"` or `"decreasing"` track position.
    #[serde(default = "default_direction")]
    pub direction: String,
    /// Quiet time before the first axle reaches the site.
    #[serde(default = "default_lead")]
    pub lead_in_s: f64,
    /// Quiet time after the last axle has left the site.
    #[serde(default = "default_lead")]
    pub lead_out_s: f64,
    /// Speed changes after the start of the log, in order; after the last
    /// one the train keeps its speed. A speed that goes through zero reverses
    /// the train.
    #[serde(default, rename = "phase")]
    pub phases: Vec<Phase>,
    /// Longest the scenario may run (a train that stops for good).
    #[serde(default = "default_max_duration")]
    pub max_duration_s: f64,
    /// Successive passes of the same train (e.g. over three detectors), with
    /// per-run values where a field takes a list.
    #[serde(default = "default_runs")]
    pub runs: u32,
    /// Extra quiet time before the next run (frames keep flowing; it adds to
    /// that run's lead-in).
    #[serde(default = "default_run_gap")]
    pub run_gap_s: f64,
    #[serde(default)]
    pub curve: Option<Curve>,
    #[serde(default)]
    pub sensors: Sensors,
    #[serde(default)]
    pub beacon: Option<Beacon>,
    #[serde(default)]
    pub faults: Faults,
    /// Fleet file of vehicle types, relative to the scenario file.
    #[serde(default)]
    pub fleet: Option<String>,
    #[serde(rename = "vehicle")]
    pub vehicles: Vec<VehicleSpec>,
}

fn default_seed() -> u64 {
    1
}
fn default_start() -> f64 {
    1_767_225_600.0 // 2026-01-01T00:00:00Z
}
fn default_direction() -> String {
    "increasing".into()
}
fn default_lead() -> f64 {
    4.0
}
fn default_max_duration() -> f64 {
    600.0
}
fn default_runs() -> u32 {
    1
}
fn default_run_gap() -> f64 {
    10.0
}

/// A change of speed: constant acceleration for a while.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Phase {
    /// When the phase starts, seconds after the log starts.
    pub at_s: f64,
    pub duration_s: f64,
    /// Along the initial direction of travel; negative brakes (and, past a
    /// stop, reverses).
    pub accel_mps2: f64,
}

/// Quasi-static curving.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Curve {
    pub radius_m: f64,
    pub cant_mm: f64,
    /// The outer rail of the curve, `"A"` or `"B"`.
    pub outer_rail: String,
    /// Friction coefficient at the flange-climbing (leading outer) contact.
    #[serde(default = "default_friction")]
    pub friction: f64,
    /// Height of the vehicles' centre of gravity above the rail, for load transfer.
    #[serde(default = "default_cg")]
    pub cg_height_m: f64,
}

fn default_friction() -> f64 {
    0.3
}
fn default_cg() -> f64 {
    1.5
}

/// A short lateral spike on one wheel (a flange hit, a switch).
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LateralSpike {
    pub axle: u32,
    pub side: String,
    pub peak_kn: f64,
    pub duration_ms: f64,
    /// Track position of the spike's centre, m (default: the site's centre).
    #[serde(default)]
    pub at_m: Option<f64>,
}

/// Instrument imperfections.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Sensors {
    /// White noise on the vertical and lateral bridges, kN-equivalent RMS.
    #[serde(default = "default_noise")]
    pub bridge_noise_kn: f64,
    /// Zero offset of every bridge at the start, kN-equivalent.
    #[serde(default)]
    pub bridge_zero_kn: f64,
    /// Gauge factor of the strain gauges.
    #[serde(default = "default_gf")]
    pub gauge_factor: f64,
    /// Bridge excitation, V.
    #[serde(default = "default_excitation")]
    pub excitation_v: f64,
    /// Bridge amplifier gain (V/V).
    #[serde(default = "default_amp_gain")]
    pub amplifier_gain: f64,
    /// Converter resolution and input range (±V) behind the amplifier.
    #[serde(default = "default_adc_bits")]
    pub adc_bits: u32,
    #[serde(default = "default_adc_range")]
    pub adc_range_v: f64,
    /// Spread (1σ) of each bridge's gain error, percent; the site's
    /// calibration does not know it.
    #[serde(default)]
    pub gain_error_percent: f64,
    /// Zero drift of the bridges with temperature, µV/V per K.
    #[serde(default)]
    pub zero_drift_uvv_per_k: f64,
    /// Rail temperature change over the scenario, K (drives the zero drift).
    #[serde(default)]
    pub temperature_ramp_k: f64,
    /// 50 Hz mains pickup on the bridges, µV/V amplitude.
    #[serde(default)]
    pub mains_uvv: f64,
    /// Fraction of the vertical force a lateral bridge reads, and vice versa.
    /// A property of the installation: the defaults are the reference
    /// site's, which its `[crosstalk]` calibration corrects.
    #[serde(default = "default_crosstalk_v_to_l")]
    pub crosstalk_v_to_l: f64,
    #[serde(default = "default_crosstalk_l_to_v")]
    pub crosstalk_l_to_v: f64,
    #[serde(default = "default_acc_noise")]
    pub accelerometer_noise_mps2: f64,
    #[serde(default = "default_ambient")]
    pub ambient_c: f64,
    /// Channels that read nothing (a broken gauge: open bridge at the
    /// converter's negative rail, saturated).
    #[serde(default)]
    pub dead_channels: Vec<String>,
    /// Channels stuck at a constant value (in their DBC unit).
    #[serde(default)]
    pub stuck_channels: Vec<StuckChannel>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StuckChannel {
    pub id: String,
    pub value: f64,
}

fn default_noise() -> f64 {
    0.3
}
fn default_crosstalk_v_to_l() -> f64 {
    0.03
}
fn default_crosstalk_l_to_v() -> f64 {
    0.02
}
fn default_gf() -> f64 {
    2.0
}
fn default_excitation() -> f64 {
    5.0
}
fn default_amp_gain() -> f64 {
    500.0
}
fn default_adc_bits() -> u32 {
    16
}
fn default_adc_range() -> f64 {
    10.0
}
fn default_acc_noise() -> f64 {
    0.5
}
fn default_ambient() -> f64 {
    15.0
}

impl Default for Sensors {
    fn default() -> Self {
        Sensors {
            bridge_noise_kn: default_noise(),
            bridge_zero_kn: 0.0,
            gauge_factor: default_gf(),
            excitation_v: default_excitation(),
            amplifier_gain: default_amp_gain(),
            adc_bits: default_adc_bits(),
            adc_range_v: default_adc_range(),
            gain_error_percent: 0.0,
            zero_drift_uvv_per_k: 0.0,
            temperature_ramp_k: 0.0,
            mains_uvv: 0.0,
            crosstalk_v_to_l: default_crosstalk_v_to_l(),
            crosstalk_l_to_v: default_crosstalk_l_to_v(),
            accelerometer_noise_mps2: default_acc_noise(),
            ambient_c: default_ambient(),
            dead_channels: Vec::new(),
            stuck_channels: Vec::new(),
        }
    }
}

/// The train's beacon telegram.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Beacon {
    pub operator: u8,
    pub train_number: u32,
    /// Suffix letter of the train number ("" for none).
    #[serde(default)]
    pub suffix: String,
    pub operation_number: u16,
    /// How long before the first axle reaches the site the reader first sends.
    #[serde(default = "default_beacon_lead")]
    pub lead_s: f64,
    /// Telegrams sent (at 10 Hz).
    #[serde(default = "default_beacon_repeats")]
    pub repeats: u32,
    /// Send the consist telegram too (the train's true axle and vehicle
    /// counts unless overridden, e.g. to play a wrong tag).
    #[serde(default)]
    pub consist: bool,
    #[serde(default)]
    pub consist_axles: Option<u16>,
    #[serde(default)]
    pub consist_vehicles: Option<u8>,
}

fn default_beacon_lead() -> f64 {
    3.0
}
fn default_beacon_repeats() -> u32 {
    5
}

/// Faults of the CAN link and the log.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Faults {
    /// Lines of garbage interleaved with the frames.
    #[serde(default)]
    pub garbage_lines: u32,
    /// Frames with identifiers the DBC does not know.
    #[serde(default)]
    pub unknown_id_frames: u32,
    /// Fraction of frames dropped at random (bus errors).
    #[serde(default)]
    pub drop_fraction: f64,
    /// Fraction of frames delivered after their successor.
    #[serde(default)]
    pub reorder_fraction: f64,
    /// Receive-timestamp jitter, µs (uniform ±).
    #[serde(default)]
    pub timestamp_jitter_us: f64,
    /// Intervals in which every frame of a bus is lost.
    #[serde(default)]
    pub bursts: Vec<Burst>,
}

/// Every frame of `bus` (or of all buses) lost from `at_s` for `duration_ms`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Burst {
    /// Seconds after the first axle reached the site (negative: before).
    pub at_s: f64,
    pub duration_ms: f64,
    #[serde(default)]
    pub bus: Option<String>,
}

/// A flat on one wheel.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FlatSpec {
    /// Axle within the vehicle, 1-based from its front.
    pub axle: u32,
    /// `"left"` or `"right"` in the direction of travel.
    pub side: String,
    pub length_mm: f64,
    /// `"fresh"` or `"worn"`.
    #[serde(default = "default_flat_shape")]
    pub shape: String,
    /// Where the flat is on the wheel when the log starts.
    #[serde(default)]
    pub angle_deg: f64,
}

fn default_flat_shape() -> String {
    "fresh".into()
}

/// A warm axlebox or wheel.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct HotSpot {
    pub axle: u32,
    pub side: String,
    /// Temperature above ambient, K; one value, or one per run.
    pub above_ambient_k: Vec<f64>,
}

/// One vehicle (type), repeated `count` times.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSpec {
    /// A vehicle type from the fleet file; its fields are the defaults here.
    #[serde(default, rename = "type")]
    pub vehicle_type: Option<String>,
    #[serde(default)]
    pub label: Option<String>,
    #[serde(default)]
    pub count: Option<u32>,
    /// Over the couplers.
    #[serde(default)]
    pub length_m: Option<f64>,
    /// Distance between the bogie pivots.
    #[serde(default)]
    pub bogie_centres_m: Option<f64>,
    /// Axle spacing within a bogie.
    #[serde(default)]
    pub wheelbase_m: Option<f64>,
    /// Axles per bogie (2, or 3 for some locomotives).
    #[serde(default)]
    pub axles_per_bogie: Option<u32>,
    #[serde(default)]
    pub wheel_diameter_m: Option<f64>,
    /// Unsprung mass per wheel (half a wheelset with its axlebox), kg.
    #[serde(default)]
    pub unsprung_kg: Option<f64>,
    /// Static load of every wheel, unless `wheel_loads_kn` is given.
    #[serde(default)]
    pub wheel_load_kn: Option<f64>,
    /// Per axle from the vehicle's front: `[left, right]` wheel loads, kN.
    #[serde(default)]
    pub wheel_loads_kn: Option<Vec<[f64; 2]>>,
    /// Left/right imbalance of every axle, |L−R|/(L+R) in percent, the left
    /// side heavier (negative: the right side); keeps each axle's total.
    #[serde(default)]
    pub imbalance_percent: Option<f64>,
    /// Diagonal (twist) imbalance of every bogie, percent: leading-left and
    /// trailing-right wheels heavier by this share of the bogie load.
    #[serde(default)]
    pub diagonal_imbalance_percent: Option<f64>,
    /// Lateral force on every wheel outside curves, kN.
    #[serde(default)]
    pub lateral_kn: Option<f64>,
    /// Axlebox temperature above ambient of healthy boxes, K.
    #[serde(default)]
    pub box_above_ambient_k: Option<f64>,
    #[serde(default)]
    pub flats: Vec<FlatSpec>,
    #[serde(default)]
    pub hot_boxes: Vec<HotSpot>,
    /// Hot wheels / brake discs (seen outside the axlebox gate).
    #[serde(default)]
    pub hot_wheels: Vec<HotSpot>,
    #[serde(default)]
    pub lateral_spikes: Vec<LateralSpike>,
}

/// A fleet file: vehicle types by name.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Fleet {
    #[serde(rename = "vehicle_type")]
    pub types: Vec<NamedType>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct NamedType {
    pub name: String,
    #[serde(flatten)]
    pub spec: VehicleSpec,
}

/// Why a scenario was refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ScenarioError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Parse {
        path: String,
        source: toml::de::Error,
    },
    #[error("scenario {path}: key `{key}`: {problem}")]
    Invalid {
        path: String,
        key: String,
        problem: String,
    },
}

/// A vehicle with every field resolved.
#[derive(Debug, Clone)]
pub struct ResolvedVehicle {
    pub label: String,
    pub length_m: f64,
    pub bogie_centres_m: f64,
    pub wheelbase_m: f64,
    pub axles_per_bogie: u32,
    pub wheel_diameter_m: f64,
    pub unsprung_kg: f64,
    /// Per axle `[left, right]`, kN.
    pub wheel_loads_kn: Vec<[f64; 2]>,
    pub lateral_kn: f64,
    pub box_above_ambient_k: f64,
    pub flats: Vec<FlatSpec>,
    pub hot_boxes: Vec<HotSpot>,
    pub hot_wheels: Vec<HotSpot>,
    pub lateral_spikes: Vec<LateralSpike>,
}

impl Scenario {
    pub fn from_file(path: &Path) -> Result<Scenario, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.display().to_string(),
            source,
        })?;
        let mut s = Scenario::from_toml_str(&text, &path.display().to_string())?;
        if let Some(f) = &s.fleet {
            let fleet_path = path.parent().unwrap_or(Path::new(".")).join(f);
            let fleet = Fleet::from_file(&fleet_path)?;
            s.apply_fleet(&fleet, &path.display().to_string())?;
        }
        s.check_vehicles(&path.display().to_string())?;
        Ok(s)
    }

    /// Parses and checks a scenario; `origin` names it in errors. Vehicle
    /// types need [`Scenario::apply_fleet`] (done by [`Scenario::from_file`]).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
        let s: Scenario = toml::from_str(text).map_err(|source| ScenarioError::Parse {
            path: origin.to_string(),
            source,
        })?;
        let bad = |key: &str, problem: &str| ScenarioError::Invalid {
            path: origin.to_string(),
            key: key.to_string(),
            problem: problem.to_string(),
        };
        if !(s.speed_kmh > 0.0 && s.speed_kmh <= 400.0) {
            return Err(bad("speed_kmh", "must be within (0, 400]"));
        }
        if s.direction != "increasing" && s.direction != "decreasing" {
            return Err(bad(
                "direction",
                "expected \"increasing\" or \"decreasing\"",
            ));
        }
        if !(s.lead_in_s >= 0.5 && s.lead_out_s >= 0.5) {
            return Err(bad(
                "lead_in_s",
                "lead-in and lead-out must be at least 0.5 s",
            ));
        }
        if s.vehicles.is_empty() {
            return Err(bad("vehicle", "at least one [[vehicle]] is needed"));
        }
        if !(0.0..0.5).contains(&s.faults.drop_fraction) {
            return Err(bad("faults.drop_fraction", "must be within [0, 0.5)"));
        }
        if !(0.0..0.5).contains(&s.faults.reorder_fraction) {
            return Err(bad("faults.reorder_fraction", "must be within [0, 0.5)"));
        }
        if s.runs == 0 || s.runs > 20 {
            return Err(bad("runs", "must be within 1..=20"));
        }
        for (i, p) in s.phases.iter().enumerate() {
            if !(p.at_s >= 0.0
                && p.duration_s > 0.0
                && p.accel_mps2.is_finite()
                && p.accel_mps2.abs() <= 3.0)
            {
                return Err(bad(
                    &format!("phase[{i}]"),
                    "needs at_s >= 0, duration_s > 0 and |accel_mps2| <= 3",
                ));
            }
        }
        if let Some(c) = &s.curve {
            if c.radius_m.is_nan() || c.radius_m < 100.0 {
                return Err(bad("curve.radius_m", "must be at least 100 m"));
            }
            if c.outer_rail != "A" && c.outer_rail != "B" {
                return Err(bad("curve.outer_rail", "expected \"A\" or \"B\""));
            }
        }
        if let Some(b) = &s.beacon
            && (b.suffix.len() > 1 || !b.suffix.chars().all(|c| c.is_ascii_alphabetic()))
        {
            return Err(bad("beacon.suffix", "must be empty or one ASCII letter"));
        }
        if s.fleet.is_none() {
            s.check_vehicles(origin)?;
        }
        Ok(s)
    }

    /// Fills every vehicle's unset fields from its fleet type.
    pub fn apply_fleet(&mut self, fleet: &Fleet, origin: &str) -> Result<(), ScenarioError> {
        for (i, v) in self.vehicles.iter_mut().enumerate() {
            let Some(name) = v.vehicle_type.clone() else {
                continue;
            };
            let Some(t) = fleet.types.iter().find(|t| t.name == name) else {
                return Err(ScenarioError::Invalid {
                    path: origin.to_string(),
                    key: format!("vehicle[{i}].type"),
                    problem: format!("the fleet has no vehicle type {name:?}"),
                });
            };
            let d = &t.spec;
            macro_rules! inherit {
                ($($f:ident),*) => { $( if v.$f.is_none() { v.$f = d.$f.clone(); } )* };
            }
            inherit!(
                label,
                count,
                length_m,
                bogie_centres_m,
                wheelbase_m,
                axles_per_bogie,
                wheel_diameter_m,
                unsprung_kg,
                wheel_load_kn,
                wheel_loads_kn,
                imbalance_percent,
                diagonal_imbalance_percent,
                lateral_kn,
                box_above_ambient_k
            );
            if v.label.is_none() {
                v.label = Some(name.clone());
            }
        }
        Ok(())
    }

    fn check_vehicles(&self, origin: &str) -> Result<(), ScenarioError> {
        for i in 0..self.vehicles.len() {
            self.resolved_vehicle(i, origin)?;
        }
        Ok(())
    }

    /// Vehicle `i` with defaults applied and checked.
    pub fn resolved_vehicle(
        &self,
        i: usize,
        origin: &str,
    ) -> Result<ResolvedVehicle, ScenarioError> {
        let v = &self.vehicles[i];
        let bad = |f: &str, problem: &str| ScenarioError::Invalid {
            path: origin.to_string(),
            key: format!("vehicle[{i}].{f}"),
            problem: problem.to_string(),
        };
        let need = |x: Option<f64>, f: &str| {
            x.ok_or_else(|| bad(f, "is required (inline or from the fleet type)"))
        };
        let length_m = need(v.length_m, "length_m")?;
        let bogie_centres_m = need(v.bogie_centres_m, "bogie_centres_m")?;
        let wheelbase_m = need(v.wheelbase_m, "wheelbase_m")?;
        let axles_per_bogie = v.axles_per_bogie.unwrap_or(2);
        if !(2..=3).contains(&axles_per_bogie) {
            return Err(bad("axles_per_bogie", "must be 2 or 3"));
        }
        let bogie_len = wheelbase_m * (axles_per_bogie - 1) as f64;
        if !(wheelbase_m > 0.5
            && bogie_centres_m > bogie_len
            && length_m > bogie_centres_m + bogie_len)
        {
            return Err(bad(
                "length_m",
                "need 0.5 m < wheelbase_m, a bogie shorter than bogie_centres_m, and bogie_centres_m plus a bogie shorter than length_m",
            ));
        }
        let n_axles = (2 * axles_per_bogie) as usize;
        let mut loads = match (&v.wheel_loads_kn, v.wheel_load_kn) {
            (Some(l), _) => {
                if l.len() != n_axles || !l.iter().flatten().all(|p| *p > 0.0 && *p < 500.0) {
                    return Err(bad(
                        "wheel_loads_kn",
                        &format!("needs {n_axles} [left, right] pairs of 0–500 kN"),
                    ));
                }
                l.clone()
            }
            (None, Some(p)) if p > 0.0 && p < 500.0 => vec![[p, p]; n_axles],
            _ => {
                return Err(bad(
                    "wheel_load_kn",
                    "give wheel_load_kn (0–500 kN) or wheel_loads_kn",
                ));
            }
        };
        if let Some(imb) = v.imbalance_percent {
            if imb.abs() >= 90.0 {
                return Err(bad("imbalance_percent", "must be within ±90 %"));
            }
            for a in &mut loads {
                let total = a[0] + a[1];
                let d = imb / 100.0 * total / 2.0;
                *a = [total / 2.0 + d, total / 2.0 - d];
            }
        }
        if let Some(diag) = v.diagonal_imbalance_percent {
            let apb = axles_per_bogie as usize;
            for b in 0..2 {
                let first = b * apb;
                let last = first + apb - 1;
                let bogie: f64 = loads[first..=last].iter().map(|a| a[0] + a[1]).sum();
                let d = diag / 100.0 * bogie / 4.0;
                loads[first][0] += d;
                loads[first][1] -= d;
                loads[last][0] -= d;
                loads[last][1] += d;
            }
        }
        if loads.iter().flatten().any(|p| *p <= 0.0) {
            return Err(bad("imbalance_percent", "leaves a wheel with no load"));
        }
        let wheel_diameter_m = v.wheel_diameter_m.unwrap_or(0.86);
        if !(0.5..=1.3).contains(&wheel_diameter_m) {
            return Err(bad("wheel_diameter_m", "must be within 0.5–1.3 m"));
        }
        let unsprung_kg = v.unsprung_kg.unwrap_or(750.0);
        if !(100.0..=3000.0).contains(&unsprung_kg) {
            return Err(bad("unsprung_kg", "must be within 100–3000 kg"));
        }
        let side_ok = |s: &str| s == "left" || s == "right";
        for (k, f) in v.flats.iter().enumerate() {
            if f.axle == 0 || f.axle as usize > n_axles || !side_ok(&f.side) {
                return Err(bad(
                    &format!("flats[{k}]"),
                    "axle must be within the vehicle and side left or right",
                ));
            }
            if !(f.length_mm > 0.0 && f.length_mm <= 150.0)
                || (f.shape != "fresh" && f.shape != "worn")
            {
                return Err(bad(
                    &format!("flats[{k}]"),
                    "length_mm within (0, 150] and shape fresh or worn",
                ));
            }
        }
        for (what, list) in [("hot_boxes", &v.hot_boxes), ("hot_wheels", &v.hot_wheels)] {
            for (k, h) in list.iter().enumerate() {
                if h.axle == 0
                    || h.axle as usize > n_axles
                    || !side_ok(&h.side)
                    || h.above_ambient_k.is_empty()
                {
                    return Err(bad(
                        &format!("{what}[{k}]"),
                        "axle within the vehicle, side left or right, at least one temperature",
                    ));
                }
                if h.above_ambient_k.len() > 1 && h.above_ambient_k.len() != self.runs as usize {
                    return Err(bad(
                        &format!("{what}[{k}].above_ambient_k"),
                        "give one value or one per run",
                    ));
                }
            }
        }
        for (k, sp) in v.lateral_spikes.iter().enumerate() {
            if sp.axle == 0
                || sp.axle as usize > n_axles
                || !side_ok(&sp.side)
                || sp.duration_ms.is_nan()
                || sp.duration_ms <= 0.0
            {
                return Err(bad(
                    &format!("lateral_spikes[{k}]"),
                    "axle within the vehicle, side left or right, duration_ms > 0",
                ));
            }
        }
        if v.count == Some(0) {
            return Err(bad("count", "must be at least 1"));
        }
        Ok(ResolvedVehicle {
            label: v
                .label
                .clone()
                .or_else(|| v.vehicle_type.clone())
                .unwrap_or_default(),
            length_m,
            bogie_centres_m,
            wheelbase_m,
            axles_per_bogie,
            wheel_diameter_m,
            unsprung_kg,
            wheel_loads_kn: loads,
            lateral_kn: v.lateral_kn.unwrap_or(0.0),
            box_above_ambient_k: v.box_above_ambient_k.unwrap_or(20.0),
            flats: v.flats.clone(),
            hot_boxes: v.hot_boxes.clone(),
            hot_wheels: v.hot_wheels.clone(),
            lateral_spikes: v.lateral_spikes.clone(),
        })
    }

    /// Every vehicle in order, each repeated `count` times.
    pub fn consist(&self, origin: &str) -> Result<Vec<ResolvedVehicle>, ScenarioError> {
        let mut out = Vec::new();
        for i in 0..self.vehicles.len() {
            let v = self.resolved_vehicle(i, origin)?;
            for _ in 0..self.vehicles[i].count.unwrap_or(1) {
                out.push(v.clone());
            }
        }
        Ok(out)
    }
}

impl Fleet {
    pub fn from_file(path: &Path) -> Result<Fleet, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.display().to_string(),
            source,
        })?;
        toml::from_str(&text).map_err(|source| ScenarioError::Parse {
            path: path.display().to_string(),
            source,
        })
    }
}

/// The scenario files in a folder, sorted.
pub fn library(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|x| x == "toml")
                && p.file_stem().is_some_and(|s| s != "fleet")
        })
        .collect();
    v.sort();
    Ok(v)
}
