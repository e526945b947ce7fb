//! Trends of a reading history and the date a trend crosses a limit.
//!
//! The fit is Theil–Sen (the median of all pairwise slopes, Sen 1968),
//! which a few bad readings do not move: a wayside history has missed
//! impacts (a flat not hit squarely reads low) and the odd outlier. Its
//! significance is Kendall's S against its standard deviation under no
//! trend, √(n(n−1)(2n+5)/18).

use serde::Serialize;

const DAY_NS: f64 = 86_400e9;

/// A straight line through a history: value = `at_t0` + `per_day` ·
/// (t − `t0_ns`) / day.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Fit {
    pub t0_ns: i64,
    pub at_t0: f64,
    pub per_day: f64,
    /// Readings it rests on.
    pub n: usize,
    /// Kendall's S / σ_S: above 2, a rise (or fall) that chance would
    /// rarely give.
    pub kendall_z: f64,
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    Some(if v.len() % 2 == 1 {
        v[m]
    } else {
        (v[m - 1] + v[m]) / 2.0
    })
}

/// The Theil–Sen line through `points` (time ns, value); `None` for
/// fewer than 3 finite points or all at one time.
pub fn fit(points: &[(i64, f64)]) -> Option<Fit> {
    let p: Vec<(i64, f64)> = points.iter().copied().filter(|p| p.1.is_finite()).collect();
    if p.len() < 3 {
        return None;
    }
    let t0_ns = p.iter().map(|p| p.0).min()?;
    let x = |t: i64| (t - t0_ns) as f64 / DAY_NS;
    let mut slopes = Vec::with_capacity(p.len() * (p.len() - 1) / 2);
    let mut s = 0i64;
    for (i, a) in p.iter().enumerate() {
        for b in &p[i + 1..] {
            let dy = b.1 - a.1;
            let dx = x(b.0) - x(a.0);
            if dx != 0.0 {
                slopes.push(dy / dx);
                // A tie is no evidence either way.
                s += match (dy * dx).partial_cmp(&0.0) {
                    Some(std::cmp::Ordering::Greater) => 1,
                    Some(std::cmp::Ordering::Less) => -1,
                    _ => 0,
                };
            }
        }
    }
    let per_day = median(&mut slopes)?;
    let mut offsets: Vec<f64> = p.iter().map(|q| q.1 - per_day * x(q.0)).collect();
    let at_t0 = median(&mut offsets)?;
    let n = p.len() as f64;
    let sigma = (n * (n - 1.0) * (2.0 * n + 5.0) / 18.0).sqrt();
    Some(Fit {
        t0_ns,
        at_t0,
        per_day,
        n: p.len(),
        kendall_z: s as f64 / sigma,
    })
}

impl Fit {
    /// The line's value at `t_ns`.
    pub fn at(&self, t_ns: i64) -> f64 {
        self.at_t0 + self.per_day * (t_ns - self.t0_ns) as f64 / DAY_NS
    }

    /// When a rising line reaches `limit` (now, if it is past it already
    /// at `from_ns`); `None` for a line that does not rise.
    pub fn crossing(&self, limit: f64, from_ns: i64) -> Option<i64> {
        if self.at(from_ns) >= limit {
            return Some(from_ns);
        }
        if self.per_day <= 0.0 {
            return None;
        }
        let days = (limit - self.at_t0) / self.per_day;
        let t = self.t0_ns as f64 + days * DAY_NS;
        (t.is_finite() && t < i64::MAX as f64).then_some(t as i64)
    }
}

/// Each UTC day's highest reading, at the time it was read: a flat shows
/// in the squarest hit of the day, not in the mean of hits and misses.
pub fn daily_maxima(points: &[(i64, f64)]) -> Vec<(i64, f64)> {
    let mut by_day: Vec<(i64, i64, f64)> = points
        .iter()
        .filter(|p| p.1.is_finite())
        .map(|p| (p.0.div_euclid(DAY_NS as i64), p.0, p.1))
        .collect();
    by_day.sort_by(|a, b| a.0.cmp(&b.0).then(b.2.total_cmp(&a.2)));
    by_day.dedup_by_key(|d| d.0);
    by_day.into_iter().map(|d| (d.1, d.2)).collect()
}

