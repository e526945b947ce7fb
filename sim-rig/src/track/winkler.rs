//! Continuous (Winkler) beam-on-elastic-foundation closed forms for a single
//! point load on an infinite rail, for comparison and tests.
//!
//! Arguments: `p` load, N (downwards positive); `k` foundation modulus per
//! rail, N/m²; `e` Young's modulus, Pa; `i` second moment of area, m⁴; `x`
//! signed distance from the load, m. Signs follow the module conventions.

/// Characteristic wavenumber β = (k / 4EI)^¼, 1/m.
pub fn beta(k_n_m2: f64, e: f64, i: f64) -> f64 {
    (k_n_m2 / (4.0 * e * i)).powf(0.25)
}

/// Deflection, m: Pβ/(2k) · e^(−β|x|) (cos β|x| + sin β|x|).
pub fn deflection(p: f64, k: f64, e: f64, i: f64, x: f64) -> f64 {
    let b = beta(k, e, i);
    let z = b * x.abs();
    p * b / (2.0 * k) * (-z).exp() * (z.cos() + z.sin())
}

/// Bending moment, N·m, sagging positive: P/(4β) · e^(−β|x|) (cos β|x| − sin β|x|).
pub fn moment(p: f64, k: f64, e: f64, i: f64, x: f64) -> f64 {
    let b = beta(k, e, i);
    let z = b * x.abs();
    p / (4.0 * b) * (-z).exp() * (z.cos() - z.sin())
}

/// Shear force V = dM/dx, N: −sign(x) · P/2 · e^(−β|x|) cos β|x|; 0 at
/// the load itself (mean of the two sides).
pub fn shear(p: f64, k: f64, e: f64, i: f64, x: f64) -> f64 {
    if x == 0.0 {
        return 0.0;
    }
    let z = beta(k, e, i) * x.abs();
    -x.signum() * p / 2.0 * (-z).exp() * z.cos()
}
