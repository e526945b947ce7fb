//! The contact path: where a rigid wheel's centre sits over its flats.

use std::f64::consts::PI;

use super::ContactError;
use super::flat::{Flat, FlatShape, wrap_centred};

/// The path of the wheel centre over the flats of one wheel: for each
/// rolling distance, how far below its nominal height the centre of a rigid
/// wheel on a straight rigid rail sits, m. Periodic in `π·D`.
///
/// Found as `R − max_ψ ρ(ψ)·cos(ψ − θ)`, where `ρ(ψ)` is the tread radius
/// at wheel angle `ψ` (the nominal radius less the flats' radial deficit)
/// and `θ` the wheel angle at the contact: the lowest-reaching point of the
/// tread carries the wheel. Evaluated exactly (to ~1e-13 m) on each call;
/// away from the flats it is zero at once.
#[derive(Debug, Clone, PartialEq)]
pub struct ContactPath {
    wheel_diameter_m: f64,
    flats: Vec<Flat>,
    /// Arc positions of the flats' centres on the tread, m, and their arc
    /// half-lengths, m: outside these the tread is round.
    windows: Vec<(f64, f64)>,
    /// Wheel angles of the sharp corners of fresh flats, rad: the highest
    /// reach may sit exactly on one, which a search would only approach.
    corners: Vec<f64>,
}

impl ContactPath {
    /// The path for `flats` on a wheel of `wheel_diameter_m`.
    pub fn new(flats: &[Flat], wheel_diameter_m: f64) -> Result<Self, ContactError> {
        if !(wheel_diameter_m.is_finite() && wheel_diameter_m > 0.0) {
            return Err(ContactError::invalid(
                "wheel_diameter_m",
                wheel_diameter_m,
                "must be positive and finite",
            ));
        }
        for f in flats {
            f.validate(wheel_diameter_m)?;
        }
        let r = wheel_diameter_m / 2.0;
        let windows = flats
            .iter()
            .map(|f| {
                let half = match f.shape {
                    FlatShape::Fresh => r * f.half_angle_rad(wheel_diameter_m),
                    FlatShape::Worn => f.length_m / 2.0,
                };
                (f.centre_arc_m(wheel_diameter_m), half)
            })
            .collect();
        let corners = flats
            .iter()
            .filter(|f| f.shape == FlatShape::Fresh)
            .flat_map(|f| {
                let c = f.centre_arc_m(wheel_diameter_m) / r;
                let g = f.half_angle_rad(wheel_diameter_m);
                [c - g, c + g]
            })
            .collect();
        Ok(ContactPath {
            wheel_diameter_m,
            flats: flats.to_vec(),
            windows,
            corners,
        })
    }

    /// Drop of the wheel centre, m (≥ 0), when the wheel has rolled
    /// `rolling_distance_m` metres since t = 0.
    pub fn drop_m(&self, rolling_distance_m: f64) -> f64 {
        let d = self.wheel_diameter_m;
        let circ = PI * d;
        let on_flat = self
            .windows
            .iter()
            .any(|&(c, half)| wrap_centred(rolling_distance_m - c, circ).abs() < half);
        if !on_flat {
            return 0.0; // round tread: the point below the centre carries it
        }
        let r = d / 2.0;
        let rho = |psi: f64| {
            r - self
                .flats
                .iter()
                .map(|f| f.profile_m(psi * r, d))
                .fold(0.0_f64, f64::max)
        };
        let theta = rolling_distance_m.rem_euclid(circ) / r;
        let rho0 = rho(theta);
        if rho0 >= r {
            return 0.0;
        }
        (r - reach(&rho, &self.corners, theta, rho0, r, 2.0 * PI)).max(0.0)
    }

    /// Deepest drop of the wheel centre anywhere on the tread, m (searched
    /// over each flat at its centre and at 10 µm spacing).
    pub fn max_drop_m(&self) -> f64 {
        let mut best = 0.0_f64;
        for &(c, half) in &self.windows {
            best = best.max(self.drop_m(c));
            let n = (2.0 * half / 10e-6).ceil().max(2.0) as usize;
            for k in 0..=n {
                let s = c - half + 2.0 * half * k as f64 / n as f64;
                best = best.max(self.drop_m(s));
            }
        }
        best
    }
}

/// The furthest reach of the tread below the centre in the direction
/// `theta`: `max_ψ ρ(ψ)·cos(ψ − θ)`. Only angles with `r·cos(ψ − θ) ≥ ρ(θ)`
/// can beat the point straight below, which bounds the search; a grid finds
/// the best region, a golden-section search polishes it, and the corners
/// are tried as they are.
fn reach(
    rho: &dyn Fn(f64) -> f64,
    corners: &[f64],
    theta: f64,
    rho0: f64,
    r: f64,
    turn: f64,
) -> f64 {
    const GRID: usize = 64;
    let f = |psi: f64| rho(psi) * (psi - theta).cos();
    let w = (rho0 / r).clamp(-1.0, 1.0).acos() * 1.001 + 1e-12;
    let step = 2.0 * w / GRID as f64;
    let mut best = rho0;
    let mut best_psi = theta;
    for k in 0..=GRID {
        let psi = theta - w + k as f64 * step;
        let v = f(psi);
        if v > best {
            best = v;
            best_psi = psi;
        }
    }
    // Golden-section refinement within one grid cell either side.
    let (mut a, mut b) = (best_psi - step, best_psi + step);
    let g = (5.0_f64.sqrt() - 1.0) / 2.0;
    let mut c = b - g * (b - a);
    let mut d = a + g * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..60 {
        if fc > fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = f(d);
        }
    }
    best = best.max(fc).max(fd);
    for &corner in corners {
        // The corner nearest θ in wheel angle (corners are known mod 2π).
        let k = ((theta - corner) / turn).round();
        let psi = corner + k * turn;
        if (psi - theta).abs() <= w {
            best = best.max(f(psi));
        }
    }
    best.min(r)
}
