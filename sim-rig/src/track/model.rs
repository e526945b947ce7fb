//! The track model: assembly, factorisation and static load cases.

use nalgebra::Matrix4;

use super::beam::{BandCholesky, Loc, Mesh};
use super::solution::{InteriorLoad, Solution};
use super::{BW, MAX_ELEMENTS, TrackError, TrackParams};

/// The rail on its sleepers, with the stiffness matrix factorised, ready to
/// solve any number of static load cases.
#[derive(Debug, Clone)]
pub struct TrackModel {
    params: TrackParams,
    mesh: Mesh,
    ke: Matrix4<f64>,
    chol: BandCholesky,
}

fn check_positive(name: &'static str, value: f64) -> Result<(), TrackError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(TrackError::InvalidParameter { name, value })
    }
}

impl TrackModel {
    /// Validates the parameters, assembles the stiffness matrix and factorises it.
    pub fn new(p: TrackParams) -> Result<TrackModel, TrackError> {
        let r = &p.rail;
        check_positive("rail.e_pa", r.e_pa)?;
        check_positive("rail.g_pa", r.g_pa)?;
        check_positive("rail.i_m4", r.i_m4)?;
        check_positive("rail.iz_m4", r.iz_m4)?;
        check_positive("rail.web_m", r.web_m)?;
        check_positive("rail.q_na_m3", r.q_na_m3)?;
        check_positive("rail.mass_kg_m", r.mass_kg_m)?;
        check_positive("rail.height_m", r.height_m)?;
        check_positive("sleeper_spacing_m", p.sleeper_spacing_m)?;
        check_positive("pad_stiffness_n_m", p.pad_stiffness_n_m)?;
        check_positive("ballast_stiffness_n_m", p.ballast_stiffness_n_m)?;
        if !p.first_sleeper_x_m.is_finite() {
            return Err(TrackError::InvalidParameter {
                name: "first_sleeper_x_m",
                value: p.first_sleeper_x_m,
            });
        }
        if p.sleepers < 2 {
            return Err(TrackError::TooFewSleepers(p.sleepers));
        }
        if p.elements_per_bay < 4 {
            return Err(TrackError::TooFewElementsPerBay(p.elements_per_bay));
        }
        let n_el = (p.sleepers - 1)
            .checked_mul(p.elements_per_bay)
            .filter(|&n| n <= MAX_ELEMENTS)
            .ok_or(TrackError::TooManyElements)?;
        let k_support = p.support_stiffness_n_m();
        check_positive("support stiffness", k_support)?;
        let le = p.sleeper_spacing_m / p.elements_per_bay as f64;
        check_positive("element length", le)?;

        let mesh = Mesh {
            x0: p.first_sleeper_x_m,
            le,
            n_el,
            epb: p.elements_per_bay,
            ei: r.e_pa * r.i_m4,
            k_support,
        };
        let ke = mesh.element_stiffness();
        let mut band = vec![[0.0; BW + 1]; 2 * mesh.n_nodes()];
        for e in 0..n_el {
            let base = 2 * e;
            for row in 0..4 {
                for col in 0..=row {
                    band[base + row][row - col] += ke[(row, col)];
                }
            }
        }
        for j in 0..p.sleepers {
            band[2 * j * mesh.epb][0] += k_support;
        }
        let chol = BandCholesky::factor(band).ok_or(TrackError::Singular)?;
        Ok(TrackModel {
            params: p,
            mesh,
            ke,
            chol,
        })
    }

    /// The parameters the model was built from.
    pub fn params(&self) -> &TrackParams {
        &self.params
    }

    /// Positions of the sleepers (supports), m, in order.
    pub fn sleeper_positions_m(&self) -> Vec<f64> {
        (0..self.params.sleepers)
            .map(|j| self.mesh.node_x(j * self.mesh.epb))
            .collect()
    }

    /// Static response to point loads `(x m, P N)`, P positive downwards.
    ///
    /// Loads outside the modelled rail (beyond its free ends) and loads with a
    /// non-finite position or magnitude are ignored.
    pub fn solve(&self, loads: &[(f64, f64)]) -> Solution {
        let mesh = self.mesh;
        let mut u = vec![0.0; 2 * mesh.n_nodes()];
        let mut interior = Vec::new();
        for &(x, p) in loads {
            if !p.is_finite() {
                continue;
            }
            match mesh.locate(x) {
                None => {}
                Some(Loc::Node(i)) => u[2 * i] += p,
                Some(Loc::Inside { elem, s }) => {
                    let f = mesh.shape(s) * p;
                    for (k, fk) in f.iter().enumerate() {
                        u[2 * elem + k] += fk;
                    }
                    interior.push(InteriorLoad { elem, s, p });
                }
            }
        }
        self.chol.solve_in_place(&mut u);
        Solution {
            mesh,
            ke: self.ke,
            u,
            interior,
        }
    }
}
