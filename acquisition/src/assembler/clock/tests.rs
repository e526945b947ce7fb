use crate::assembler::tests::{blocks, frame, wire};
use crate::assembler::*;
use wayside_types::payload::BLOCK_CAPACITY;

#[test]
fn receive_jitter_does_not_reach_the_sample_times() {
    let w = wire();
    let period = w.groups[0].period_ns() as i64;
    let mut a = Assembler::new(w.clone());
    let mut out = Vec::new();
    // Frames sampled every period from t = 1 s; the first frame of every
    // block arrives 300 µs late (a burst of driver latency).
    for k in 0..(3 * BLOCK_CAPACITY as u64) {
        let late = if k % BLOCK_CAPACITY as u64 == 0 {
            300_000
        } else {
            0
        };
        let t = 1_000_000_000 + k as i64 * period + late;
        a.push(&frame(&w, 0, k, t, 10.0), &mut out);
    }
    let b = blocks(&out);
    assert_eq!(b.len(), 3);
    for (i, blk) in b.iter().enumerate().skip(1) {
        let nominal = 1_000_000_000 + (i * BLOCK_CAPACITY) as i64 * period;
        assert!(
            (blk.t0_ns - nominal).abs() < 50_000,
            "block {i}: {} ns off its sampling instant",
            blk.t0_ns - nominal
        );
    }
    assert_eq!(a.stats().lost_frames, 0);
}

#[test]
fn groups_whose_first_frames_came_late_settle_on_their_earliest_frames() {
    // As on the vcan rig: one sender for three groups that stalled
    // 5 ms after its very first frame (so that one group starts on time
    // and the others late), and then falls behind (up to 24 ms) and
    // catches up, again and again, on time only briefly each time.
    // Every group must settle at its sampling instants, or the rails'
    // crib windows are milliseconds apart (on the rig: 2.4 to 5 ms, and
    // the wheel loads 0.5 % low).
    let w = wire();
    let period = w.groups[0].period_ns() as i64;
    let mut a = Assembler::new(w.clone());
    a.set_max_block_span(LIVE_BLOCK_SPAN_NS);
    let mut out = Vec::new();
    let start = 1_000_000_000i64;
    let phase = |g: usize| g as i64 * 40_000;
    let mut sent = i64::MIN;
    for k in 0..6000u64 {
        // A frame's cost: slower than the frames come for 600 periods,
        // then much faster (catching up).
        let cost = if k % 1000 < 600 { 180_000 } else { 50_000 };
        for g in 0..3 {
            let sampled = start + k as i64 * period + phase(g);
            sent = if k == 0 && g == 1 {
                sampled + 5_000_000
            } else {
                sampled.max(sent.saturating_add(cost))
            };
            a.push(&frame(&w, g, k, sent, 10.0), &mut out);
        }
    }
    // Each block's error against its sampling instant, by group and
    // block start (in periods), from the second second on.
    let mut errors: Vec<std::collections::BTreeMap<i64, i64>> = vec![Default::default(); 3];
    for b in blocks(&out) {
        let g = w
            .groups
            .iter()
            .position(|x| x.index == b.group)
            .expect("group");
        let k = ((b.t0_ns - start - phase(g)) as f64 / period as f64).round() as i64;
        if k >= 2000 {
            errors[g].insert(k, b.t0_ns - (start + k * period + phase(g)));
        }
    }
    let worst = errors
        .iter()
        .flat_map(|e| e.values())
        .map(|e| e.abs())
        .max()
        .expect("blocks");
    let mut skew = 0;
    for (k, e0) in &errors[0] {
        for e in &errors[1..] {
            if let Some(x) = e.range(k - 10..=k + 10).next() {
                skew = skew.max((x.1 - e0).abs());
            }
        }
    }
    assert!(skew < 30_000, "the groups' clocks {skew} ns apart");
    // The clocks follow a late sender forward a little (a converter's
    // crystal may be slow); they must do so together.
    assert!(
        worst < 200_000,
        "blocks up to {worst} ns off their sampling instants"
    );
    assert_eq!(a.stats().lost_frames, 0);
}

#[test]
fn blocks_lie_end_to_end_whatever_the_receive_latency() {
    // Receive latency of 0–3 ms (six periods), with stalls that deliver
    // a burst late, as a loaded machine does (frames still arrive in
    // order): each block still starts within a quarter period of where
    // its predecessor's spacing ends, and the clock sits at the earliest
    // receive times.
    let w = wire();
    let period = w.groups[0].period_ns() as i64;
    let mut a = Assembler::new(w.clone());
    let mut out = Vec::new();
    let mut x = 12345u64;
    let mut stall_until = 0i64;
    let mut prev = 0i64;
    let mut min_latency = i64::MAX;
    for k in 0..(20 * BLOCK_CAPACITY as u64) {
        // splitmix64
        x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = x;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        let sampled = 5_000_000_000 + k as i64 * period;
        if k % 700 == 350 {
            stall_until = sampled + 40_000_000;
        }
        let latency = (z % 3_000_000) as i64;
        let t = (sampled + latency).max(stall_until).max(prev);
        prev = t;
        min_latency = min_latency.min(t - sampled);
        a.push(&frame(&w, 0, k, t, 10.0), &mut out);
    }
    let b = blocks(&out);
    assert_eq!(b.len(), 20);
    for pair in b.windows(2) {
        let end = pair[0].t0_ns + i64::from(pair[0].n_samples) * period;
        assert!(
            (pair[1].t0_ns - end).abs() <= period / 4,
            "block {} starts {} ns from its predecessor's end",
            pair[1].seq,
            pair[1].t0_ns - end
        );
    }
    let last = b[b.len() - 1];
    let nominal = 5_000_000_000 + 19 * BLOCK_CAPACITY as i64 * period;
    let lag = last.t0_ns - nominal;
    assert!(
        (min_latency - period / 4..min_latency + 250_000).contains(&lag),
        "{lag} ns from the sampling instant (earliest receive {min_latency} ns after)"
    );
    assert_eq!(a.stats().lost_frames, 0);
    assert_eq!(a.stats().timeline_restarts, 0);
}

#[test]
fn a_receive_clock_stepped_back_starts_a_new_timeline() {
    let w = wire();
    let period = w.groups[0].period_ns() as i64;
    let mut a = Assembler::new(w.clone());
    let mut out = Vec::new();
    for k in 0..10u64 {
        a.push(
            &frame(&w, 0, k, 10_000_000_000 + k as i64 * period, 1.0),
            &mut out,
        );
    }
    // The wall clock is stepped back 5 s (NTP); the counter runs on.
    for k in 10..20u64 {
        a.push(
            &frame(&w, 0, k, 5_000_000_000 + k as i64 * period, 1.0),
            &mut out,
        );
    }
    a.flush(&mut out);
    let b = blocks(&out);
    assert_eq!(a.stats().timeline_restarts, 1);
    assert_eq!(b.len(), 2);
    assert_eq!(b[1].t0_ns, 5_000_000_000 + 10 * period);
    assert_eq!((b[0].n_samples, b[1].n_samples), (10, 10));
}
