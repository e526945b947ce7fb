//! Alarm cases (issue #26): what the depot makes of a wheel's, a
//! bearing's or a vehicle's readings across passes and sites.
//!
//! This is the pure core, with no store: [`Limits`] judge one reading to
//! a level, [`fold`] turns a subject's judged readings, repairs and
//! people's actions, in event-time order, into its cases with their
//! lifecycle (open, escalate, acknowledge, close after a repair, after
//! clean passes or by hand), and [`trend`] fits a reading history and
//! predicts when it crosses a limit. Folding again over the same history
//! gives the same cases, whatever order the readings arrived in.

mod actions;
mod fold;
mod profiles;
mod queries;
pub mod sites;
mod store;
pub mod subtract;
pub mod trend;
mod vehicles;

pub use actions::{Act, ActError};
pub use fold::{Action, ActionKind, Case, CaseEvent, CloseReason, Judged, fold};
pub use profiles::{Profile, Profiles, ProfilesError};
pub use queries::{CaseDetail, CaseEventRow, CaseReading};
pub use store::{CaseRow, Rebuilt};
pub(crate) use store::{LimitsCache, after_report, current_profiles};

use crate::DepotError;
use crate::db::StoreUrl;

/// Folds again, in the store at `store`, the cases of every wheel that
/// ever reached a limit (`wayside-depot cases rebuild`).
pub fn rebuild_cases(store: impl Into<StoreUrl>) -> Result<Rebuilt, DepotError> {
    let url = store.into();
    crate::db::with_store(&url, None, async |store| store.rebuild_cases().await)
}

/// A UTC time as the schemas write it (`2026-12-24T10:00:00Z`), in ns.
pub fn parse_time(text: &str) -> Option<i64> {
    crate::time::parse_utc_ns(text)
}

/// Takes a person's action on an open case (`wayside-depot cases ack`,
/// `close`, `repair`) and gives the case as it is after.
pub fn act_on_case(store: impl Into<StoreUrl>, act: &Act) -> Result<CaseRow, ActError> {
    let url = store.into();
    crate::db::with_store(&url, None, async |store| store.act(act).await)?
}

/// Loads the limits file `text` into the store (after checking it parses,
/// naming `path` if not), for every consumer and command from then on,
/// and folds every case again by it (`wayside-depot limits load`).
pub fn load_limits(
    store: impl Into<StoreUrl>,
    text: &str,
    path: &std::path::Path,
) -> Result<Rebuilt, LimitsError> {
    Profiles::parse(text, path)?;
    let url = store.into();
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64);
    Ok(crate::db::with_store(&url, None, async |store| {
        store.load_limits(text, now).await
    })?)
}

/// The limits text loaded into the store (`None`: the built-in limits).
pub fn limits_text(store: impl Into<StoreUrl>) -> Result<Option<String>, DepotError> {
    let url = store.into();
    crate::db::with_store(&url, Some(5), async |store| store.limits_text().await)
}

/// Each site's bias from the named vehicles weighed at two sites or more
/// on one trip between `since_ns` and `until_ns` (`wayside-depot sites
/// health`), flagged beyond 1 % on 50 passes or more.
pub fn site_health(
    store: impl Into<StoreUrl>,
    since_ns: i64,
    until_ns: i64,
) -> Result<Vec<sites::SiteBias>, DepotError> {
    let url = store.into();
    let passes = crate::db::with_store(&url, Some(3), async |store| {
        store.weighings(since_ns, until_ns).await
    })?;
    Ok(sites::site_biases(&passes, 0.01, 50))
}

/// A site's Q/P in period `b` against period `a` (half-open ranges of
/// ns), by class, direction, rail and axle (`wayside-depot sites
/// subtract`).
pub fn site_subtract(
    store: impl Into<StoreUrl>,
    site_id: &str,
    a: (i64, i64),
    b: (i64, i64),
) -> Result<Vec<subtract::QpDifference>, DepotError> {
    let url = store.into();
    let readings = crate::db::with_store(&url, Some(3), async |store| {
        store.qp_readings(site_id, a.0.min(b.0), a.1.max(b.1)).await
    })?;
    Ok(subtract::subtract(&readings, a, b))
}

