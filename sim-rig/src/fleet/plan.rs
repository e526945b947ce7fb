//! The fleet plan: the network's sites and lines, the trains that run on
//! them, and the degradations injected (a TOML file, see
//! `scenarios/fleet/network-30d.toml`).

use std::collections::BTreeSet;
use std::path::Path;

use serde::Deserialize;

use super::FleetError;
use crate::scenario::Curve;

/// A fleet's run over a network for some days.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FleetPlan {
    pub seed: u64,
    /// The first day, `YYYY-MM-DD` (UTC midnight).
    pub start: String,
    pub days: u32,
    #[serde(rename = "site")]
    pub sites: Vec<SitePlan>,
    #[serde(rename = "line")]
    pub lines: Vec<LinePlan>,
    #[serde(rename = "train")]
    pub trains: Vec<TrainPlan>,
    #[serde(default, rename = "defect")]
    pub defects: Vec<Defect>,
    #[serde(default, rename = "drift")]
    pub drifts: Vec<Drift>,
    #[serde(default, rename = "lubrication")]
    pub lubrications: Vec<Lubrication>,
    /// Probability that a vehicle's tag is not read in a pass (its
    /// readings then carry no key).
    #[serde(default = "default_tag_miss")]
    pub tag_miss: f64,
}

fn default_tag_miss() -> f64 {
    0.005
}

/// A measuring site: on tangent track, or in a curve.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SitePlan {
    pub id: String,
    #[serde(default)]
    pub curve: Option<Curve>,
}

/// A line: the sites it passes in order, the running time between
/// them, and the line speed at each.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinePlan {
    pub name: String,
    pub sites: Vec<String>,
    pub minutes: Vec<f64>,
    pub speed_kmh: Vec<f64>,
}

/// What a train is made of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrainKind {
    /// Multiple-unit cars (EVN type 94, class `traction`).
    Emu,
    /// A locomotive and hauled coaches (EVN 91 and 61).
    Intercity,
    /// A locomotive and European wagons (EVN 31).
    Freight,
    /// Two locomotives and AAR-marked cars of one owner.
    AarFreight,
}

/// `sets` trains of one make-up on one line, departing at the same hours
/// every day (each set 20 min after the one before); runs alternate out
/// along the line and back.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainPlan {
    /// The sets are named `{name}1`, `{name}2`, …
    pub name: String,
    pub kind: TrainKind,
    pub sets: u32,
    /// Cars, coaches or wagons (locomotives not counted).
    pub cars: u32,
    pub line: String,
    /// Departures from the line's first or last site, hours after
    /// midnight; at least 6 h plus the run apart, so that each run is a
    /// trip of its own.
    pub departures_h: Vec<f64>,
    /// The AAR reporting mark (`aar_freight` only).
    #[serde(default)]
    pub owner: Option<String>,
    /// Highest speed of the train, km/h.
    #[serde(default = "default_max_speed")]
    pub max_speed_kmh: f64,
}

fn default_max_speed() -> f64 {
    160.0
}

/// One vehicle of one set: its place in the consist as formed (1 = the
/// first over the line's first site on an outbound run).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Target {
    pub train: String,
    pub vehicle: u32,
}

/// A degradation injected into one vehicle.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Defect {
    /// A wheel flat growing linearly in length from `length_mm[0]` at
    /// `from_day` to `length_mm[1]` at `until_day`, when the wheel is
    /// changed.
    Flat {
        train: String,
        vehicle: u32,
        axle: u8,
        side: String,
        from_day: f64,
        until_day: f64,
        length_mm: [f64; 2],
    },
    /// A bearing warming from `from_day`: `k_at_4_days` × (t / 4 days)²
    /// above its usual temperature, until it is changed at `until_day`.
    WarmBearing {
        train: String,
        vehicle: u32,
        axle: u8,
        side: String,
        from_day: f64,
        until_day: f64,
        k_at_4_days: f64,
    },
    /// A wagon loaded to `axle_load_t` on every run.
    Overload {
        train: String,
        vehicle: u32,
        axle_load_t: f64,
    },
    /// A vehicle whose load leans to its left side by `percent`
    /// (|L − R| / (L + R)) until `until_day`, when it is corrected.
    Imbalance {
        train: String,
        vehicle: u32,
        percent: f64,
        until_day: f64,
    },
    /// A bogie that resists turning: the leading outer wheel's Q/P in a
    /// curve rises by `extra_qp` until `until_day` (repaired).
    StiffBogie {
        train: String,
        vehicle: u32,
        extra_qp: f64,
        until_day: f64,
    },
}

impl Defect {
    pub fn target(&self) -> Target {
        let (train, vehicle) = match self {
            Defect::Flat { train, vehicle, .. }
            | Defect::WarmBearing { train, vehicle, .. }
            | Defect::Overload { train, vehicle, .. }
            | Defect::Imbalance { train, vehicle, .. }
            | Defect::StiffBogie { train, vehicle, .. } => (train, vehicle),
        };
        Target {
            train: train.clone(),
            vehicle: *vehicle,
        }
    }

