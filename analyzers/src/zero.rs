//! The bridges' zero: the median of a quiet window just before the train,
//! interpolated at the pass end to a quiet window after it (a bridge's zero
//! drifts slowly with temperature; it is never re-zeroed during a pass).

use wayside_types::payload::DetectorEvent;

use crate::layout::{last_station_t, speed_mps};
use crate::measure::median;
use crate::ring::Ring;

/// Quiet window used for the zero: from 1.5 s to 0.3 s before the first
/// wheel, and again from 1.5 s to 0.2 s before the pass ends (which is
/// usually the detector's quiet time after the last wheel left; see
/// [`Zero::interpolated`] for a pass closed early).
const ZERO_WINDOW_NS: (i64, i64) = (1_500_000_000, 300_000_000);
const ZERO_AFTER_NS: (i64, i64) = (1_500_000_000, 200_000_000);
/// The shortest quiet window after a train that gives it a zero.
const MIN_ZERO_AFTER_NS: i64 = 100_000_000;
/// Beyond a crib's ends, a wheel still loads it over about a rail height
/// (the load spreads through the rail; `sim-rig/PHYSICS.md`), with margin.
const LOAD_SPREAD_M: f64 = 0.3;

/// Every channel's zero over a pass (0 for a channel without one; the
/// default is 0 everywhere).
#[derive(Debug, Clone, Default)]
pub(crate) struct Zero {
    /// By site channel, from the quiet window before the train, and the
    /// time it stands for.
    before: Vec<f64>,
    t_before: i64,
    /// By site channel, from the quiet window after it (none until the
    /// pass end), and the time it stands for.
    after: Vec<Option<f64>>,
    t_after: i64,
}

impl Zero {
    /// The zero from the quiet window before a pass that starts at `t`.
    pub(crate) fn before(rings: &[Option<Ring>], t: i64) -> Zero {
        let before = rings
            .iter()
            .map(|r| {
                r.as_ref()
                    .map(|r| {
                        median(&mut r.window(t - ZERO_WINDOW_NS.0, t - ZERO_WINDOW_NS.1))
                            .unwrap_or(0.0)
                    })
                    .unwrap_or(0.0)
            })
            .collect();
        Zero {
            before,
            t_before: t.saturating_sub((ZERO_WINDOW_NS.0 + ZERO_WINDOW_NS.1) / 2),
            after: Vec::new(),
            t_after: 0,
        }
    }

    /// This zero, interpolated to the quiet track after a pass that ended
    /// at `end_t`: the window before the pass end, but never reaching back
    /// to the last wheel (`last_axle`, under cribs of half length
    /// `half_crib_m`). A pass closed on its consist telegram ends a
    /// fraction of a second after its last axle, so its window is short
    /// (or, for a slow train, absent: the zero from before the train
    /// stands).
    pub(crate) fn interpolated(
        &self,
        rings: &[Option<Ring>],
        half_crib_m: f64,
        last_axle: Option<&DetectorEvent>,
        end_t: i64,
    ) -> Zero {
        let last_exit = last_axle.map_or(i64::MIN, |ev| {
            let v = speed_mps(ev);
            last_station_t(ev).saturating_add(((half_crib_m + LOAD_SPREAD_M) / v * 1e9) as i64)
        });
        let from = end_t.saturating_sub(ZERO_AFTER_NS.0).max(last_exit);
        let mut to = end_t.saturating_sub(ZERO_AFTER_NS.1);
        if to.saturating_sub(from) < MIN_ZERO_AFTER_NS {
            to = end_t;
        }
        let usable = to.saturating_sub(from) >= MIN_ZERO_AFTER_NS;
        let after = rings
            .iter()
            .map(|r| {
                r.as_ref()
                    .filter(|_| usable)
                    .and_then(|r| median(&mut r.window(from, to)))
            })
            .collect();
        Zero {
            before: self.before.clone(),
            t_before: self.t_before,
            after,
            t_after: from + (to - from) / 2,
        }
    }

    /// Channel `ch`'s zero at time `t`.
    pub(crate) fn at(&self, ch: usize, t: i64) -> f64 {
        let before = self.before.get(ch).copied().unwrap_or(0.0);
        match self.after.get(ch).copied().flatten() {
            Some(z1) if self.t_after > self.t_before => {
                let f = (t.saturating_sub(self.t_before) as f64
                    / self.t_after.saturating_sub(self.t_before) as f64)
                    .clamp(0.0, 1.0);
                before + f * (z1 - before)
            }
            _ => before,
        }
    }
}
