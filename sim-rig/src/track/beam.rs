//! The beam mesh: Hermite elements and the banded Cholesky factor.

use nalgebra::{Matrix4, Vector4};

use super::{BW, NODE_TOL};

/// Geometry and stiffness the evaluation of a solution needs.
#[derive(Debug, Clone, Copy)]
pub(super) struct Mesh {
    pub(super) x0: f64,
    /// Element length, m.
    pub(super) le: f64,
    pub(super) n_el: usize,
    pub(super) epb: usize,
    pub(super) ei: f64,
    pub(super) k_support: f64,
}

#[derive(Debug, Clone, Copy)]
pub(super) enum Loc {
    Node(usize),
    /// Strictly inside element `elem`, at local coordinate `s` (m).
    Inside {
        elem: usize,
        s: f64,
    },
}

impl Mesh {
    pub(super) fn n_nodes(&self) -> usize {
        self.n_el + 1
    }

    pub(super) fn node_x(&self, i: usize) -> f64 {
        self.x0 + i as f64 * self.le
    }

    pub(super) fn locate(&self, x: f64) -> Option<Loc> {
        if !x.is_finite() {
            return None;
        }
        let t = (x - self.x0) / self.le;
        let n_el = self.n_el as f64;
        if !(-NODE_TOL..=n_el + NODE_TOL).contains(&t) {
            return None;
        }
        let nearest = t.round();
        if (t - nearest).abs() <= NODE_TOL {
            return Some(Loc::Node((nearest.max(0.0) as usize).min(self.n_el)));
        }
        let elem = (t.floor().max(0.0) as usize).min(self.n_el - 1);
        Some(Loc::Inside {
            elem,
            s: (t - elem as f64) * self.le,
        })
    }

    /// Hermite shape functions for (w1, θ1, w2, θ2) at local coordinate `s`;
    /// also the consistent nodal load vector of a unit point load at `s`.
    pub(super) fn shape(&self, s: f64) -> Vector4<f64> {
        let l = self.le;
        let xi = s / l;
        let xi2 = xi * xi;
        let xi3 = xi2 * xi;
        Vector4::new(
            1.0 - 3.0 * xi2 + 2.0 * xi3,
            l * (xi - 2.0 * xi2 + xi3),
            3.0 * xi2 - 2.0 * xi3,
            l * (xi3 - xi2),
        )
    }

    /// Deflection at `s` of an element clamped at both ends under a unit load
    /// at `a`. Added to the Hermite interpolation of the nodal values it makes
    /// the deflection inside a loaded element exact.
    pub(super) fn clamped_green(&self, s: f64, a: f64) -> f64 {
        let l = self.le;
        // Mirror so that the evaluation point is left of the load.
        let (s, a) = if s <= a { (s, a) } else { (l - s, l - a) };
        let b = l - a;
        b * b * s * s * (3.0 * a * l - (3.0 * a + b) * s) / (6.0 * self.ei * l * l * l)
    }

    #[rustfmt::skip]
    pub(super) fn element_stiffness(&self) -> Matrix4<f64> {
        let l = self.le;
        let c = self.ei / (l * l * l);
        let l2 = l * l;
        Matrix4::new(
            12.0,     6.0 * l,  -12.0,     6.0 * l,
            6.0 * l,  4.0 * l2, -6.0 * l,  2.0 * l2,
            -12.0,    -6.0 * l, 12.0,      -6.0 * l,
            6.0 * l,  2.0 * l2, -6.0 * l,  4.0 * l2,
        ) * c
    }
}

/// Cholesky factor of a symmetric positive definite band matrix, stored by
/// rows as `l[i][d] = L[i][i - d]` for `d = 0..=BW`.
#[derive(Debug, Clone)]
pub(super) struct BandCholesky {
    l: Vec<[f64; BW + 1]>,
}

impl BandCholesky {
    /// Factorises the band matrix given in the same storage (lower triangle).
    pub(super) fn factor(mut a: Vec<[f64; BW + 1]>) -> Option<Self> {
        let n = a.len();
        for i in 0..n {
            let k_lo = i.saturating_sub(BW);
            for d in (0..=i.min(BW)).rev() {
                let j = i - d;
                let mut sum = a[i][d];
                for k in k_lo..j {
                    sum -= a[i][i - k] * a[j][j - k];
                }
                if d == 0 {
                    if !(sum > 0.0 && sum.is_finite()) {
                        return None;
                    }
                    a[i][0] = sum.sqrt();
                } else {
                    a[i][d] = sum / a[j][0];
                }
            }
        }
        Some(Self { l: a })
    }

    pub(super) fn solve_in_place(&self, b: &mut [f64]) {
        let n = self.l.len();
        // L y = b, then Lᵀ x = y, both in place.
        for i in 0..n {
            let s: f64 = (i.saturating_sub(BW)..i)
                .map(|k| self.l[i][i - k] * b[k])
                .sum();
            b[i] = (b[i] - s) / self.l[i][0];
        }
        for i in (0..n).rev() {
            let s: f64 = ((i + 1)..(i + BW + 1).min(n))
                .map(|k| self.l[k][k - i] * b[k])
                .sum();
            b[i] = (b[i] - s) / self.l[i][0];
        }
    }
}
