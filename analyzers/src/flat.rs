//! Wheel flats: the impact a wheel's dynamic peak stands for on the crib
//! bridges, and the rail accelerometers' evidence of it (`accel` has the
//! signal processing).

use wayside_types::config::Thresholds;
use wayside_types::payload::{DetectorEvent, ResultMessage, wheel_flags};

use crate::accel;
use crate::layout::Layout;
use crate::measure::AxleInput;

/// The impact increment ΔP = peak − P and the dynamic ratio peak / P of a
/// wheel of load `load` kN and dynamic peak `peak` kN at `v` m/s; invalid
/// (NaN) below the flat's minimum speed or for an unloaded wheel.
pub(crate) fn impact(peak: f64, load: f64, v: f64, th: &Thresholds) -> (f32, f32) {
    if v * 3.6 >= th.flat_min_speed_kmh && load > 1.0 {
        ((peak - load) as f32, (peak / load) as f32)
    } else {
        (f32::NAN, f32::NAN)
    }
}

/// The rail accelerometers' impact evidence on the wheel nearest them
/// (`accel_peak_mps2`, and `ACCEL_IMPACT` above the limit), where all of
/// its window is in; nothing below the flat's minimum speed.
pub(crate) fn measure(input: &AxleInput<'_>, r: &mut ResultMessage) {
    let (layout, ev, v) = (input.layout, input.ev, input.v);
    if v * 3.6 >= layout.th.flat_min_speed_kmh {
        let reach = accel::half_window_m(layout.wheel_diameter_m);
        for a in &layout.accels {
            let (Some(ta), Some(tb), Some(ring)) = (
                layout.time_at(ev, a.x_m - reach),
                layout.time_at(ev, a.x_m + reach),
                input.rings[a.site_index].as_ref(),
            ) else {
                continue;
            };
            let (t0, t1) = (ta.min(tb), ta.max(tb));
            let pad = (accel::PAD_S * 1e9) as i64;
            if ring.end_t() < t1 + pad {
                // Not all in yet: judged with the corrected axle at the
                // pass end.
                continue;
            }
            let samples = ring.window_t(t0 - pad, t1 + pad);
            if samples.len() < 16 {
                continue;
            }
            let values: Vec<f64> = samples.iter().map(|s| s.1).collect();
            let env = input.envelope.borrow_mut().envelope(&values, a.rate_hz);
            let peak = samples
                .iter()
                .zip(&env)
                .filter(|((t, _), _)| (t0..=t1).contains(t))
                .map(|(_, e)| *e)
                .fold(f64::NAN, f64::max);
            let w = &mut r.wheels[a.rail.index()];
            w.accel_peak_mps2 = peak as f32;
            if peak >= layout.th.flat_rail_acceleration_mps2 {
                w.flags |= wheel_flags::ACCEL_IMPACT;
            }
        }
    }
}

/// Time until which the accelerometers' samples for an axle must be in.
pub(crate) fn needs_until(layout: &Layout, ev: &DetectorEvent) -> i64 {
    let reach = accel::half_window_m(layout.wheel_diameter_m);
    layout
        .accels
        .iter()
        .filter_map(|a| {
            let t1 = layout.time_at(ev, a.x_m - reach)?;
            let t2 = layout.time_at(ev, a.x_m + reach)?;
            Some(t1.max(t2) + (accel::PAD_S * 1e9) as i64)
        })
        .max()
        .unwrap_or(i64::MIN)
}

/// An impact the accelerometer heard belongs to the wheel nearest it: a
/// wheel of a pass's `axles` whose neighbour on the same rail heard far
/// more was hearing the neighbour, and loses its `ACCEL_IMPACT`.
pub(crate) fn attribute_impacts(axles: &mut [ResultMessage]) {
    for k in 0..axles.len() {
        for rail in 0..2 {
            let own = axles[k].wheels[rail].accel_peak_mps2;
            let louder = [k.wrapping_sub(1), k + 1].into_iter().any(|j| {
                axles
                    .get(j)
                    .is_some_and(|n| n.wheels[rail].accel_peak_mps2 > 2.0 * own)
            });
            if louder {
                axles[k].wheels[rail].flags &= !wheel_flags::ACCEL_IMPACT;
            }
        }
    }
}

/// Half-width of the Lanczos kernel and the upsampling factor of
/// [`true_peak`].
const LANCZOS_A: i32 = 4;
const UPSAMPLE: i32 = 8;

/// The highest value of a band-limited signal between its samples: the
/// samples are interpolated (Lanczos, a = 4) at 1/8 of a sample period
/// around the highest sample. A short impact through the bridge amplifier's
/// bandwidth (a quarter of the sample rate) spans only a few samples, and the
/// highest sample can miss its crest by a quarter of a period.
pub(crate) fn true_peak(x: &[f64]) -> f64 {
    let Some((i, &m)) = x.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) else {
        return f64::NEG_INFINITY;
    };
    let lanczos = |u: f64| -> f64 {
        if u == 0.0 {
            1.0
        } else if u.abs() >= LANCZOS_A as f64 {
            0.0
        } else {
            let pu = std::f64::consts::PI * u;
            LANCZOS_A as f64 * pu.sin() * (pu / LANCZOS_A as f64).sin() / (pu * pu)
        }
    };
    let mut best = m;
    for k in -UPSAMPLE..=UPSAMPLE {
        let pos = i as f64 + k as f64 / UPSAMPLE as f64;
        let lo = (pos.floor() as i64 - LANCZOS_A as i64 + 1).max(0) as usize;
        let hi = ((pos.floor() as i64 + LANCZOS_A as i64) as usize).min(x.len() - 1);
        if hi < lo
            || lo == 0 && pos < (LANCZOS_A - 1) as f64
            || hi == x.len() - 1 && pos > (x.len() as i32 - LANCZOS_A) as f64
        {
            // Too near the window's edge for the kernel: the samples only.
            continue;
        }
        let v: f64 = (lo..=hi).map(|j| x[j] * lanczos(pos - j as f64)).sum();
        best = best.max(v);
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn true_peak_finds_the_crest_between_samples() {
        // A 500 Hz tone at 2 kHz, sampled 45 degrees off its crest.
        let x: Vec<f64> = (0..40)
            .map(|i| (std::f64::consts::PI / 2.0 * i as f64 + std::f64::consts::PI / 4.0).cos())
            .collect();
        let sampled = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!((sampled - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-3);
        let p = true_peak(&x);
        assert!(p > 0.97 && p < 1.03, "{p}");
        assert_eq!(true_peak(&[]), f64::NEG_INFINITY);
        assert_eq!(true_peak(&[3.0]), 3.0);
    }
}
