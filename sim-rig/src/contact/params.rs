//! Wheel, contact and track parameters, and the closed forms they give.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

use super::ContactError;

/// Wheel, contact and track parameters. [`Default`] gives a 20 t-axle
/// freight wheel on the classic P2 track.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContactParams {
    /// Wheel (rolling circle) diameter, m. Default 0.92.
    pub wheel_diameter_m: f64,
    /// Unsprung mass per wheel, kg. Default 750.
    pub unsprung_kg: f64,
    /// Total static wheel load, N: the contact force at rest, including the
    /// unsprung mass's weight. Default 100 000.
    pub static_load_n: f64,
    /// Hertz contact constant `C_H` in `F = C_H·δ^1.5`, N/m^1.5.
    /// Default 9.4·10¹⁰.
    pub hertz_n_m15: f64,
    /// Equivalent track mass, kg. Default 245.
    pub track_mass_kg: f64,
    /// Equivalent track stiffness, N/m. Default 150·10⁶.
    pub track_stiffness_n_m: f64,
    /// Equivalent track damping, N·s/m (zero allowed). Default 55·10³.
    pub track_damping_ns_m: f64,
    /// Largest integration step, s. Default 5·10⁻⁶.
    pub step_s: f64,
}

impl Default for ContactParams {
    fn default() -> Self {
        ContactParams {
            wheel_diameter_m: 0.92,
            unsprung_kg: 750.0,
            static_load_n: 100e3,
            hertz_n_m15: 9.4e10,
            track_mass_kg: 245.0,
            track_stiffness_n_m: 150e6,
            track_damping_ns_m: 55e3,
            step_s: 5e-6,
        }
    }
}

impl ContactParams {
    /// Checks every parameter: all finite, all positive except the damping
    /// (which may be zero), and the step fine enough to resolve the contact
    /// mode (at most a tenth of a radian of it at the static load).
    pub fn validate(&self) -> Result<(), ContactError> {
        let positive = [
            ("wheel_diameter_m", self.wheel_diameter_m),
            ("unsprung_kg", self.unsprung_kg),
            ("static_load_n", self.static_load_n),
            ("hertz_n_m15", self.hertz_n_m15),
            ("track_mass_kg", self.track_mass_kg),
            ("track_stiffness_n_m", self.track_stiffness_n_m),
            ("step_s", self.step_s),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(ContactError::invalid(
                    name,
                    value,
                    "must be positive and finite",
                ));
            }
        }
        if !(self.track_damping_ns_m.is_finite() && self.track_damping_ns_m >= 0.0) {
            return Err(ContactError::invalid(
                "track_damping_ns_m",
                self.track_damping_ns_m,
                "must be zero or positive and finite",
            ));
        }
        let limit_s = self.step_limit_s();
        if self.step_s > limit_s {
            return Err(ContactError::StepTooCoarse {
                step_s: self.step_s,
                limit_s,
            });
        }
        Ok(())
    }

    /// Hertz compression at the static load, m.
    pub fn static_compression_m(&self) -> f64 {
        (self.static_load_n / self.hertz_n_m15).powf(2.0 / 3.0)
    }

    /// Contact stiffness linearised at the static load, N/m
    /// (`1.5·C_H·δ0^0.5`).
    pub fn contact_stiffness_n_m(&self) -> f64 {
        1.5 * self.hertz_n_m15 * self.static_compression_m().sqrt()
    }

    /// Natural frequency of the P1 (contact) mode linearised at the static
    /// load, Hz.
    pub fn p1_frequency_hz(&self) -> f64 {
        self.p1_omega() / (2.0 * PI)
    }

    /// Natural frequency of the P2 mode (both masses on the track spring),
    /// Hz.
    pub fn p2_frequency_hz(&self) -> f64 {
        (self.track_stiffness_n_m / (self.unsprung_kg + self.track_mass_kg)).sqrt() / (2.0 * PI)
    }

    fn p1_omega(&self) -> f64 {
        (self.contact_stiffness_n_m() * (1.0 / self.unsprung_kg + 1.0 / self.track_mass_kg)).sqrt()
    }

    /// Largest accepted step: a tenth of a radian of the faster of the
    /// contact mode and the track mass on its spring.
    fn step_limit_s(&self) -> f64 {
        let w_track = (self.track_stiffness_n_m / self.track_mass_kg).sqrt();
        let w = self.p1_omega().max(w_track);
        0.1 / w
    }
}

/// Wheel-lift (critical) speed, m/s: `√(a·R)` with `a = P0/m_u`
/// (= `g + (P0 − m_u·g)/m_u`: gravity plus the sprung load, per unit
/// unsprung mass — see the module docs for the load convention). Below it
/// the wheel can follow a flat, whose path has the wheel's own curvature
/// `1/R`; above it the wheel leaves the rail. ≈ 7.8 m/s (28 km/h) for the
/// defaults. Returns NaN for non-positive mass or diameter.
pub fn critical_speed_mps(params: &ContactParams) -> f64 {
    if !(params.unsprung_kg > 0.0 && params.wheel_diameter_m > 0.0 && params.static_load_n >= 0.0) {
        return f64::NAN;
    }
    let a = params.static_load_n / params.unsprung_kg;
    (a * params.wheel_diameter_m / 2.0).sqrt()
}

/// Jenkins et al. (1974) closed-form P2 force, N, for a wheel crossing a
/// dip whose total angle (the change of slope of the wheel path) is
/// `dip_angle_rad` ("2α") at `speed_mps`:
///
/// `P2 = P0 + 2α·v·√(m_u/(m_u+m_t))·(1 − c_t·π/(4·√(k_t·(m_u+m_t))))·√(k_t·m_u)`
///
/// The formula assumes the wheel stays on the rail, and a dip in the track:
/// for an irregularity between wheel and rail (a flat, or the paths given
/// to this module's simulation) the increment above `P0` is smaller by
/// `m_u/(m_u+m_t)`, as the track mass takes only that share of the
/// velocity change.
pub fn p2_estimate_n(params: &ContactParams, dip_angle_rad: f64, speed_mps: f64) -> f64 {
    let mu = params.unsprung_kg;
    let mt = params.track_mass_kg;
    let kt = params.track_stiffness_n_m;
    let ct = params.track_damping_ns_m;
    let damping = 1.0 - ct * PI / (4.0 * (kt * (mu + mt)).sqrt());
    params.static_load_n
        + dip_angle_rad * speed_mps * (mu / (mu + mt)).sqrt() * damping * (kt * mu).sqrt()
}