/// A site's daily Q/P between `from_ns` and `until_ns` by class,
/// direction, rail and running axle (`wayside-depot sites qp`).
pub fn site_qp_daily(
    store: impl Into<StoreUrl>,
    site_id: &str,
    from_ns: i64,
    until_ns: i64,
) -> Result<Vec<subtract::QpDay>, DepotError> {
    let url = store.into();
    let readings = crate::db::with_store(&url, Some(3), async |store| {
        store.qp_readings(site_id, from_ns, until_ns).await
    })?;
    Ok(subtract::daily(&readings))
}

/// One case with its events and readings (`wayside-depot cases show`);
/// `None` for an ID the store does not hold.
pub fn case_detail(
    store: impl Into<StoreUrl>,
    case_id: &str,
) -> Result<Option<CaseDetail>, DepotError> {
    let url = store.into();
    crate::db::with_store(&url, Some(5), async |store| {
        store.case_detail(case_id).await
    })
}

/// Why limits were not loaded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LimitsError {
    #[error(transparent)]
    File(#[from] ProfilesError),
    #[error(transparent)]
    Depot(#[from] DepotError),
}

/// The cases in the store, newest opened first (`wayside-depot cases
/// list`): all, or only open ones, of one kind, of one vehicle.
pub fn list_cases(
    store: impl Into<StoreUrl>,
    open_only: bool,
    kind: Option<CaseKind>,
    vehicle: Option<&str>,
) -> Result<Vec<CaseRow>, DepotError> {
    let url = store.into();
    crate::db::with_store(&url, Some(5), async |store| {
        store.cases(open_only, kind, vehicle).await
    })
}

use serde::{Deserialize, Serialize};

/// What a case is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CaseKind {
    /// A wheel's impact (peak) load: a flat or a tread defect.
    WheelImpact,
    /// An axlebox's temperature above ambient, or rising.
    HotBearing,
    /// A wheel's derailment coefficient Q/P.
    HighQp,
    /// A wheel's vertical (static) load.
    Overload,
    /// A vehicle's left/right load imbalance.
    Imbalance,
}

impl CaseKind {
    pub fn as_str(self) -> &'static str {
        match self {
            CaseKind::WheelImpact => "wheel_impact",
            CaseKind::HotBearing => "hot_bearing",
            CaseKind::HighQp => "high_qp",
            CaseKind::Overload => "overload",
            CaseKind::Imbalance => "imbalance",
        }
    }

    /// The unit of the value judged.
    pub fn unit(self) -> &'static str {
        match self {
            CaseKind::WheelImpact | CaseKind::Overload => "kN",
            CaseKind::HotBearing => "K",
            CaseKind::HighQp => "1",
            CaseKind::Imbalance => "%",
        }
    }
}

/// The levels of a case: 1 advisory, 2 maintenance, 3 stop.
pub const LEVEL_NAMES: [&str; 4] = ["clean", "advisory", "maintenance", "stop"];

/// The limits one reading is judged by, each a rising list of levels
/// from 1 (a level without a limit is skipped). The defaults are the
/// appliance's reference site's `[thresholds]`: Network Rail's 200 kN
/// action and FRA's 80 and 90 kips (356, 400 kN) for impact; 94.4 and
/// 111 K above ambient for a box (level 2 and 3; level 1 is a trend, see
/// [`trend`]), and 52.8 K hotter than the other box of its axle (level
/// 2); Q/P 0.6 and 0.8; wheel load 150, 200 and 350 kN; 10 %
/// imbalance (MLIT).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    #[serde(deserialize_with = "levels")]
    pub impact_peak_kn: Vec<Option<f64>>,
    #[serde(deserialize_with = "levels")]
    pub box_above_ambient_k: Vec<Option<f64>>,
    /// A box this much hotter than the other of its axle is level 2.
    pub box_differential_k: Option<f64>,
    #[serde(deserialize_with = "levels")]
    pub qp: Vec<Option<f64>>,
    #[serde(deserialize_with = "levels")]
    pub wheel_load_kn: Vec<Option<f64>>,
    #[serde(deserialize_with = "levels")]
    pub imbalance_percent: Vec<Option<f64>>,
    /// Below this speed impact readings are not judged (unreliable).
    pub impact_min_speed_kmh: f64,
    /// Consecutive clean readings that close an open case (of Q/P: from
    /// the sites where it exceeded).
    pub clean_passes_to_close: u32,
    /// A box that warms this way is an advisory case before any reading
    /// reaches a limit.
    pub bearing_trend: BearingTrend,
}