    pub fn kind(&self) -> &'static str {
        match self {
            Defect::Flat { .. } => "flat",
            Defect::WarmBearing { .. } => "warm_bearing",
            Defect::Overload { .. } => "overload",
            Defect::Imbalance { .. } => "imbalance",
            Defect::StiffBogie { .. } => "stiff_bogie",
        }
    }
}

/// A site's vertical gain drifting linearly by `percent` from `from_day`
/// to `to_day`, and staying there.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Drift {
    pub site: String,
    pub from_day: f64,
    pub to_day: f64,
    pub percent: f64,
}

/// Rail lubrication at a curve site from `from_day`: the flange contact's
/// friction becomes `friction`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lubrication {
    pub site: String,
    pub from_day: f64,
    pub friction: f64,
}

impl FleetPlan {
    /// Reads and checks a plan file.
    pub fn from_file(path: &Path) -> Result<FleetPlan, FleetError> {
        let text = std::fs::read_to_string(path).map_err(|source| FleetError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        FleetPlan::from_toml_str(&text, &path.display().to_string())
    }

    /// Reads and checks a plan's text (`origin` names it in errors).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<FleetPlan, FleetError> {
        let plan: FleetPlan = toml::from_str(text).map_err(|source| FleetError::Toml {
            origin: origin.to_string(),
            source: Box::new(source),
        })?;
        plan.check(origin)?;
        Ok(plan)
    }

    /// The start as ns since the epoch (years 1970 to 2200).
    pub fn start_ns(&self) -> Option<i64> {
        let f: Vec<i64> = self
            .start
            .split('-')
            .map(|x| x.parse().ok())
            .collect::<Option<_>>()?;
        let [y, m, d] = f[..] else { return None };
        let ok = (1970..=2200).contains(&y)
            && (1..=12).contains(&m)
            && d >= 1
            && d <= wayside_types::units::days_in_month(y, m);
        ok.then(|| wayside_types::units::days_from_civil(y, m, d) * 86_400_000_000_000)
    }

    /// Every value the simulator relies on, so that a plan that passes
    /// makes its fleet without a panic (`generate` checks again: the
    /// fields are public).
    pub fn check(&self, origin: &str) -> Result<(), FleetError> {
        let fail = |what: String| FleetError::Plan {
            origin: origin.to_string(),
            what,
        };
        if self.start_ns().is_none() {
            return Err(fail(format!(
                "start {:?} is not a date YYYY-MM-DD from 1970 to 2200",
                self.start
            )));
        }
        if self.days == 0 || self.days > 3660 {
            return Err(fail("days must be 1 to 3660".into()));
        }
        if !(0.0..=1.0).contains(&self.tag_miss) {
            return Err(fail("tag_miss must be 0 to 1".into()));
        }
        self.check_network().map_err(fail)?;
        self.check_trains().map_err(fail)?;
        self.check_defects().map_err(fail)?;
        self.check_sites_changes().map_err(fail)
    }

    fn check_network(&self) -> Result<(), String> {
        let sites: BTreeSet<&str> = self.sites.iter().map(|s| s.id.as_str()).collect();
        if sites.len() != self.sites.len() {
            return Err("two sites share an id".into());
        }
        for c in self
            .sites
            .iter()
            .filter_map(|s| s.curve.as_ref().map(|c| (s, c)))
        {
            let (site, c) = c;
            let ok = c.radius_m >= 100.0
                && (0.0..=200.0).contains(&c.cant_mm)
                && matches!(c.outer_rail.as_str(), "A" | "B")
                && (0.0..=1.0).contains(&c.friction)
                && (0.5..=4.0).contains(&c.cg_height_m);
            if !ok {
                return Err(format!(
                    "site {}: a curve needs radius_m >= 100, cant_mm 0 to 200, outer_rail \
                     \"A\" or \"B\", friction 0 to 1 and cg_height_m 0.5 to 4",
                    site.id
                ));
            }
        }
        for l in &self.lines {
            if let Some(s) = l.sites.iter().find(|s| !sites.contains(s.as_str())) {
                return Err(format!("line {}: no site {s:?}", l.name));
            }
            if l.sites.len() < 2
                || l.minutes.len() + 1 != l.sites.len()
                || l.speed_kmh.len() != l.sites.len()
            {
                return Err(format!(
                    "line {}: needs two sites or more, a running time between each \
                     and a speed at each",
                    l.name
                ));
            }
            let positive = |x: &f64| x.is_finite() && *x > 0.0;
            if !l.minutes.iter().all(positive)
                || !l.speed_kmh.iter().all(|v| *v >= 10.0 && *v <= 400.0)
            {
                return Err(format!(
                    "line {}: running times must be positive and speeds 10 to 400 km/h",
                    l.name
                ));
            }
        }
        Ok(())
    }

