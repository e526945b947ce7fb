//! Left/right imbalance: of an axle's wheels (with the unloading ratio),
//! and of a vehicle's and its bogies' loads (with the diagonal, twist,
//! imbalance); the vehicle's loads and mass they are computed from.

use wayside_types::payload::{DetectorEvent, ResultKind, ResultMessage, result_flags, wheel_flags};
use wayside_types::units::kn_to_tonnes;

use crate::measure::AxleInput;

/// The axle's imbalance and unloading ratio from both wheels' loads; an
/// axle whose wheels together read less than the detection threshold is
/// flagged implausible instead.
pub(crate) fn measure(input: &AxleInput<'_>, r: &mut ResultMessage) {
    let (a, b) = (
        r.wheels[0].vertical_kn as f64,
        r.wheels[1].vertical_kn as f64,
    );
    let measured = r.wheels.iter().all(|w| w.flags & wheel_flags::NO_DATA == 0);
    // The detector saw this axle on these bridges (a crib above
    // wheel_on_kn); if both wheels together read less than that, the
    // windows missed the wheels: the samples' timing or the wiring has
    // gone wrong. Flagged, and kept out of imbalances and alarms.
    if measured && a + b < input.layout.wheel_on_kn {
        for w in &mut r.wheels {
            w.flags |= wheel_flags::IMPLAUSIBLE;
        }
        r.flags |= result_flags::IMPLAUSIBLE_LOADS;
    } else if measured && a + b > 0.0 {
        r.imbalance_percent = (100.0 * (a - b).abs() / (a + b)) as f32;
        r.unloading_ratio = ((a - b).abs() / (a + b)) as f32;
        r.unloaded_rail = if a < b { 0 } else { 1 };
    }
}

/// A vehicle's loads, mass and imbalances from its axles (those of `axles`
/// the event counts as its own).
pub(crate) fn vehicle_result(ev: &DetectorEvent, axles: &[ResultMessage]) -> ResultMessage {
    let mut r = ResultMessage::new(ResultKind::Vehicle, ev.pass_id);
    r.t_ns = ev.t_ns;
    r.vehicle_index = ev.vehicle_index;
    r.axle_index = ev.axle_index;
    r.axle_count = ev.axle_count;
    r.direction = ev.direction;
    r.train = ev.train;
    let first = ev.axle_index as usize;
    let last = first + ev.axle_count as usize;
    let mine: Vec<&ResultMessage> = axles
        .iter()
        .filter(|a| (a.axle_index as usize) >= first && (a.axle_index as usize) < last)
        .collect();
    for a in &mine {
        for (k, w) in a.wheels.iter().enumerate() {
            r.rail_load_kn[k] += w.vertical_kn;
        }
        r.speed_mps += a.speed_mps / ev.axle_count.max(1) as f32;
    }
    r.total_load_kn = r.rail_load_kn[0] + r.rail_load_kn[1];
    r.mass_t = kn_to_tonnes(r.total_load_kn as f64) as f32;
    let complete = mine.iter().all(|a| {
        a.flags & result_flags::IMPLAUSIBLE_LOADS == 0
            && a.wheels.iter().all(|w| w.flags & wheel_flags::NO_DATA == 0)
    });
    if r.total_load_kn > 0.0 && complete {
        r.imbalance_percent =
            100.0 * (r.rail_load_kn[0] - r.rail_load_kn[1]).abs() / r.total_load_kn;
    }
    let (diagonal, unloading) = if mine.len() / 2 >= 2 && complete {
        bogies(&mut r, &mine)
    } else {
        (f32::NAN, f32::NAN)
    };
    r.unloading_ratio = unloading;
    r.diagonal_imbalance_percent = diagonal;
    r
}

/// Per bogie (the vehicle's leading and trailing halves): left/right and
/// diagonal imbalance, leading A + trailing B against leading B + trailing
/// A, and the unloading ratio. Returns the worst bogie's diagonal imbalance
/// and unloading ratio, which the vehicle keeps (with the rail the worst
/// unloading leaves light).
fn bogies(r: &mut ResultMessage, mine: &[&ResultMessage]) -> (f32, f32) {
    let half = mine.len() / 2;
    let mut worst = f32::NAN;
    let mut worst_unloading = f32::NAN;
    for (k, bogie) in [&mine[..half], &mine[half..]].into_iter().enumerate() {
        let (lead, trail) = (bogie[0], bogie[bogie.len() - 1]);
        let sum_a: f32 = bogie.iter().map(|a| a.wheels[0].vertical_kn).sum();
        let sum_b: f32 = bogie.iter().map(|a| a.wheels[1].vertical_kn).sum();
        let total = sum_a + sum_b;
        let d = (lead.wheels[0].vertical_kn + trail.wheels[1].vertical_kn)
            - (lead.wheels[1].vertical_kn + trail.wheels[0].vertical_kn);
        if total > 0.0 {
            let pct = 100.0 * d.abs() / total;
            worst = if worst.is_nan() { pct } else { worst.max(pct) };
            r.bogie_imbalance_percent[k] = 100.0 * (sum_a - sum_b).abs() / total;
            r.bogie_diagonal_percent[k] = pct;
            let u = (sum_a - sum_b).abs() / total;
            r.bogie_unloading_ratio[k] = u;
            if worst_unloading.is_nan() || u > worst_unloading {
                worst_unloading = u;
                r.unloaded_rail = if sum_a < sum_b { 0 } else { 1 };
            }
        }
    }
    (worst, worst_unloading)
}
