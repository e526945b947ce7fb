//! A solved load case: deflection, shear, moment and reactions anywhere.

use nalgebra::{Matrix4, Vector4};

use super::NODE_TOL;
use super::beam::{Loc, Mesh};

#[derive(Debug, Clone, Copy)]
pub(super) struct InteriorLoad {
    pub(super) elem: usize,
    pub(super) s: f64,
    pub(super) p: f64,
}

/// Static response of a [`TrackModel`](super::TrackModel) to one set of loads.
#[derive(Debug, Clone)]
pub struct Solution {
    pub(super) mesh: Mesh,
    pub(super) ke: Matrix4<f64>,
    /// Nodal (w, θ), node by node.
    pub(super) u: Vec<f64>,
    /// Loads strictly inside elements; loads on nodes live only in `u`.
    pub(super) interior: Vec<InteriorLoad>,
}

impl Solution {
    fn element_dofs(&self, elem: usize) -> Vector4<f64> {
        let b = 2 * elem;
        Vector4::new(self.u[b], self.u[b + 1], self.u[b + 2], self.u[b + 3])
    }

    fn loads_in(&self, elem: usize) -> impl Iterator<Item = &InteriorLoad> {
        self.interior.iter().filter(move |l| l.elem == elem)
    }

    /// Forces and moments (F1, M1, F2, M2) the nodes apply to element `elem`,
    /// in DOF directions: k_e·u_e − f_e.
    fn end_forces(&self, elem: usize) -> Vector4<f64> {
        let mut f = Vector4::zeros();
        for l in self.loads_in(elem) {
            f += self.mesh.shape(l.s) * l.p;
        }
        self.ke * self.element_dofs(elem) - f
    }

    /// Rail deflection at `x`, m, positive downwards; NaN outside the
    /// modelled rail.
    pub fn deflection_m(&self, x: f64) -> f64 {
        match self.mesh.locate(x) {
            None => f64::NAN,
            Some(Loc::Node(i)) => self.u[2 * i],
            Some(Loc::Inside { elem, s }) => {
                let mut w = self.mesh.shape(s).dot(&self.element_dofs(elem));
                for l in self.loads_in(elem) {
                    w += l.p * self.mesh.clamped_green(s, l.s);
                }
                w
            }
        }
    }

    /// Vertical shear force at `x`, N: V = dM/dx, the net upward force on the
    /// rail left of `x` (support reactions minus loads).
    ///
    /// V jumps at a load and at a support; exactly there the mean of the two
    /// sides is returned, so gauge stations should lie clear of both. Zero
    /// outside the modelled rail.
    pub fn shear_n(&self, x: f64) -> f64 {
        match self.mesh.locate(x) {
            None => 0.0,
            Some(Loc::Node(i)) => {
                // Left limit: what the node applies to the right end of the
                // element on its left; right limit: minus what it applies to
                // the left end of the element on its right.
                let left = if i > 0 {
                    self.end_forces(i - 1)[2]
                } else {
                    0.0
                };
                let right = if i < self.mesh.n_el {
                    -self.end_forces(i)[0]
                } else {
                    0.0
                };
                0.5 * (left + right)
            }
            Some(Loc::Inside { elem, s }) => {
                let tol = NODE_TOL * self.mesh.le;
                let mut v = -self.end_forces(elem)[0];
                for l in self.loads_in(elem) {
                    if (l.s - s).abs() <= tol {
                        v -= 0.5 * l.p;
                    } else if l.s < s {
                        v -= l.p;
                    }
                }
                v
            }
        }
    }

    /// Bending moment at `x`, N·m, sagging positive. Zero outside the
    /// modelled rail.
    pub fn moment_nm(&self, x: f64) -> f64 {
        match self.mesh.locate(x) {
            None => 0.0,
            Some(Loc::Node(i)) => {
                // A sagging moment turns the left face of a cut in +θ and the
                // right face in −θ. M is continuous; averaging only evens out
                // rounding between the two elements.
                let left = if i > 0 {
                    -self.end_forces(i - 1)[3]
                } else {
                    0.0
                };
                let right = if i < self.mesh.n_el {
                    self.end_forces(i)[1]
                } else {
                    0.0
                };
                if i > 0 && i < self.mesh.n_el {
                    0.5 * (left + right)
                } else {
                    left + right
                }
            }
            Some(Loc::Inside { elem, s }) => {
                let f = self.end_forces(elem);
                let mut m = f[1] - f[0] * s;
                for l in self.loads_in(elem) {
                    if l.s < s {
                        m -= l.p * (s - l.s);
                    }
                }
                m
            }
        }
    }

    /// Upward force of each support on the rail, N, as `(sleeper x m, R N)`
    /// in sleeper order.
    pub fn support_reactions_n(&self) -> Vec<(f64, f64)> {
        let m = &self.mesh;
        (0..=m.n_el / m.epb)
            .map(|j| {
                let node = j * m.epb;
                (m.node_x(node), m.k_support * self.u[2 * node])
            })
            .collect()
    }
}