/// A box's rise worth a case (level 1): over the last `window_hours`, at
/// least `min_readings`, rising by at least `min_k_per_day` (Theil–Sen,
/// significant) and by `min_rise_k` over them, spanning `min_span_hours`,
/// and heading past the box's first limit within `horizon_days` (see
/// [`trend::rising`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BearingTrend {
    /// At most two weeks.
    pub window_hours: f64,
    pub min_readings: usize,
    pub min_k_per_day: f64,
    /// The fitted rise over the readings' span, at least.
    pub min_rise_k: f64,
    /// The readings' span, at least: a few hours of scatter is no trend.
    pub min_span_hours: f64,
    pub horizon_days: f64,
    /// A box reading at least this far above ambient has its wheel folded
    /// again as it is stored, which is how a rise is found.
    pub screen_k: f64,
}

impl Default for BearingTrend {
    fn default() -> BearingTrend {
        BearingTrend {
            window_hours: 72.0,
            min_readings: 5,
            min_k_per_day: 10.0,
            min_rise_k: 20.0,
            min_span_hours: 24.0,
            horizon_days: 3.0,
            screen_k: 40.0,
        }
    }
}

/// Raises to level 1 each clean box reading that ends a rise worth a case
/// (`judged` in time order): the trend case of a bearing that warms
/// before any single reading trips.
pub fn mark_trends(judged: &mut [Judged], limits: &Limits) {
    let Some(limit) = (1..=3).find_map(|l| limits.limit(CaseKind::HotBearing, l)) else {
        return;
    };
    let t = &limits.bearing_trend;
    let window = (t.window_hours.clamp(0.0, 336.0) * 3.6e12) as i64;
    let mut first = 0;
    for i in 0..judged.len() {
        let end = judged[i].time_ns;
        // The window's first reading only moves forward.
        while judged[first].time_ns < end - window {
            first += 1;
        }
        if judged[i].level != Some(0) {
            continue;
        }
        let points: Vec<(i64, f64)> = judged[first..=i]
            .iter()
            .filter(|r| r.level.is_some())
            .filter_map(|r| Some((r.time_ns, r.value?)))
            .collect();
        let span = points.last().map_or(0, |p| p.0) - points.first().map_or(0, |p| p.0);
        if (span as f64) < t.min_span_hours * 3.6e12 {
            continue;
        }
        if trend::rising(
            &points,
            t.min_readings,
            t.min_k_per_day,
            t.min_rise_k,
            limit,
            t.horizon_days,
        )
        .is_some()
        {
            judged[i].level = Some(1);
        }
    }
}

/// How far before a case opened its prediction looks: a defect grows
/// before it first reaches a limit.
pub const PREDICTION_LOOKBACK_NS: i64 = 7 * 86_400_000_000_000;

/// Each of a subject's cases' prediction ([`predict`]) from its readings
/// since it opened; of an impact, since [`PREDICTION_LOOKBACK_NS`] before
/// (a flat grows before it first reaches a limit), but not from before
/// the last repair that closed a case.
pub fn predictions(
    cases: &[Case],
    judged: &[Judged],
    limits: &Limits,
) -> Vec<Option<(u8, i64, String)>> {
    cases
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let repaired = cases[..i]
                .iter()
                .filter(|p| p.close_reason == Some(CloseReason::Repair))
                .filter_map(|p| p.closed_ns)
                .max();
            let since = match c.kind {
                CaseKind::WheelImpact => {
                    (c.opened_ns - PREDICTION_LOOKBACK_NS).max(repaired.unwrap_or(i64::MIN))
                }
                _ => c.opened_ns,
            };
            predict(c, judged, limits, since)
        })
        .collect()
}

