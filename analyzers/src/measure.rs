//! The contract of the per-axle measures.
//!
//! A measure is a [`Measure`]: a function that reads one axle's
//! [`AxleInput`] (its detector event, the site's layout, the sample rings,
//! the bridges' zero) and writes its own fields of the axle's result. It
//! keeps nothing between calls; the result is all it leaves. A function
//! type rather than a trait: the measures hold no state of their own to
//! carry in an object, and they run in a fixed order in which a later one
//! reads what an earlier one wrote (the lateral measure undoes the
//! cross-talk on the vertical load, the imbalance reads the corrected load),
//! an order the one list [`MEASURES`] shows and a set of trait objects would
//! hide. The alarm rules (`alarms`) judge the finished result afterwards.

use std::cell::RefCell;

use wayside_types::payload::{DetectorEvent, ResultMessage};

use crate::accel::Envelope;
use crate::layout::Layout;
use crate::ring::Ring;
use crate::zero::Zero;
use crate::{flat, hotbox, imbalance, lateral, vertical};

/// What a measure reads of one axle.
pub(crate) struct AxleInput<'a> {
    pub(crate) layout: &'a Layout,
    /// Site channel index → ring.
    pub(crate) rings: &'a [Option<Ring>],
    pub(crate) ev: &'a DetectorEvent,
    pub(crate) zero: &'a Zero,
    /// The rail accelerometers' band-pass and envelope; it caches FFT plans
    /// only, which leave the results as they are.
    pub(crate) envelope: &'a RefCell<Envelope>,
    /// The axle's speed ([`crate::layout::speed_mps`]).
    pub(crate) v: f64,
}

/// One measure: reads the axle, writes its fields of the result.
pub(crate) type Measure = fn(&AxleInput<'_>, &mut ResultMessage);

/// The measures in the order they run.
pub(crate) const MEASURES: [Measure; 5] = [
    vertical::measure,
    lateral::measure,
    flat::measure,
    hotbox::measure,
    imbalance::measure,
];

/// The median (the mean of the middle two for an even count); sorts `v`.
pub(crate) fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_even_and_odd() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&mut []), None);
    }
}
