//! Lateral force and the derailment coefficient Q/P: the lateral bridges'
//! flat tops fused per rail, the bridges' cross-talk with the vertical load
//! undone, and the ratio's trace over the flat tops judged by the
//! derailment-coefficient rules (the quasi-static value, the Japanese
//! short-event limit, the EN 14363-style sliding mean).

use wayside_types::config::Thresholds;
use wayside_types::payload::{ResultMessage, WheelResult, wheel_flags};
use wayside_types::units::Rail;

use crate::measure::AxleInput;
use crate::vertical::{flat_top, flat_top_samples};

/// Both wheels' lateral force and, above the minimum vertical load, their
/// derailment coefficients (a lighter wheel is flagged `LIGHT_WHEEL`); the
/// vertical load and peak are corrected for the cross-talk.
pub(crate) fn measure(input: &AxleInput<'_>, r: &mut ResultMessage) {
    for rail in [Rail::A, Rail::B] {
        wheel(input, rail, &mut r.wheels[rail.index()]);
    }
}

/// The lateral bridges' flat-top medians of one rail, and their flat-top
/// samples as a trace of (time, track position of the wheel, reading).
fn readings(input: &AxleInput<'_>, rail: Rail) -> (Vec<f64>, Vec<(i64, f64, f64)>) {
    let (ev, v) = (input.ev, input.v);
    let dir = if ev.direction < 0 { -1.0 } else { 1.0 };
    let mut tops = Vec::new();
    let mut trace: Vec<(i64, f64, f64)> = Vec::new();
    for c in input.layout.laterals.iter().filter(|c| c.rail == rail) {
        let Some(t) = input.layout.time_at(ev, c.x_m) else {
            continue;
        };
        let z = input.zero.at(c.site_index, t);
        if let Some(m) = flat_top(input, c, t, z) {
            tops.push(m);
            // Unfiltered: a short flange hit lasts only a few samples.
            let samples = flat_top_samples(input, c, t, z);
            trace.extend(
                samples
                    .into_iter()
                    .map(|(ts, q)| (ts, c.x_m + dir * v * (ts - t) as f64 * 1e-9, q)),
            );
        }
    }
    (tops, trace)
}

fn wheel(input: &AxleInput<'_>, rail: Rail, w: &mut WheelResult) {
    let (tops, trace) = readings(input, rail);
    if tops.is_empty() {
        return;
    }
    let q_m = tops.iter().sum::<f64>() / tops.len() as f64;
    // Undo the bridges' cross-talk: [P_m, Q_m] = [[1, a], [b, 1]]·[P, Q].
    let (a, b) = input.layout.crosstalk[rail.index()];
    let det = 1.0 - a * b;
    let p_m = w.vertical_kn as f64;
    let measured = w.flags & wheel_flags::NO_DATA == 0;
    let unmix = |q: f64| {
        if measured && det.abs() > 1e-6 {
            (q - b * p_m) / det
        } else {
            q
        }
    };
    if measured && det.abs() > 1e-6 {
        let p = (p_m - a * q_m) / det;
        if p_m != 0.0 {
            w.peak_kn = (w.peak_kn as f64 * p / p_m) as f32;
        }
        w.vertical_kn = p as f32;
    }
    w.lateral_kn = unmix(q_m) as f32;
    if !(measured && (w.vertical_kn as f64) >= input.layout.min_qp_load_kn) {
        w.flags |= wheel_flags::LIGHT_WHEEL;
        return;
    }
    let p = w.vertical_kn as f64;
    w.derailment_coefficient = w.lateral_kn / w.vertical_kn;
    let ratios: Vec<(i64, f64, f64)> = trace
        .into_iter()
        .map(|(t, x, q)| (t, x, unmix(q) / p))
        .collect();
    let qp = evaluate_qp(&ratios, &input.layout.th);
    w.qp_peak = qp.peak as f32;
    w.qp_event_ms = (qp.event_s * 1e3) as f32;
    w.qp_limit = qp.limit as f32;
    w.qp_sliding_mean = qp.sliding_mean as f32;
    if qp.unbounded {
        w.flags |= wheel_flags::QP_EVENT_UNBOUNDED;
    }
}

/// What the derailment-coefficient rules make of one wheel's ratio trace.
#[derive(Debug, Clone, Copy, PartialEq)]
struct QpEvaluation {
    peak: f64,
    /// Upper bound of the time above the base limit, s (0: never above;
    /// infinite: the event reached the end of the measured zone).
    event_s: f64,
    unbounded: bool,
    /// The Japanese short-event limit for this event.
    limit: f64,
    /// Highest sliding-window mean.
    sliding_mean: f64,
}