/// When an open case's readings, if they go on as they have, reach the
/// next level: a Theil–Sen line through the daily highest readings since
/// `since_ns` (at least 3 days, rising significantly; of a peak over a
/// static load, its increment's course, [`trend::impact_course`]). The
/// level, the time, and what it rests on.
pub fn predict(
    case: &Case,
    judged: &[Judged],
    limits: &Limits,
    since_ns: i64,
) -> Option<(u8, i64, String)> {
    if !case.is_open() || case.level >= 3 {
        return None;
    }
    let next = case.level + 1;
    let limit = limits.limit(case.kind, next)?;
    let window: Vec<&Judged> = judged
        .iter()
        .filter(|r| r.level.is_some() && r.time_ns >= since_ns)
        .collect();
    // A peak is the static load and the defect's increment on it: the
    // increment grows with the defect, the load goes with the day's
    // cargo. Fit the increment's course; cross at a heavy day's load (the
    // 90th percentile of the window's).
    let mut bases: Vec<f64> = window.iter().filter_map(|r| r.base).collect();
    bases.sort_by(f64::total_cmp);
    let base = bases.get(bases.len() * 9 / 10).copied();
    let days = match base {
        Some(_) => {
            let points: Vec<(i64, &str, f64)> = window
                .iter()
                .filter_map(|r| Some((r.time_ns, r.site_id.as_str(), r.value? - r.base?)))
                .collect();
            trend::impact_course(&points)
        }
        None => {
            let points: Vec<(i64, f64)> = window
                .iter()
                .filter_map(|r| Some((r.time_ns, r.value?)))
                .collect();
            trend::daily_maxima(&points)
        }
    };
    let f = trend::fit(&days)?;
    if f.kendall_z < 2.0 {
        return None;
    }
    let last = days.iter().map(|d| d.0).max()?;
    let t = f.crossing(limit - base.unwrap_or(0.0), last)?;
    let unit = case.kind.unit();
    let basis = match base {
        Some(b) => format!(
            "Theil-Sen over {} days of the increment over static load (each \
             site scaled to the hardest, the day's upper third), {:+.2} {unit}/day, \
             to {limit} {unit} at a static load of {b:.1} {unit}",
            f.n, f.per_day
        ),
        None => format!(
            "Theil-Sen over {} daily maxima, {:+.2} {unit}/day, to {limit} {unit}",
            f.n, f.per_day
        ),
    };
    Some((next, t, basis))
}

impl Default for Limits {
    fn default() -> Limits {
        Limits {
            impact_peak_kn: vec![Some(200.0), Some(356.0), Some(400.0)],
            box_above_ambient_k: vec![None, Some(94.4), Some(111.0)],
            box_differential_k: Some(52.8),
            qp: vec![Some(0.6), Some(0.8)],
            wheel_load_kn: vec![Some(150.0), Some(200.0), Some(350.0)],
            imbalance_percent: vec![None, Some(10.0)],
            impact_min_speed_kmh: 10.0,
            clean_passes_to_close: 5,
            bearing_trend: BearingTrend::default(),
        }
    }
}

/// Limits by level: a list from advisory (`nan`: none at that level) or
/// a table by level name (`{ maintenance = 94.4, stop = 111.0 }`).
fn levels<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<Option<f64>>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Form {
        List(Vec<f64>),
        #[serde(rename_all = "snake_case")]
        Named {
            advisory: Option<f64>,
            maintenance: Option<f64>,
            stop: Option<f64>,
        },
    }
    let v = match Form::deserialize(d)? {
        Form::List(v) => v.into_iter().map(|l| l.is_finite().then_some(l)).collect(),
        Form::Named {
            advisory,
            maintenance,
            stop,
        } => vec![advisory, maintenance, stop],
    };
    if v.len() > 3 {
        return Err(serde::de::Error::custom(
            "at most three levels: advisory, maintenance, stop",
        ));
    }
    let given: Vec<f64> = v.iter().flatten().copied().collect();
    if given.windows(2).any(|w| w[1] < w[0]) {
        return Err(serde::de::Error::custom("limits must rise with the level"));
    }
    Ok(v)
}

impl Limits {
    fn levels(&self, kind: CaseKind) -> &[Option<f64>] {
        match kind {
            CaseKind::WheelImpact => &self.impact_peak_kn,
            CaseKind::HotBearing => &self.box_above_ambient_k,
            CaseKind::HighQp => &self.qp,
            CaseKind::Overload => &self.wheel_load_kn,
            CaseKind::Imbalance => &self.imbalance_percent,
        }
    }

    /// The level of a reading of `value` (0 below every limit); `None`
    /// when the reading cannot be judged (no value, or not finite).
    pub fn level(&self, kind: CaseKind, value: Option<f64>) -> Option<u8> {
        let v = value.filter(|v| v.is_finite())?;
        let mut level = 0;
        for (i, limit) in self.levels(kind).iter().enumerate() {
            if limit.is_some_and(|l| v >= l) {
                level = i as u8 + 1;
            }
        }
        Some(level.min(3))
    }

    /// The limit of `level`, for predictions (`None`: no such limit).
    pub fn limit(&self, kind: CaseKind, level: u8) -> Option<f64> {
        let i = usize::from(level).checked_sub(1)?;
        self.levels(kind).get(i).copied().flatten()
    }
}

#[cfg(test)]
mod tests;
