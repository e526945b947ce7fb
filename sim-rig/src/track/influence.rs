//! Influence lines: a quantity tabulated against the position of a unit load.

use serde::{Deserialize, Serialize};

use super::{MAX_INFLUENCE_POINTS, Solution, TrackModel};

impl TrackModel {
    /// Tabulates `quantity` of the solution for a unit load at each grid position.
    fn influence(
        &self,
        from: f64,
        to: f64,
        dx: f64,
        quantity: impl Fn(&Solution) -> f64,
    ) -> InfluenceLine {
        let (lo, hi) = (from.min(to), from.max(to));
        if !(lo.is_finite() && hi.is_finite() && dx.is_finite() && dx > 0.0) {
            return InfluenceLine {
                x0_m: 0.0,
                dx_m: 0.0,
                values: Vec::new(),
            };
        }
        let span = hi - lo;
        let mut dx = dx;
        // The small allowance keeps `to` itself in the table when span/dx is
        // an integer up to rounding.
        let mut n = (span / dx + 1e-9).floor() as usize + 1;
        if n > MAX_INFLUENCE_POINTS {
            n = MAX_INFLUENCE_POINTS;
            dx = span / (n - 1) as f64;
        }
        let values = (0..n)
            .map(|k| quantity(&self.solve(&[(lo + k as f64 * dx, 1.0)])))
            .collect();
        InfluenceLine {
            x0_m: lo,
            dx_m: dx,
            values,
        }
    }

    /// Shear difference V(x_a) − V(x_b) per unit load (so a wheel inside the
    /// crib gives ≈ +1 × P), tabulated for load positions in [from, to] at
    /// step dx (m).
    ///
    /// With no sleeper between the stations, statics alone make this 1 for a
    /// load between them and 0 elsewhere; a load exactly on a station counts
    /// half (see [`Solution::shear_n`]). If `to < from` the range is taken
    /// the other way round; a non-finite range or `dx <= 0` gives an empty
    /// table, and a table that would exceed 200 000 points is tabulated at a
    /// coarser step (see [`InfluenceLine::dx_m`]).
    pub fn crib_shear_influence(
        &self,
        x_a: f64,
        x_b: f64,
        from: f64,
        to: f64,
        dx: f64,
    ) -> InfluenceLine {
        self.influence(from, to, dx, |s| s.shear_n(x_a) - s.shear_n(x_b))
    }

    /// Deflection at `x` (m per N, downwards) for a unit load, tabulated as in
    /// [`TrackModel::crib_shear_influence`].
    pub fn deflection_influence(&self, x: f64, from: f64, to: f64, dx: f64) -> InfluenceLine {
        self.influence(from, to, dx, |s| s.deflection_m(x))
    }

    /// Bending moment at `x` (N·m per N, sagging positive) for a unit load,
    /// tabulated as in [`TrackModel::crib_shear_influence`].
    pub fn moment_influence(&self, x: f64, from: f64, to: f64, dx: f64) -> InfluenceLine {
        self.influence(from, to, dx, |s| s.moment_nm(x))
    }
}

/// Influence line of a quantity for a unit (1 N) moving load, tabulated on a
/// fine grid of load positions and linearly interpolated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InfluenceLine {
    /// Load position of `values[0]`, m.
    pub x0_m: f64,
    /// Step between load positions, m.
    pub dx_m: f64,
    /// Quantity per newton of load at `x0_m + k·dx_m`.
    pub values: Vec<f64>,
}

impl InfluenceLine {
    /// The quantity per newton for a load at `load_x` (m), interpolated
    /// linearly; 0 outside the table (or for a non-finite position).
    pub fn at(&self, load_x: f64) -> f64 {
        let n = self.values.len();
        if n == 0 || !load_x.is_finite() {
            return 0.0;
        }
        if n == 1 || self.dx_m.is_nan() || self.dx_m <= 0.0 {
            return if (load_x - self.x0_m).abs() <= 1e-12 {
                self.values[0]
            } else {
                0.0
            };
        }
        let last = (n - 1) as f64;
        let t = (load_x - self.x0_m) / self.dx_m;
        if !(-1e-9..=last + 1e-9).contains(&t) {
            return 0.0;
        }
        let t = t.clamp(0.0, last);
        let i = (t.floor() as usize).min(n - 2);
        let frac = t - i as f64;
        self.values[i] * (1.0 - frac) + self.values[i + 1] * frac
    }
}