/// A growing impact's course, one value a day: each site's readings
/// scaled to the site that reads the wheel hardest (a site's speed and
/// track set how hard a flat strikes there: its scale is the median, over
/// the days, of its highest reading against the day's highest), then the
/// day's upper third (about as many hits are square as not). Only the
/// days the defect shows in count, from the last day its highest reading
/// was under a quarter of the highest yet: healthy days would bend the
/// line. Points are (time ns, site, increment); values at midday.
pub fn impact_course(points: &[(i64, &str, f64)]) -> Vec<(i64, f64)> {
    use std::collections::BTreeMap;
    let day_of = |t: i64| t.div_euclid(DAY_NS as i64);
    let mut days: BTreeMap<i64, Vec<(&str, f64)>> = BTreeMap::new();
    for p in points.iter().filter(|p| p.2.is_finite()) {
        days.entry(day_of(p.0)).or_default().push((p.1, p.2));
    }
    let highest = |v: &[(&str, f64)]| v.iter().map(|r| r.1).fold(f64::NEG_INFINITY, f64::max);
    let top = days
        .values()
        .map(|v| highest(v))
        .fold(f64::NEG_INFINITY, f64::max);
    let first = days
        .iter()
        .rev()
        .find(|(_, v)| highest(v) < top / 4.0)
        .map(|(d, _)| *d + 1);
    if let Some(first) = first {
        days.retain(|d, _| *d >= first);
    }
    let mut ratios: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    for v in days.values() {
        let day_top = highest(v);
        let mut by_site: BTreeMap<&str, f64> = BTreeMap::new();
        for (site, x) in v {
            let m = by_site.entry(site).or_insert(f64::NEG_INFINITY);
            *m = m.max(*x);
        }
        for (site, m) in by_site {
            if day_top > 0.0 {
                ratios.entry(site).or_default().push(m / day_top);
            }
        }
    }
    let scale: BTreeMap<&str, f64> = ratios
        .into_iter()
        .filter_map(|(site, mut r)| Some((site, median(&mut r)?)))
        .filter(|(_, f)| *f > 0.0)
        .collect();
    let hardest = scale.values().copied().fold(0.0, f64::max);
    days.into_iter()
        .filter_map(|(day, v)| {
            let mut x: Vec<f64> = v
                .iter()
                .filter_map(|(site, x)| Some(x / scale.get(site)? * hardest))
                .collect();
            x.sort_by(f64::total_cmp);
            let i = ((x.len() as f64 * 2.0 / 3.0) as usize).min(x.len().checked_sub(1)?);
            Some((day * DAY_NS as i64 + DAY_NS as i64 / 2, x[i]))
        })
        .collect()
}

/// A rise worth a case before any limit trips: at least `min_readings`
/// in the history, a fit rising by at least `min_per_day` and
/// significant (Kendall z ≥ 2), by at least `min_rise` over the span of
/// the readings (a steep fit through a few hours of scatter is not a
/// rise), which reaches `limit` within `horizon_days` of the last
/// reading. The fit and its predicted crossing, if so.
pub fn rising(
    points: &[(i64, f64)],
    min_readings: usize,
    min_per_day: f64,
    min_rise: f64,
    limit: f64,
    horizon_days: f64,
) -> Option<(Fit, i64)> {
    let f = fit(points)?;
    let last = points.iter().map(|p| p.0).max()?;
    let first = points.iter().map(|p| p.0).min()?;
    let rise = f.per_day * (last - first) as f64 / DAY_NS;
    if f.n < min_readings || f.per_day < min_per_day || f.kendall_z < 2.0 || rise < min_rise {
        return None;
    }
    let t = f.crossing(limit, last)?;
    ((t - last) as f64 <= horizon_days * DAY_NS).then_some((f, t))
}
