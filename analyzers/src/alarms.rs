//! The alarm rules: an axle's, a vehicle's and a train's results against
//! the site's thresholds, and the level each crossing raises (1 advisory,
//! 2 warning, 3 alarm).

use wayside_types::config::{QpRule, Thresholds};
use wayside_types::payload::{
    AlarmInfo, ResultKind, ResultMessage, WheelResult, alarm_codes, result_flags, wheel_flags,
};

use crate::measure::median;

/// An alarm raised by an axle or vehicle result.
pub(crate) fn alarm(
    r: &ResultMessage,
    code: u16,
    level: u8,
    rail: u8,
    value: f32,
    limit: f32,
) -> ResultMessage {
    let mut a = *r;
    a.kind = ResultKind::Alarm as u32;
    a.alarm = AlarmInfo {
        code,
        level,
        rail,
        value,
        limit,
    };
    a
}

/// How many of the ascending `levels` the value reaches.
fn level(v: f64, levels: &[f64]) -> u8 {
    levels.iter().filter(|l| v >= **l).count() as u8
}

/// The alarms one axle raises (none for implausible loads): each measured
/// wheel's, then the axle's.
pub(crate) fn axle_alarms(r: &ResultMessage, th: &Thresholds) -> Vec<ResultMessage> {
    let mut out = Vec::new();
    if r.flags & result_flags::IMPLAUSIBLE_LOADS != 0 {
        return out;
    }
    let mut box_alarm = false;
    for (k, w) in r.wheels.iter().enumerate() {
        if w.flags & wheel_flags::NO_DATA != 0 {
            continue;
        }
        let rail = k as u8;
        out.extend(wheel_load(r, rail, w, th));
        out.extend(derailment_coefficient(r, rail, w, th));
        out.extend(flange_climb(r, rail, w, th));
        out.extend(wheel_flat(r, rail, w, th));
        let hot = hot_box(r, rail, w, th);
        box_alarm |= hot.is_some();
        out.extend(hot);
    }
    if !box_alarm {
        out.extend(hot_box_differential(r, th));
    }
    out.extend(unloading(r, th));
    if r.imbalance_percent.is_finite() && r.imbalance_percent as f64 >= th.imbalance_percent {
        out.push(alarm(
            r,
            alarm_codes::AXLE_IMBALANCE,
            2,
            255,
            r.imbalance_percent,
            th.imbalance_percent as f32,
        ));
    }
    out
}

fn wheel_load(
    r: &ResultMessage,
    rail: u8,
    w: &WheelResult,
    th: &Thresholds,
) -> Option<ResultMessage> {
    let lv = level(w.vertical_kn as f64, &th.wheel_load_kn);
    (lv > 0).then(|| {
        alarm(
            r,
            alarm_codes::WHEEL_LOAD,
            lv,
            rail,
            w.vertical_kn,
            th.wheel_load_kn[lv as usize - 1] as f32,
        )
    })
}

/// Derailment coefficient: the configured rule's value against its limit;
/// the advisory level against the same value.
fn derailment_coefficient(
    r: &ResultMessage,
    rail: u8,
    w: &WheelResult,
    th: &Thresholds,
) -> Option<ResultMessage> {
    let (qp, qp_limit) = match th.qp_rule {
        QpRule::QuasiStatic => (
            w.derailment_coefficient as f64,
            th.derailment_coefficient[1],
        ),
        QpRule::JapanShortEvent => (w.qp_peak as f64, w.qp_limit as f64),
        QpRule::En14363SlidingMean => (w.qp_sliding_mean as f64, th.derailment_coefficient[1]),
    };
    if !(qp.is_finite() && qp_limit.is_finite()) {
        return None;
    }
    let lq = if qp >= qp_limit {
        3
    } else if qp >= th.derailment_coefficient[0] {
        1
    } else {
        0
    };
    (lq > 0).then(|| {
        alarm(
            r,
            alarm_codes::DERAILMENT_COEFFICIENT,
            lq,
            rail,
            qp as f32,
            if lq == 3 {
                qp_limit as f32
            } else {
                th.derailment_coefficient[0] as f32
            },
        )
    })
}

/// Flange climb index against Nadal, from the sustained ratio (the sliding
/// mean under EN 14363, the quasi-static value otherwise): a short flange
/// hit does not climb.
fn flange_climb(
    r: &ResultMessage,
    rail: u8,
    w: &WheelResult,
    th: &Thresholds,
) -> Option<ResultMessage> {
    let nadal = th.nadal_limit();
    let sustained = if th.qp_rule == QpRule::En14363SlidingMean {
        w.qp_sliding_mean as f64
    } else {
        w.derailment_coefficient as f64
    };
    (sustained.is_finite() && sustained / nadal >= 1.0).then(|| {
        alarm(
            r,
            alarm_codes::FLANGE_CLIMB,
            3,
            rail,
            (sustained / nadal) as f32,
            1.0,
        )
    })
}

