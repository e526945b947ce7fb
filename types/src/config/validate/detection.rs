//! `[detection]`: when a wheel is on a crib and when a pass ends.

use super::Problems;
use crate::config::raw::RawDetection;
use crate::config::runtime::Detection;

pub(super) fn validate_detection(d: &RawDetection, p: &mut Problems) -> Detection {
    p.positive("detection.wheel_on_kn", d.wheel_on_kn);
    p.positive("detection.wheel_off_kn", d.wheel_off_kn);
    if d.wheel_off_kn >= d.wheel_on_kn {
        p.push(
            "detection.wheel_off_kn",
            "must be below detection.wheel_on_kn (hysteresis)",
        );
    }
    if d.pass_end_quiet_ms < 100 {
        p.push("detection.pass_end_quiet_ms", "must be at least 100 ms");
    }
    p.positive("detection.beacon_window_s", d.beacon_window_s);
    p.positive("detection.zero_tracking_tau_s", d.zero_tracking_tau_s);
    p.positive(
        "detection.bogie_max_axle_spacing_m",
        d.bogie_max_axle_spacing_m,
    );
    if d.max_axle_gap_m <= d.bogie_max_axle_spacing_m {
        p.push(
            "detection.max_axle_gap_m",
            "must be longer than detection.bogie_max_axle_spacing_m",
        );
    }
    if !(0.3..=1.5).contains(&d.nominal_wheel_diameter_m) {
        p.push(
            "detection.nominal_wheel_diameter_m",
            "must be within [0.3, 1.5] m",
        );
    }
    if d.min_valid_speed_kmh.is_nan() || d.min_valid_speed_kmh < 0.0 {
        p.push("detection.min_valid_speed_kmh", "must be zero or positive");
    }
    if !(d.formation_close_gap_m > 0.0 && d.formation_close_gap_m < d.max_axle_gap_m) {
        p.push(
            "detection.formation_close_gap_m",
            "must be positive and shorter than detection.max_axle_gap_m",
        );
    }
    Detection {
        standstill_timeout_s: d.standstill_timeout_s,
        nominal_wheel_diameter_m: d.nominal_wheel_diameter_m,
        bogie_max_axle_spacing_m: d.bogie_max_axle_spacing_m,
        max_axle_gap_m: d.max_axle_gap_m,
        wheel_on_kn: d.wheel_on_kn,
        wheel_off_kn: d.wheel_off_kn,
        pass_end_quiet_ms: d.pass_end_quiet_ms,
        beacon_window_s: d.beacon_window_s,
        min_valid_speed_kmh: d.min_valid_speed_kmh,
        zero_tracking_tau_s: d.zero_tracking_tau_s,
        close_on_consist: d.close_on_consist,
        formation_close_gap_m: d.formation_close_gap_m,
    }
}
