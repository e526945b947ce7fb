//! Axlebox temperature: the hottest reading of each rail's scanner while
//! the box is in its gate (from the axle's position and speed), above the
//! ambient temperature. Readings outside the gate (wheels, brake discs) are
//! not box temperatures.

use wayside_types::payload::ResultMessage;

use crate::layout::Layout;
use crate::measure::{AxleInput, median};
use crate::ring::Ring;

/// Half the axlebox zone a scanner reads (the simulator's and a typical
/// scanner's gate), m.
const BOX_GATE_HALF_M: f64 = 0.075;
/// The span of the ambient temperature's median, ns.
const AMBIENT_SPAN_NS: i64 = 30_000_000_000;

/// Both boxes' `box_above_ambient_k`, where a scanner read the box and the
/// ambient temperature is known.
pub(crate) fn measure(input: &AxleInput<'_>, r: &mut ResultMessage) {
    let ambient = ambient_c(input.layout, input.rings);
    for s in &input.layout.scanners {
        let (Some(t), Some(amb), Some(ring)) = (
            input.layout.time_at(input.ev, s.x_m),
            ambient,
            input.rings[s.site_index].as_ref(),
        ) else {
            continue;
        };
        let half = (BOX_GATE_HALF_M / input.v * 1e9) as i64;
        let hottest = ring
            .window(t - half, t + half)
            .into_iter()
            .fold(f64::NEG_INFINITY, f64::max);
        if hottest.is_finite() {
            r.wheels[s.rail.index()].box_above_ambient_k = (hottest - amb) as f32;
        }
    }
}

/// The ambient temperature: the median of its ring's last 30 s.
fn ambient_c(layout: &Layout, rings: &[Option<Ring>]) -> Option<f64> {
    let ring = rings[layout.ambient?].as_ref()?;
    median(&mut ring.window(ring.end_t() - AMBIENT_SPAN_NS, ring.end_t()))
}