/// Wheel flat: the impact level by its peak, at least advisory when the
/// dynamic ratio and the increment say so.
fn wheel_flat(
    r: &ResultMessage,
    rail: u8,
    w: &WheelResult,
    th: &Thresholds,
) -> Option<ResultMessage> {
    if !w.dynamic_ratio.is_finite() {
        return None;
    }
    let mut lf = level(w.peak_kn as f64, &th.impact_peak_kn);
    // The limit the peak crossed: the level's peak load, or for the
    // advisory by dynamic ratio and increment, the peak those stand for on
    // this wheel.
    let mut limit = if lf > 0 {
        th.impact_peak_kn[lf as usize - 1]
    } else {
        0.0
    };
    if lf == 0
        && w.dynamic_ratio as f64 >= th.flat_dynamic_ratio
        && w.impact_kn as f64 >= th.flat_impact_increment_kn
    {
        lf = 1;
        let p = w.vertical_kn as f64;
        limit = (p * th.flat_dynamic_ratio).max(p + th.flat_impact_increment_kn);
    }
    (lf > 0).then(|| {
        alarm(
            r,
            alarm_codes::WHEEL_FLAT,
            lf,
            rail,
            w.peak_kn,
            limit as f32,
        )
    })
}

fn hot_box(r: &ResultMessage, rail: u8, w: &WheelResult, th: &Thresholds) -> Option<ResultMessage> {
    let t = w.box_above_ambient_k as f64;
    if !(t.is_finite() && t >= th.hot_box_above_ambient_k[0]) {
        return None;
    }
    let lb = if t >= th.hot_box_above_ambient_k[1] {
        3
    } else {
        2
    };
    let limit = th.hot_box_above_ambient_k[lb as usize - 2];
    Some(alarm(
        r,
        alarm_codes::HOT_BOX,
        lb,
        rail,
        t as f32,
        limit as f32,
    ))
}

/// One box far hotter than the other of its axle (where neither is hot).
fn hot_box_differential(r: &ResultMessage, th: &Thresholds) -> Option<ResultMessage> {
    let (ta, tb) = (
        r.wheels[0].box_above_ambient_k as f64,
        r.wheels[1].box_above_ambient_k as f64,
    );
    if !(ta.is_finite() && tb.is_finite() && (ta - tb).abs() >= th.hot_box_differential_k) {
        return None;
    }
    let rail = if ta > tb { 0 } else { 1 };
    Some(alarm(
        r,
        alarm_codes::HOT_BOX_DIFFERENTIAL,
        2,
        rail,
        (ta - tb).abs() as f32,
        th.hot_box_differential_k as f32,
    ))
}

fn unloading(r: &ResultMessage, th: &Thresholds) -> Option<ResultMessage> {
    let u = r.unloading_ratio as f64;
    if !(u.is_finite() && u >= th.unloading_ratio[0]) {
        return None;
    }
    let lu = if u >= th.unloading_ratio[1] { 3 } else { 1 };
    Some(alarm(
        r,
        alarm_codes::UNLOADING,
        lu,
        r.unloaded_rail,
        u as f32,
        th.unloading_ratio[if lu == 3 { 1 } else { 0 }] as f32,
    ))
}

/// The alarm a vehicle's imbalance raises.
pub(crate) fn vehicle_alarm(vr: &ResultMessage, th: &Thresholds) -> Option<ResultMessage> {
    let limit = th.imbalance_percent;
    (vr.imbalance_percent as f64 >= limit).then(|| {
        alarm(
            vr,
            alarm_codes::VEHICLE_IMBALANCE,
            2,
            255,
            vr.imbalance_percent,
            limit as f32,
        )
    })
}

/// Train-relative outliers: a box far above the median of its side of the
/// train (absolute alarms already raised are not repeated; axles with
/// implausible loads are left out).
pub(crate) fn hot_box_outliers(axles: &[ResultMessage], th: &Thresholds) -> Vec<ResultMessage> {
    let mut out = Vec::new();
    for rail in 0..2 {
        let plausible = || {
            axles
                .iter()
                .filter(|a| a.flags & result_flags::IMPLAUSIBLE_LOADS == 0)
        };
        let mut temps: Vec<f64> = plausible()
            .map(|a| a.wheels[rail].box_above_ambient_k as f64)
            .filter(|t| t.is_finite())
            .collect();
        let Some(med) = median(&mut temps) else {
            continue;
        };
        for a in plausible() {
            let t = a.wheels[rail].box_above_ambient_k as f64;
            if t.is_finite() && t - med >= th.hot_box_outlier_k && t < th.hot_box_above_ambient_k[0]
            {
                out.push(alarm(
                    a,
                    alarm_codes::HOT_BOX_OUTLIER,
                    1,
                    rail as u8,
                    (t - med) as f32,
                    th.hot_box_outlier_k as f32,
                ));
            }
        }
    }
    out
}
