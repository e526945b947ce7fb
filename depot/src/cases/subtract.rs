//! Temporal subtraction: a site's Q/P in one period against another, by
//! the groups whose Q/P is comparable (vehicle class, direction, rail,
//! axle's place in the vehicle as it runs: the leading axle of a bogie
//! flanges, the trailing one does not), so that a change at the site (lubrication, a
//! rail ground, a curve re-aligned) shows as a difference, and the mix
//! of traffic does not.

use std::collections::BTreeMap;

use serde::Serialize;

/// One wheel's Q/P reading at the site.
#[derive(Debug, Clone, PartialEq)]
pub struct QpReading {
    pub time_ns: i64,
    pub class: Option<String>,
    pub direction: Option<String>,
    pub rail: String,
    /// The axle's place in its vehicle in the direction of travel (1 =
    /// the leading axle), where the vehicle is named.
    pub running_axle: Option<i64>,
    pub qp: f64,
}

/// One group's two periods.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QpDifference {
    pub class: Option<String>,
    pub direction: Option<String>,
    pub rail: String,
    pub running_axle: Option<i64>,
    pub n_a: usize,
    pub mean_a: f64,
    pub n_b: usize,
    pub mean_b: f64,
    /// Period b's mean less period a's.
    pub difference: f64,
    /// Welch's standard error of the difference.
    pub se: f64,
}

fn mean_var(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var)
}

type Group = (Option<String>, Option<String>, String, Option<i64>);

/// Each group's mean Q/P in period `a` and in period `b` (half-open
/// ranges of ns), for the groups read in both, largest difference first.
pub fn subtract(readings: &[QpReading], a: (i64, i64), b: (i64, i64)) -> Vec<QpDifference> {
    let mut groups: BTreeMap<Group, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    for r in readings.iter().filter(|r| r.qp.is_finite()) {
        let key = (
            r.class.clone(),
            r.direction.clone(),
            r.rail.clone(),
            r.running_axle,
        );
        let within = |p: (i64, i64)| r.time_ns >= p.0 && r.time_ns < p.1;
        let g = groups.entry(key).or_default();
        if within(a) {
            g.0.push(r.qp);
        }
        if within(b) {
            g.1.push(r.qp);
        }
    }
    let mut out: Vec<QpDifference> = groups
        .into_iter()
        .filter(|(_, (va, vb))| !va.is_empty() && !vb.is_empty())
        .map(|((class, direction, rail, running_axle), (va, vb))| {
            let (ma, sa) = mean_var(&va);
            let (mb, sb) = mean_var(&vb);
            QpDifference {
                class,
                direction,
                rail,
                running_axle,
                n_a: va.len(),
                mean_a: ma,
                n_b: vb.len(),
                mean_b: mb,
                difference: mb - ma,
                se: (sa / va.len() as f64 + sb / vb.len() as f64).sqrt(),
            }
        })
        .collect();
    out.sort_by(|x, y| y.difference.abs().total_cmp(&x.difference.abs()));
    out
}

/// One group's Q/P over one UTC day.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QpDay {
    /// `YYYY-MM-DD`.
    pub day: String,
    pub class: Option<String>,
    pub direction: Option<String>,
    pub rail: String,
    pub running_axle: Option<i64>,
    pub n: usize,
    pub mean: f64,
    /// The day's 95th percentile (the flanging wheels' high end).
    pub p95: f64,
}

/// Each group's daily mean and 95th percentile of Q/P, by group and day:
/// the site's Q/P per vehicle class over time.
pub fn daily(readings: &[QpReading]) -> Vec<QpDay> {
    const DAY_NS: i64 = 86_400_000_000_000;
    let mut groups: BTreeMap<(Group, i64), Vec<f64>> = BTreeMap::new();
    for r in readings.iter().filter(|r| r.qp.is_finite()) {
        let key = (
            r.class.clone(),
            r.direction.clone(),
            r.rail.clone(),
            r.running_axle,
        );
        groups
            .entry((key, r.time_ns.div_euclid(DAY_NS)))
            .or_default()
            .push(r.qp);
    }
    groups
        .into_iter()
        .map(|(((class, direction, rail, running_axle), day), mut v)| {
            v.sort_by(f64::total_cmp);
            let (mean, _) = mean_var(&v);
            let p95 = v[((v.len() - 1) as f64 * 0.95).round() as usize];
            let date = crate::time::format_utc_ms(day * DAY_NS);
            QpDay {
                day: date[..10].to_string(),
                class,
                direction,
                rail,
                running_axle,
                n: v.len(),
                mean,
                p95,
            }
        })
        .collect()
}
