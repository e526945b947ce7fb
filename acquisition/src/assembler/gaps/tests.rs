use super::*;
use crate::assembler::tests::{blocks, frame, samples_of, wire};
use crate::assembler::*;
use wayside_types::payload::status;

#[test]
fn counter_differences_agree_for_masked_and_divided_moduli() {
    for modulus in [16u64, 256, 65_536, 1 << 32] {
        for (seq, last) in [
            (0, 0),
            (3, 1),
            (1, 3),
            (modulus - 1, 0),
            (0, modulus - 1),
            (5 * modulus + 2, modulus + 7),
        ] {
            let divided = (seq % modulus + modulus - last % modulus) % modulus;
            assert_eq!(
                counter_delta(seq, last, modulus),
                divided,
                "{seq} {last} {modulus}"
            );
        }
    }
    assert_eq!(counter_delta(2, 9, 10), 3);
}

#[test]
fn integer_rounding_matches_the_float_rounding_it_replaced() {
    // Periods of the reference site (2 kHz, 10 Hz) and odd ones, gaps
    // up to the fill limit, the halves included.
    for d in [500_000i64, 100_000_000, 333_333, 7, 1] {
        let mut n = 0i64;
        while n <= MAX_FILL_NS {
            for m in [n, n + d / 2, n + d / 2 + 1, n + d - 1] {
                let float = (m as f64 / d as f64).round() as i64;
                assert_eq!(rounded_div(m, d), float, "{m} / {d}");
            }
            n += d * 997 + 13;
        }
    }
    for (by_time, by_seq, modulus) in [(10, 3, 16), (200, 3, 256), (3, 10, 16), (137, 9, 256)] {
        let float = ((by_time - by_seq) as f64 / modulus as f64)
            .round()
            .max(0.0) as i64;
        assert_eq!(laps_by_time(by_time, by_seq, modulus), float);
    }
}

#[test]
fn a_stall_right_after_the_first_frame_loses_nothing() {
    // The first frame, then the path stalls for 200 ms (more than a lap
    // of the counter by the receive times) and delivers the rest in a
    // burst, counters running on: a stall, not laps lost.
    let w = wire();
    let period = w.groups[0].period_ns() as i64;
    let mut a = Assembler::new(w.clone());
    let mut out = Vec::new();
    a.push(&frame(&w, 0, 0, 1_000_000_000, 10.0), &mut out);
    for k in 1..600u64 {
        let sampled = 1_000_000_000 + k as i64 * period;
        let t = sampled.max(1_200_000_000 + k as i64 * 5_000);
        a.push(&frame(&w, 0, k, t, 10.0), &mut out);
    }
    a.flush(&mut out);
    assert_eq!(a.stats().lost_frames, 0);
    assert_eq!(a.stats().decoded_frames, 600);
    let n: usize = blocks(&out).iter().map(|b| b.n_samples as usize).sum();
    assert_eq!(n, 600);
}

fn stalled(lost_in_stall: u64) -> (AcquisitionStats, Vec<Output>, i64) {
    let w = wire();
    let period = w.groups[0].period_ns() as i64;
    let mut a = Assembler::new(w.clone());
    let mut out = Vec::new();
    let t0 = 1_000_000_000i64;
    let stall_at = 1000u64;
    let stall_ns = 300_000_000;
    let mut burst_t = t0 + stall_at as i64 * period + stall_ns;
    for k in (0..3000u64).filter(|k| !(stall_at..stall_at + lost_in_stall).contains(k)) {
        let due = t0 + k as i64 * period;
        let t = if k < stall_at {
            due
        } else {
            // 50 µs apart until caught up.
            burst_t = (burst_t + 50_000).max(due);
            burst_t.max(due)
        };
        a.push(&frame(&w, 0, k, t, 5.0), &mut out);
    }
    a.flush(&mut out);
    (a.stats().clone(), out, period)
}

#[test]
fn a_stalled_path_that_delivers_late_in_a_burst_loses_nothing() {
    // The path stalls for 300 ms (more than two laps of the 8-bit
    // counter at 2 kHz), then delivers the queued frames in a burst: the
    // counter says nothing was lost, and nothing is filled in.
    let (s, out, period) = stalled(0);
    assert_eq!(s.lost_frames, 0, "{s:?}");
    assert_eq!(s.delivery_stalls, 1);
    assert_eq!(s.decoded_frames, 3000);
    // A stall that also lost a few frames: the burst after it tells.
    let (s5, _, _) = stalled(5);
    assert_eq!((s5.lost_frames, s5.delivery_stalls), (5, 1), "{s5:?}");
    let b = blocks(&out);
    let total: usize = b.iter().map(|b| b.n_samples as usize).sum();
    assert_eq!(total, 3000);
    assert!(b.iter().all(|b| b.status[0] & status::MISSING == 0));
    for pair in b.windows(2) {
        let end = pair[0].t0_ns + i64::from(pair[0].n_samples) * period;
        assert!((pair[1].t0_ns - end).abs() <= period / 4);
    }
}