/// Evaluates a trace of `(time ns, track position m, lateral/vertical)`
/// samples from the lateral bridges' flat tops.
///
/// Japanese short-event rule: the limit is the base limit, or
/// coefficient / t for an event shorter than the rule's maximum duration t.
/// The site sees the wheel only over its crib windows, so an event's
/// duration is bounded by the nearest samples below the limit on either side;
/// an event that reaches the first or last sample may have lasted longer, and
/// the base limit applies (conservative).
///
/// EN 14363-style sliding mean: the mean of the ratio over every window of
/// the configured length (stepped along the measured zone); when the zone is
/// shorter than a window, the one window holding all of it.
fn evaluate_qp(trace: &[(i64, f64, f64)], th: &Thresholds) -> QpEvaluation {
    let base = th.derailment_coefficient[1];
    let mut by_t: Vec<(i64, f64)> = trace.iter().map(|s| (s.0, s.2)).collect();
    by_t.sort_by_key(|s| s.0);
    let peak = by_t.iter().map(|s| s.1).fold(f64::NAN, f64::max);
    let above: Vec<usize> = (0..by_t.len()).filter(|&i| by_t[i].1 > base).collect();
    let (event_s, unbounded) = match (above.first(), above.last()) {
        (Some(&i1), Some(&i2)) => {
            if i1 == 0 || i2 + 1 >= by_t.len() {
                (f64::INFINITY, true)
            } else {
                ((by_t[i2 + 1].0 - by_t[i1 - 1].0) as f64 * 1e-9, false)
            }
        }
        _ => (0.0, false),
    };
    let limit = if event_s > 0.0 && event_s < th.qp_short_event_max_s {
        th.qp_short_event_coefficient_s / event_s
    } else {
        base
    };
    let mut by_x: Vec<(f64, f64)> = trace.iter().map(|s| (s.1, s.2)).collect();
    by_x.sort_by(|a, b| a.0.total_cmp(&b.0));
    let sliding_mean = match (by_x.first(), by_x.last()) {
        (Some(&(x0, _)), Some(&(x1, _))) if x1 - x0 > th.qp_sliding_window_m => {
            let mut best = f64::NAN;
            let mut start = x0;
            while start + th.qp_sliding_window_m <= x1 + 1e-9 {
                let end = start + th.qp_sliding_window_m;
                let inside: Vec<f64> = by_x
                    .iter()
                    .filter(|s| s.0 >= start && s.0 <= end)
                    .map(|s| s.1)
                    .collect();
                if !inside.is_empty() {
                    best = best.max(inside.iter().sum::<f64>() / inside.len() as f64);
                }
                start += th.qp_sliding_step_m;
            }
            best
        }
        (Some(_), Some(_)) => by_x.iter().map(|s| s.1).sum::<f64>() / by_x.len() as f64,
        _ => f64::NAN,
    };
    QpEvaluation {
        peak,
        event_s,
        unbounded,
        limit,
        sliding_mean,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wayside_types::config::SiteConfig;

    fn thresholds() -> Thresholds {
        SiteConfig::from_toml_str(
            wayside_types::REFERENCE_SITE_TOML,
            std::path::Path::new("/etc/wayside"),
        )
        .expect("reference site")
        .thresholds
    }

    /// A trace at 0.5 ms steps over two cribs 0.6 m apart at 25 m/s.
    fn trace(f: impl Fn(i64) -> f64) -> Vec<(i64, f64, f64)> {
        let mut v = Vec::new();
        for crib in [0i64, 24_000_000] {
            for k in -6..=6 {
                let t = crib + k * 500_000;
                v.push((t, t as f64 * 25e-9, f(t)));
            }
        }
        v
    }

    #[test]
    fn short_event_rule_bounds_the_event_by_the_samples_around_it() {
        let th = thresholds();
        // Above 0.8 for three samples inside the first crib's flat top.
        let ev = evaluate_qp(
            &trace(|t| {
                if (-500_000..=500_000).contains(&t) {
                    1.2
                } else {
                    0.3
                }
            }),
            &th,
        );
        assert_eq!(ev.peak, 1.2);
        assert!(!ev.unbounded);
        assert!((ev.event_s - 0.002).abs() < 1e-12, "{ev:?}");
        assert!((ev.limit - 0.04 / 0.002).abs() < 1e-9);
        // Reaching the end of the zone: unbounded, the base limit applies.
        let ev = evaluate_qp(&trace(|t| if t > 20_000_000 { 1.2 } else { 0.3 }), &th);
        assert!(ev.unbounded && ev.event_s.is_infinite() && ev.limit == 0.8);
        // Never above: no event, base limit.
        let ev = evaluate_qp(&trace(|_| 0.5), &th);
        assert_eq!((ev.event_s, ev.limit, ev.unbounded), (0.0, 0.8, false));
        assert!((ev.sliding_mean - 0.5).abs() < 1e-12);
    }

    #[test]
    fn sliding_mean_steps_along_a_zone_longer_than_the_window() {
        let mut th = thresholds();
        th.qp_sliding_window_m = 0.5;
        th.qp_sliding_step_m = 0.1;
        // 0.2 on the first crib (x ≈ 0), 0.6 on the second (x ≈ 0.6 m).
        let ev = evaluate_qp(&trace(|t| if t > 10_000_000 { 0.6 } else { 0.2 }), &th);
        assert!((ev.sliding_mean - 0.6).abs() < 1e-12, "{ev:?}");
        // With the zone inside one window: the mean of everything.
        let ev = evaluate_qp(
            &trace(|t| if t > 10_000_000 { 0.6 } else { 0.2 }),
            &thresholds(),
        );
        assert!((ev.sliding_mean - 0.4).abs() < 1e-12, "{ev:?}");
    }
}
