//! Site health from traffic alone: the same vehicles weighed at several
//! sites on one trip give each site's bias, so a site whose calibration
//! drifts is found without a test train.
//!
//! A vehicle's passes split into trips where it is not seen for
//! [`TRIP_GAP_NS`]; within a trip its load does not change. For the trips
//! seen at two sites or more, ln(load) = μ(trip) + b(site): each site's
//! b is the median, over its passes, of its reading against the mean of
//! the same trip's readings elsewhere (their b taken off), iterated, and
//! the biases are set relative to the median site; a few odd passes do
//! not move a median. A site's bias is e^b − 1; its standard error is
//! from the spread of that evidence (1.4826 · MAD, × 1.25 for a median,
//! over √n).

use std::collections::{BTreeMap, BTreeSet, HashMap};

use serde::Serialize;

/// A vehicle unseen this long starts a new trip (its load may change).
pub const TRIP_GAP_NS: i64 = 6 * 3_600_000_000_000;

/// A pass of a named vehicle over a site with its measured load.
#[derive(Debug, Clone, PartialEq)]
pub struct Weighing {
    pub vehicle: String,
    pub site_id: String,
    pub time_ns: i64,
    pub load_kn: f64,
}

/// One site's bias.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SiteBias {
    pub site_id: String,
    /// How much heavier the site weighs the same vehicles than the median
    /// site, in per cent.
    pub bias_percent: f64,
    pub se_percent: f64,
    /// Passes in trips seen at another site too.
    pub pairs: usize,
    pub vehicles: usize,
    /// Beyond the tolerance on enough passes.
    pub flagged: bool,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => 0.0,
        _ if n % 2 == 1 => v[n / 2],
        _ => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// Each site's bias from `passes`, flagged beyond `tolerance` (1 % is
/// 0.01) on at least `min_pairs` passes.
pub fn site_biases(passes: &[Weighing], tolerance: f64, min_pairs: usize) -> Vec<SiteBias> {
    // Trips: per vehicle, in time order, split at gaps.
    let mut by_vehicle: BTreeMap<&str, Vec<&Weighing>> = BTreeMap::new();
    for p in passes
        .iter()
        .filter(|p| p.load_kn.is_finite() && p.load_kn > 0.0)
    {
        by_vehicle.entry(p.vehicle.as_str()).or_default().push(p);
    }
    let mut rows: Vec<(usize, &str, &str, f64)> = Vec::new(); // trip, site, vehicle, ln load
    let mut trip = 0usize;
    for (vehicle, mut ps) in by_vehicle {
        ps.sort_by_key(|p| p.time_ns);
        let mut start = 0;
        for i in 1..=ps.len() {
            if i == ps.len() || ps[i].time_ns - ps[i - 1].time_ns > TRIP_GAP_NS {
                let sites: BTreeSet<&str> =
                    ps[start..i].iter().map(|p| p.site_id.as_str()).collect();
                if sites.len() >= 2 {
                    for p in &ps[start..i] {
                        rows.push((trip, p.site_id.as_str(), vehicle, p.load_kn.ln()));
                    }
                    trip += 1;
                }
                start = i;
            }
        }
    }
    // Each trip's rows, for the other sites' view of the same vehicle.
    let mut per_trip: Vec<Vec<usize>> = vec![Vec::new(); trip];
    for (i, r) in rows.iter().enumerate() {
        per_trip[r.0].push(i);
    }
    let mut b: HashMap<&str, f64> = rows.iter().map(|r| (r.1, 0.0)).collect();
    // Each site's evidence: its reading against the mean of the trip's
    // readings at other sites (their biases taken off); the site's bias
    // is the median of it. A median polish of so few sites per trip is
    // biased towards zero; this is not.
    let evidence = |b: &HashMap<&str, f64>| {
        let mut by_site: HashMap<&str, Vec<(f64, &str)>> = HashMap::new();
        for r in &rows {
            let others: Vec<f64> = per_trip[r.0]
                .iter()
                .map(|&k| &rows[k])
                .filter(|o| o.1 != r.1)
                .map(|o| o.3 - b[o.1])
                .collect();
            let mean = others.iter().sum::<f64>() / others.len() as f64;
            by_site.entry(r.1).or_default().push((r.3 - mean, r.2));
        }
        by_site
    };
    for _ in 0..20 {
        let e = evidence(&b);
        for (site, v) in &e {
            let mut x: Vec<f64> = v.iter().map(|p| p.0).collect();
            b.insert(site, median(&mut x));
        }
        // Relative to the median site: the network has no absolute scale.
        let mut all: Vec<f64> = b.values().copied().collect();
        let centre = median(&mut all);
        b.values_mut().for_each(|v| *v -= centre);
    }
    let e = evidence(&b);
    let mut out: Vec<SiteBias> = e
        .iter()
        .map(|(site, v)| {
            let bias = b[site];
            // The evidence's spread about the site's own median.
            let mut x: Vec<f64> = v.iter().map(|p| p.0).collect();
            let n = x.len();
            let med = median(&mut x);
            let mut dev: Vec<f64> = x.iter().map(|r| (r - med).abs()).collect();
            let se = 1.25 * 1.4826 * median(&mut dev) / (n as f64).sqrt();
            let vehicles: BTreeSet<&str> = v.iter().map(|p| p.1).collect();
            let bias_percent = (bias.exp() - 1.0) * 100.0;
            SiteBias {
                site_id: site.to_string(),
                bias_percent,
                se_percent: se * 100.0,
                pairs: n,
                vehicles: vehicles.len(),
                flagged: n >= min_pairs && bias_percent.abs() > tolerance * 100.0,
            }
        })
        .collect();
    out.sort_by(|a, b| a.site_id.cmp(&b.site_id));
    out
}
