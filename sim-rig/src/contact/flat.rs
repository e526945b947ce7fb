//! The geometry of a flat on the tread: its depth and radial deficit.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

use super::ContactError;

/// The shape of a wheel flat.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FlatShape {
    /// Freshly skidded: a straight chord with sharp edges.
    Fresh,
    /// Rounded by running: a raised-cosine hollow, half as deep as a fresh
    /// flat of the same nominal length.
    Worn,
}

/// One flat on a wheel tread.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Flat {
    /// Nominal length along the tread, m (the chord length of a fresh flat).
    /// Must be positive and at most a quarter of the wheel diameter.
    pub length_m: f64,
    /// Fresh (sharp) or worn (rounded).
    pub shape: FlatShape,
    /// Wheel angle of the flat centre, rad: the centre is at the contact
    /// when the wheel has turned by this angle (mod 2π) since t = 0, i.e.
    /// after `angle_rad · D/2` m of travel.
    #[serde(default)]
    pub angle_rad: f64,
}

impl Flat {
    /// Depth of the flat at its centre, m, on a wheel of `wheel_diameter_m`:
    /// the chord's sagitta `R − √(R² − L²/4)` (≈ `L²/(4D)`) for a fresh flat,
    /// `L²/(8D)` (= `L²/(16R)`) for a worn one.
    pub fn depth_m(&self, wheel_diameter_m: f64) -> f64 {
        let r = wheel_diameter_m / 2.0;
        let l = self.length_m;
        match self.shape {
            FlatShape::Fresh => {
                let half = l / 2.0;
                // r − √(r² − half²), written without cancellation.
                half * half / (r + (r * r - half * half).max(0.0).sqrt())
            }
            FlatShape::Worn => l * l / (16.0 * r),
        }
    }

    /// Radial deficit of the tread, m (how far it lies inside the nominal
    /// circle), at the point that is in contact when the wheel has rolled
    /// `rolling_distance_m` metres since t = 0. Zero away from the flat;
    /// periodic in the circumference `π·D`.
    ///
    /// This is the tread geometry (what a profile gauge would read), not
    /// the path of the wheel centre: see [`ContactPath`](super::ContactPath).
    pub fn profile_m(&self, rolling_distance_m: f64, wheel_diameter_m: f64) -> f64 {
        let r = wheel_diameter_m / 2.0;
        let circ = PI * wheel_diameter_m;
        let x = wrap_centred(
            rolling_distance_m - self.centre_arc_m(wheel_diameter_m),
            circ,
        );
        match self.shape {
            FlatShape::Fresh => {
                // The chord lies at distance r·cos γ from the centre; along a
                // ray at angle ψ from the flat centre it is reached at
                // r·cos γ / cos ψ.
                let gamma = self.half_angle_rad(wheel_diameter_m);
                let psi = x / r;
                if psi.abs() >= gamma {
                    0.0
                } else {
                    (r - r * gamma.cos() / psi.cos()).max(0.0)
                }
            }
            FlatShape::Worn => {
                if x.abs() >= self.length_m / 2.0 {
                    return 0.0;
                }
                let d = self.depth_m(wheel_diameter_m);
                0.5 * d * (1.0 + (2.0 * PI * x / self.length_m).cos())
            }
        }
    }

    /// Arc position of the flat centre on the tread, m, in [0, π·D).
    pub(super) fn centre_arc_m(&self, wheel_diameter_m: f64) -> f64 {
        self.angle_rad.rem_euclid(2.0 * PI) * wheel_diameter_m / 2.0
    }

    /// Half-angle the flat subtends at the wheel centre, rad.
    pub(super) fn half_angle_rad(&self, wheel_diameter_m: f64) -> f64 {
        (self.length_m / wheel_diameter_m).clamp(-1.0, 1.0).asin()
    }

    pub(super) fn validate(&self, wheel_diameter_m: f64) -> Result<(), ContactError> {
        if !(self.length_m.is_finite() && self.length_m > 0.0) {
            return Err(ContactError::invalid(
                "flat.length_m",
                self.length_m,
                "must be positive",
            ));
        }
        if self.length_m > wheel_diameter_m / 4.0 {
            return Err(ContactError::invalid(
                "flat.length_m",
                self.length_m,
                "must be at most a quarter of the wheel diameter",
            ));
        }
        if !self.angle_rad.is_finite() {
            return Err(ContactError::invalid(
                "flat.angle_rad",
                self.angle_rad,
                "must be finite",
            ));
        }
        Ok(())
    }
}

/// Wraps `x` into [−period/2, period/2).
pub(super) fn wrap_centred(x: f64, period: f64) -> f64 {
    (x + period / 2.0).rem_euclid(period) - period / 2.0
}