    fn check_trains(&self) -> Result<(), String> {
        let mut names = BTreeSet::new();
        for t in &self.trains {
            let Some(line) = self.lines.iter().find(|l| l.name == t.line) else {
                return Err(format!("train {}: no line {:?}", t.name, t.line));
            };
            let run_h = line.minutes.iter().sum::<f64>() / 60.0;
            let mut d = t.departures_h.clone();
            d.sort_by(f64::total_cmp);
            let gaps_ok = d.windows(2).all(|w| w[1] - w[0] >= 6.0 + run_h)
                && d.first().is_some_and(|f| *f >= 0.0)
                && d.last()
                    .is_some_and(|l| l + 24.0 - d[0] >= 6.0 + run_h && *l < 24.0);
            if !gaps_ok {
                return Err(format!(
                    "train {}: departures must be in 0..24 h and at least 6 h plus the \
                     run ({run_h:.1} h) apart, also across midnight",
                    t.name
                ));
            }
            if t.sets == 0 || t.sets > 1000 || t.cars == 0 || t.cars > 60 {
                return Err(format!("train {}: 1 to 1000 sets of 1 to 60 cars", t.name));
            }
            if !(10.0..=400.0).contains(&t.max_speed_kmh) {
                return Err(format!("train {}: max_speed_kmh 10 to 400", t.name));
            }
            match (&t.owner, t.kind) {
                (Some(owner), TrainKind::AarFreight) => {
                    if let Err(e) = wayside_vehicle::AarNumber::new(owner, 1) {
                        return Err(format!("train {}: owner {owner:?}: {e}", t.name));
                    }
                }
                (None, TrainKind::AarFreight) | (Some(_), _) => {
                    return Err(format!(
                        "train {}: an owner is given for aar_freight and only for it",
                        t.name
                    ));
                }
                (None, _) => {}
            }
            for i in 1..=t.sets {
                if !names.insert(format!("{}{i}", t.name)) {
                    return Err(format!("train {}{i} is named twice", t.name));
                }
            }
        }
        Ok(())
    }

    fn check_defects(&self) -> Result<(), String> {
        for d in &self.defects {
            let t = d.target();
            let what = d.kind();
            let Some(p) = self
                .trains
                .iter()
                .find(|p| (1..=p.sets).any(|i| format!("{}{i}", p.name) == t.train))
            else {
                return Err(format!("{what} defect: no train {:?}", t.train));
            };
            if t.vehicle == 0 || t.vehicle > super::roster::consist_len(p) {
                return Err(format!(
                    "{what} defect: train {} has no vehicle {}",
                    t.train, t.vehicle
                ));
            }
            let ok = match d {
                Defect::Flat {
                    axle,
                    side,
                    from_day,
                    until_day,
                    length_mm,
                    ..
                } => {
                    wheel_ok(*axle, side)
                        && from_day < until_day
                        && length_mm.iter().all(|l| (0.0..=200.0).contains(l))
                }
                Defect::WarmBearing {
                    axle,
                    side,
                    from_day,
                    until_day,
                    k_at_4_days,
                    ..
                } => {
                    wheel_ok(*axle, side)
                        && from_day < until_day
                        && (0.0..=1000.0).contains(k_at_4_days)
                }
                Defect::Overload { axle_load_t, .. } => (1.0..=60.0).contains(axle_load_t),
                Defect::Imbalance { percent, .. } => (-50.0..=50.0).contains(percent),
                Defect::StiffBogie { extra_qp, .. } => (0.0..=2.0).contains(extra_qp),
            };
            if !ok {
                return Err(format!(
                    "{what} defect on {} vehicle {}: axle 1 to 4, side L or R, from_day \
                     before until_day, and its size in range (flat 0 to 200 mm, warming \
                     0 to 1000 K, axle load 1 to 60 t, lean -50 to 50 %, extra Q/P 0 to 2)",
                    t.train, t.vehicle
                ));
            }
        }
        Ok(())
    }

    fn check_sites_changes(&self) -> Result<(), String> {
        let sites: BTreeSet<&str> = self.sites.iter().map(|s| s.id.as_str()).collect();
        for x in self
            .drifts
            .iter()
            .map(|d| &d.site)
            .chain(self.lubrications.iter().map(|l| &l.site))
        {
            if !sites.contains(x.as_str()) {
                return Err(format!("drift or lubrication: no site {x:?}"));
            }
        }
        for d in &self.drifts {
            if !(d.from_day < d.to_day && (-50.0..=50.0).contains(&d.percent)) {
                return Err(format!(
                    "drift at {}: from_day before to_day, percent -50 to 50",
                    d.site
                ));
            }
        }
        for l in &self.lubrications {
            if self
                .sites
                .iter()
                .any(|s| s.id == l.site && s.curve.is_none())
            {
                return Err(format!(
                    "lubrication at {}: the site is not in a curve",
                    l.site
                ));
            }
            if !(0.0..=1.0).contains(&l.friction) {
                return Err(format!("lubrication at {}: friction 0 to 1", l.site));
            }
        }
        Ok(())
    }
}

fn wheel_ok(axle: u8, side: &str) -> bool {
    (1..=4).contains(&axle) && matches!(side, "L" | "R")
}
