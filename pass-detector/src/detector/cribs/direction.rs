//! Which way each wheel crossed its crib: the counts along a rail stay
//! consistent with at most one axle between adjacent stations, and a wheel
//! that stood in a crib is settled by the next pulse on its rail.

use super::{Cribs, NO_TIME, OFF_DEBOUNCE_NS, PendingPulse, STANDING_NS};
use crate::detector::Detector;
use crate::detector::pass::OpenPass;

impl Cribs {
    /// The count of the live channel on the same rail `step` stations
    /// forward (+1) or back (−1) of `p`, in the initial direction of travel
    /// `d0`.
    fn neighbour_pos(&self, d0: i8, p: &PendingPulse, step: i64) -> Option<i64> {
        let st = p.station as i64 + step * d0 as i64;
        let rail = self.channels[p.channel].rail;
        self.channels
            .iter()
            .enumerate()
            .find(|(i, c)| c.station as i64 == st && c.rail == rail && self.is_live(*i))
            .map(|(_, c)| c.pos)
    }

    /// Which way a wheel crossed: the counts along a rail must stay
    /// consistent with at most one axle between adjacent stations (they are
    /// closer than any two axles). Forward needs an axle waiting upstream
    /// (or, at the entry station, none inside); backward needs one that has
    /// passed downstream (or, at the exit, none between). When both are
    /// possible the train keeps its direction. Returns whether it is backward.
    fn classify(&self, pass: &mut OpenPass, p: &PendingPulse) -> bool {
        if pass.initial_direction == 0 {
            return false;
        }
        let reversed = pass.reversed;
        let pos = self.channels[p.channel].pos;
        let up = self.neighbour_pos(pass.initial_direction, p, -1);
        let down = self.neighbour_pos(pass.initial_direction, p, 1);
        let forward_ok = match (up, down) {
            (Some(u), _) => u > pos,
            (None, Some(d)) => pos <= d,
            (None, None) => true,
        };
        let backward_ok = pos > 0
            && match (down, up) {
                (Some(d), _) => pos > d,
                (None, Some(u)) => u == pos,
                (None, None) => true,
            };
        let backward = match (forward_ok, backward_ok) {
            (true, false) => false,
            (false, true) => true,
            _ => reversed,
        };
        if backward != reversed {
            pass.reversed = backward;
            pass.reversals += 1;
        }
        backward
    }

    /// Settles wheels that stood in a crib, now that `next` has come on the
    /// same rail: a pulse next door after it tells which side the wheel
    /// left by (the side it came in by is where the train came from).
    fn resolve_held(&mut self, pass: &mut OpenPass, next: &PendingPulse) {
        if pass.pending.is_empty() {
            return;
        }
        let rail = self.channels[next.channel].rail;
        let d0 = pass.initial_direction as i64;
        let (mine, rest): (Vec<PendingPulse>, Vec<PendingPulse>) =
            pass.pending.drain(..).partition(|h| {
                self.channels[h.channel].rail == rail && h.t_down <= next.t_up + OFF_DEBOUNCE_NS
            });
        pass.pending = rest;
        let came_forward = !pass.reversed;
        for h in mine {
            let step = (next.station as i64 - h.station as i64) * d0;
            if step.abs() == 1 && d0 != 0 {
                let left_forward = step > 0;
                if left_forward == came_forward {
                    // Through the crib: one crossing the way it was going.
                    self.count(h, !came_forward);
                }
                // Otherwise it turned back inside the crib: no crossing.
            } else {
                // The next pulse is elsewhere: the wheel left the site. From
                // the station it entered by, it turned back (no crossing);
                // from the other end, it went through.
                let up = self.neighbour_pos(pass.initial_direction, &h, -1);
                let down = self.neighbour_pos(pass.initial_direction, &h, 1);
                let entry_side = if came_forward {
                    up.is_none()
                } else {
                    down.is_none()
                };
                let exit_side = if came_forward {
                    down.is_none()
                } else {
                    up.is_none()
                };
                if exit_side {
                    self.count(h, !came_forward);
                } else if !entry_side {
                    let backward = self.classify(pass, &h);
                    self.count(h, backward);
                }
            }
        }
    }

    /// Settles every held pulse (at the end of a pass).
    pub(in crate::detector) fn settle_held(&mut self, pass: &mut OpenPass) {
        for h in std::mem::take(&mut pass.pending) {
            let backward = self.classify(pass, &h);
            self.count(h, backward);
        }
    }

    fn count(&mut self, p: PendingPulse, reversed: bool) {
        let ch = &mut self.channels[p.channel];
        if reversed {
            ch.pos -= 1;
        } else {
            ch.pos += 1;
            // Only a crossing no axle has made yet is a new axle: after a
            // reversal and a second change of direction, axles re-cross.
            if ch.pos > ch.pulses.len() as i64 {
                ch.pulses.push(if p.damaged {
                    NO_TIME
                } else {
                    (p.t_up + p.t_down) / 2
                });
            }
        }
    }
}

impl Detector {
    /// A channel's pulse is complete: decide which way the wheel crossed the
    /// crib and count it.
    pub(in crate::detector) fn pulse_done(&mut self, p: PendingPulse) {
        let Some(pass) = &mut self.pass else {
            // A pulse outside a pass (one that began before the stream did).
            return;
        };
        pass.last_completion_t = pass.last_completion_t.max(p.t_down);
        self.cribs.resolve_held(pass, &p);
        if p.t_down - p.t_up > STANDING_NS {
            // A wheel stood in this crib: it may have left the way it came.
            // The next pulse on this rail next door tells.
            pass.pending.push(p);
            return;
        }
        let backward = self.cribs.classify(pass, &p);
        self.cribs.count(p, backward);
    }
}
