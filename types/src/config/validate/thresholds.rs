//! `[thresholds]` (the alarm levels) and `[crosstalk]` (the bridge pairs'
//! cross-talk the analysers take out).

use std::cmp::Ordering;

use super::Problems;
use crate::config::raw::RawCrosstalk;
use crate::config::raw_thresholds::RawThresholds;
use crate::config::runtime::Thresholds;
use crate::units::Rail;

/// `a < b` (false when either is NaN).
fn increasing(a: f64, b: f64) -> bool {
    a.partial_cmp(&b) == Some(Ordering::Less)
}

pub(super) fn validate_thresholds(t: &RawThresholds, p: &mut Problems) -> Thresholds {
    if !(t.imbalance_percent > 0.0 && t.imbalance_percent < 100.0) {
        p.push("thresholds.imbalance_percent", "must be within (0, 100)");
    }
    if !(t.flange_angle_deg > 45.0 && t.flange_angle_deg < 85.0) {
        p.push(
            "thresholds.flange_angle_deg",
            "must be within (45, 85) degrees",
        );
    }
    if !(0.0..1.0).contains(&t.flange_friction) {
        p.push("thresholds.flange_friction", "must be within [0, 1)");
    }
    let [warm, critical] = t.hot_box_above_ambient_k;
    if !increasing(warm, critical) {
        p.push(
            "thresholds.hot_box_above_ambient_k",
            "levels [warm, critical] must increase",
        );
    }
    if !(t.impact_peak_kn[0] < t.impact_peak_kn[1] && t.impact_peak_kn[1] < t.impact_peak_kn[2]) {
        p.push(
            "thresholds.impact_peak_kn",
            "levels [advisory, maintenance, stop] must increase",
        );
    }
    let [advisory, limit] = t.derailment_coefficient;
    if !increasing(advisory, limit) {
        p.push(
            "thresholds.derailment_coefficient",
            "levels [advisory, limit] must increase",
        );
    }
    p.positive(
        "thresholds.flat_rail_acceleration_mps2",
        t.flat_rail_acceleration_mps2,
    );
    p.positive(
        "thresholds.qp_short_event_coefficient_s",
        t.qp_short_event_coefficient_s,
    );
    p.positive("thresholds.qp_short_event_max_s", t.qp_short_event_max_s);
    p.positive("thresholds.qp_sliding_window_m", t.qp_sliding_window_m);
    if !(t.qp_sliding_step_m > 0.0 && t.qp_sliding_step_m <= t.qp_sliding_window_m) {
        p.push(
            "thresholds.qp_sliding_step_m",
            "must be positive and at most thresholds.qp_sliding_window_m",
        );
    }
    if !(0.0 < t.unloading_ratio[0]
        && t.unloading_ratio[0] < t.unloading_ratio[1]
        && t.unloading_ratio[1] <= 1.0)
    {
        p.push(
            "thresholds.unloading_ratio",
            "levels [advisory, limit] must increase within (0, 1]",
        );
    }
    if !(t.wheel_load_kn[0] < t.wheel_load_kn[1] && t.wheel_load_kn[1] < t.wheel_load_kn[2]) {
        p.push(
            "thresholds.wheel_load_kn",
            "levels [advisory, maintenance, stop] must increase",
        );
    }
    Thresholds {
        imbalance_percent: t.imbalance_percent,
        wheel_load_kn: t.wheel_load_kn,
        min_vertical_for_qp_kn: t.min_vertical_for_qp_kn,
        derailment_coefficient: t.derailment_coefficient,
        flange_angle_deg: t.flange_angle_deg,
        flange_friction: t.flange_friction,
        hot_box_above_ambient_k: t.hot_box_above_ambient_k,
        hot_box_differential_k: t.hot_box_differential_k,
        hot_box_outlier_k: t.hot_box_outlier_k,
        impact_peak_kn: t.impact_peak_kn,
        flat_dynamic_ratio: t.flat_dynamic_ratio,
        flat_impact_increment_kn: t.flat_impact_increment_kn,
        flat_min_speed_kmh: t.flat_min_speed_kmh,
        flat_rail_acceleration_mps2: t.flat_rail_acceleration_mps2,
        qp_rule: t.qp_rule,
        qp_short_event_coefficient_s: t.qp_short_event_coefficient_s,
        qp_short_event_max_s: t.qp_short_event_max_s,
        qp_sliding_window_m: t.qp_sliding_window_m,
        qp_sliding_step_m: t.qp_sliding_step_m,
        unloading_ratio: t.unloading_ratio,
    }
}

pub(super) fn validate_crosstalk(x: &RawCrosstalk, p: &mut Problems) {
    for (key, (a, b)) in [
        (
            "crosstalk",
            (x.vertical_from_lateral, x.lateral_from_vertical),
        ),
        ("crosstalk.rail_a", x.for_rail(Rail::A)),
        ("crosstalk.rail_b", x.for_rail(Rail::B)),
    ] {
        if !(a.abs() < 0.5 && b.abs() < 0.5) {
            p.push(key, "cross-talk fractions must be within ±0.5");
        }
    }
}
