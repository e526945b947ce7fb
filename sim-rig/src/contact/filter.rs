//! The bridges' bandwidth: a zero-phase low-pass filter.

use std::f64::consts::PI;

/// Zero-phase low-pass filter of `force` (sampled at `rate_hz`) with a −3 dB
/// point at `cutoff_hz`: a second-order Butterworth biquad run forwards and
/// then backwards (so fourth-order roll-off, no delay), designed so that the
/// two passes together are −3 dB at the cutoff. Both passes start from the
/// steady state of their first sample, so a signal that starts and ends at
/// rest has no edge transients.
///
/// As a bridge would report a wheel's force: use
/// [`CRIB_BRIDGE_BANDWIDTH_HZ`](super::CRIB_BRIDGE_BANDWIDTH_HZ) for a crib
/// bridge, [`P2_BANDWIDTH_HZ`](super::P2_BANDWIDTH_HZ) for the P2 force.
/// Returns the input unchanged if the rate or cutoff is not positive and
/// finite, or the cutoff is at or above the Nyquist frequency (nothing to
/// remove).
pub fn low_pass(force: &[f64], rate_hz: f64, cutoff_hz: f64) -> Vec<f64> {
    let mut out = force.to_vec();
    if !(rate_hz.is_finite() && cutoff_hz.is_finite() && rate_hz > 0.0 && cutoff_hz > 0.0)
        || cutoff_hz >= rate_hz / 2.0
        || out.is_empty()
    {
        return out;
    }
    // One pass has |H|² = 1/(1 + (tan(πf/fs)/K)⁴); two passes are −3 dB
    // where that is 1/√2, i.e. (tan(πfc/fs)/K)⁴ = √2 − 1.
    let k = (PI * cutoff_hz / rate_hz).tan() / (2.0_f64.sqrt() - 1.0).powf(0.25);
    let norm = 1.0 / (1.0 + 2.0_f64.sqrt() * k + k * k);
    let b0 = k * k * norm;
    let b1 = 2.0 * b0;
    let b2 = b0;
    let a1 = 2.0 * (k * k - 1.0) * norm;
    let a2 = (1.0 - 2.0_f64.sqrt() * k + k * k) * norm;
    let pass = |x: &mut dyn Iterator<Item = &mut f64>| {
        let mut state: Option<(f64, f64)> = None;
        for v in x {
            let xin = *v;
            // Transposed direct form II, started at the steady state of xin.
            let (z1, z2) = state.unwrap_or(((b1 - a1 + b2 - a2) * xin, (b2 - a2) * xin));
            let y = b0 * xin + z1;
            state = Some((b1 * xin - a1 * y + z2, b2 * xin - a2 * y));
            *v = y;
        }
    };
    pass(&mut out.iter_mut());
    pass(&mut out.iter_mut().rev());
    out
}
