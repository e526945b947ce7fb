//! Rail-accelerometer evidence of wheel flats: band-pass, envelope, and the
//! wheel's revolution.
//!
//! A flat strikes the rail once per revolution, every π·D of travel
//! (revolution frequency v/(π·D)). The accelerometer hears the impacts of the
//! wheel rolling over the stretch of rail around it; so that every point of
//! the circumference is heard once, a wheel's window is one revolution of
//! travel centred on the accelerometer, shortened where the next wheel of a
//! bogie could be nearer. The signal is band-passed in the frequency domain
//! (removing the quasi-static bending wave the moving loads draw, a few tens
//! of hertz, and the converter's top band), its envelope taken as the
//! magnitude of the analytic signal (Hilbert transform by FFT), and the
//! highest envelope in the window is the wheel's evidence.

use std::sync::Arc;

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

/// Pass band, Hz: above the quasi-static bending wave, below the
/// anti-alias corner (as a fraction of the sample rate).
pub const BAND_LOW_HZ: f64 = 60.0;
pub const BAND_HIGH_FRACTION: f64 = 0.45;
/// The window never reaches further than this from the accelerometer, m
/// (half the shortest bogie wheelbase the fleet uses, with margin).
pub const MAX_HALF_WINDOW_M: f64 = 0.9;
/// Filter run-in on either side of the window, s.
pub const PAD_S: f64 = 0.05;

/// A forward and an inverse FFT of one length.
type Plan = (usize, Arc<dyn Fft<f64>>, Arc<dyn Fft<f64>>);

/// Band-pass filter and envelope detector, with its FFT plans cached.
pub struct Envelope {
    planner: FftPlanner<f64>,
    plans: Vec<Plan>,
}

impl std::fmt::Debug for Envelope {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Envelope")
            .field("plans", &self.plans.len())
            .finish()
    }
}

impl Default for Envelope {
    fn default() -> Self {
        Self::new()
    }
}

impl Envelope {
    pub fn new() -> Envelope {
        Envelope {
            planner: FftPlanner::new(),
            plans: Vec::new(),
        }
    }

    fn plan(&mut self, n: usize) -> (Arc<dyn Fft<f64>>, Arc<dyn Fft<f64>>) {
        if let Some((_, f, i)) = self.plans.iter().find(|p| p.0 == n) {
            return (f.clone(), i.clone());
        }
        let f = self.planner.plan_fft_forward(n);
        let i = self.planner.plan_fft_inverse(n);
        if self.plans.len() > 16 {
            self.plans.remove(0);
        }
        self.plans.push((n, f.clone(), i.clone()));
        (f, i)
    }

    /// The envelope of `x` (sampled at `rate_hz`) band-passed to
    /// [`BAND_LOW_HZ`, `BAND_HIGH_FRACTION`·rate].
    pub fn envelope(&mut self, x: &[f64], rate_hz: f64) -> Vec<f64> {
        let n = x.len();
        if n < 8 {
            return vec![0.0; n];
        }
        // A power-of-two length (zero padded) keeps the plans few and fast.
        let m = n.next_power_of_two();
        let mean = x.iter().sum::<f64>() / n as f64;
        let mut buf: Vec<Complex<f64>> = x
            .iter()
            .map(|v| Complex::new(v - mean, 0.0))
            .chain(std::iter::repeat(Complex::new(0.0, 0.0)))
            .take(m)
            .collect();
        let (fwd, inv) = self.plan(m);
        fwd.process(&mut buf);
        let df = rate_hz / m as f64;
        let high = BAND_HIGH_FRACTION * rate_hz;
        for (k, c) in buf.iter_mut().enumerate() {
            // Analytic signal: positive frequencies doubled, negative ones
            // removed; outside the band, nothing.
            let f = k as f64 * df;
            let positive = k > 0 && k < m / 2;
            *c = if positive && f >= BAND_LOW_HZ && f <= high {
                *c * 2.0
            } else {
                Complex::new(0.0, 0.0)
            };
        }
        inv.process(&mut buf);
        let scale = 1.0 / m as f64;
        buf.iter().take(n).map(|c| c.norm() * scale).collect()
    }
}

/// Half the window, m, for a wheel of diameter `d_m`.
pub fn half_window_m(d_m: f64) -> f64 {
    (std::f64::consts::PI * d_m / 2.0).min(MAX_HALF_WINDOW_M)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn envelope_of_a_tone_burst_is_its_amplitude_and_slow_waves_are_removed() {
        let rate = 2000.0;
        let n = 2000;
        let x: Vec<f64> = (0..n)
            .map(|i| {
                let t = i as f64 / rate;
                // A 20 Hz bending wave of amplitude 30 and a 300 Hz burst of 100.
                let slow = 30.0 * (2.0 * std::f64::consts::PI * 20.0 * t).sin();
                let burst = if (0.4..0.6).contains(&t) {
                    100.0 * (2.0 * std::f64::consts::PI * 300.0 * t).sin()
                } else {
                    0.0
                };
                slow + burst
            })
            .collect();
        let env = Envelope::new().envelope(&x, rate);
        let mid = env[1000];
        assert!((mid - 100.0).abs() < 5.0, "burst envelope {mid}");
        let quiet = env[200..700].iter().copied().fold(0.0, f64::max);
        assert!(quiet < 5.0, "slow wave leaks {quiet}");
    }

    #[test]
    fn window_is_a_revolution_or_the_bogie_limit() {
        assert!((half_window_m(0.5) - std::f64::consts::PI * 0.25).abs() < 1e-12);
        assert_eq!(half_window_m(0.92), MAX_HALF_WINDOW_M);
    }
}