/// A converter that restarts resumes on a counter that has nothing to do
/// with its old clock: wherever that counter would put its frames, they
/// start a new timeline at their own times, and nothing is counted lost.
#[test]
fn a_converter_that_restarted_after_a_silence_starts_a_new_timeline() {
    let w = wire();
    let period = w.groups[0].period_ns() as i64;
    let t0 = 3_000_000_000i64;
    // Silences from a few laps to just under the fill limit, and new
    // counters before and after where the old one would have come.
    for (silence_ns, first_seq) in [
        (1_796_000_000i64, 0u64),
        (1_796_000_000, 200),
        (250_000_000, 77),
        (1_000_123_000, 130),
        (40_017_000, 3),
    ] {
        let mut a = Assembler::new(w.clone());
        let mut out = Vec::new();
        for k in 0..2000u64 {
            a.push(&frame(&w, 0, k, t0 + k as i64 * period, 1.0), &mut out);
        }
        let resumed = t0 + 1999 * period + silence_ns;
        for j in 0..2000u64 {
            a.push(
                &frame(&w, 0, first_seq + j, resumed + j as i64 * period, 2.0),
                &mut out,
            );
        }
        a.flush(&mut out);
        let case = format!("silence {silence_ns} ns, counter {first_seq}");
        let s = a.stats();
        assert_eq!(s.timeline_restarts, 1, "{case}: {s:?}");
        assert_eq!(s.lost_frames, 0, "{case}: {s:?}");
        assert_eq!(s.decoded_frames, 4000, "{case}: {s:?}");
        let after: Vec<(i64, f32)> = samples_of(&out, 0, &w)
            .into_iter()
            .filter(|x| x.1 > 1.5)
            .collect();
        assert_eq!(after.len(), 2000, "{case}");
        for (j, (t, _)) in after.iter().enumerate() {
            assert_eq!(*t, resumed + j as i64 * period, "{case}: sample {j}");
        }
    }
}

/// A converter that ran on through a bus outage keeps its timeline: the
/// frames after it come where the counter (and the laps the receive
/// times tell) put them, late by the path's latency at most.
#[test]
fn frames_lost_while_the_converter_ran_on_are_counted_whatever_the_latency() {
    let w = wire();
    let period = w.groups[0].period_ns() as i64;
    let t0 = 3_000_000_000i64;
    for lost in [5u64, 120, 3000] {
        let mut a = Assembler::new(w.clone());
        let mut out = Vec::new();
        let mut n = 0u64;
        for k in (0..2000u64).chain(2000 + lost..4000 + lost) {
            // Up to 300 us of latency, the same sequence every run.
            let latency = (k * 7919 % 13) as i64 * 25_000;
            a.push(
                &frame(&w, 0, k, t0 + k as i64 * period + latency, 1.0),
                &mut out,
            );
            n += 1;
        }
        a.flush(&mut out);
        let s = a.stats();
        assert_eq!(s.timeline_restarts, 0, "{lost} lost: {s:?}");
        assert_eq!(s.lost_frames, lost, "{lost} lost: {s:?}");
        assert_eq!(s.decoded_frames, n);
        let all = samples_of(&out, 0, &w);
        assert_eq!(all.len() as u64, n + lost);
        // One timeline throughout, within a quarter period of the truth.
        for (k, (t, _)) in all.iter().enumerate() {
            let truth = t0 + k as i64 * period;
            assert!(
                (t - truth).abs() <= period / 4,
                "{lost} lost: sample {k} at {t}, sampled at {truth}"
            );
        }
    }
}

/// The 10 Hz ambient thermometer's counter laps in 25.6 s: one that
/// restarted 2 s after its last frame, on a counter behind the old one,
/// is not taken for frames from the past.
#[test]
fn a_slow_converter_restarted_on_an_earlier_counter_is_not_dropped_as_late() {
    let w = wire();
    let gi = w
        .groups
        .iter()
        .position(|g| g.period_ns() == 100_000_000)
        .expect("the reference site has a 10 Hz group");
    let period = w.groups[gi].period_ns() as i64;
    let t0 = 3_000_000_000i64;
    let mut a = Assembler::new(w.clone());
    let mut out = Vec::new();
    for k in 0..119u64 {
        a.push(&frame(&w, gi, k, t0 + k as i64 * period, 20.0), &mut out);
    }
    let resumed = t0 + 118 * period + 1_852_000_000;
    for j in 0..100u64 {
        a.push(
            &frame(&w, gi, j, resumed + j as i64 * period, 21.0),
            &mut out,
        );
    }
    a.flush(&mut out);
    let s = a.stats();
    assert_eq!(
        (s.late_frames, s.lost_frames, s.timeline_restarts),
        (0, 0, 1),
        "{s:?}"
    );
    let after: Vec<i64> = samples_of(&out, gi, &w)
        .into_iter()
        .filter(|x| x.1 > 20.5)
        .map(|x| x.0)
        .collect();
    assert_eq!(after.len(), 100);
    assert_eq!(after[0], resumed);
}

#[test]
fn laps_lost_on_the_bus_are_still_filled_when_frames_resume_at_their_pace() {
    let w = wire();
    let period = w.groups[0].period_ns() as i64;
    let mut a = Assembler::new(w.clone());
    let mut out = Vec::new();
    // 600 frames (two laps and more) lost; the rest arrives on time.
    for k in (0..100u64).chain(700..800) {
        a.push(
            &frame(&w, 0, k, 7_000_000_000 + k as i64 * period, 5.0),
            &mut out,
        );
    }
    a.flush(&mut out);
    assert_eq!(a.stats().lost_frames, 600);
    assert_eq!(a.stats().delivery_stalls, 0);
    let total: usize = blocks(&out).iter().map(|b| b.n_samples as usize).sum();
    assert_eq!(total, 800);
}
