use std::f64::consts::PI;

use super::integrate::integrate;
use super::*;

const KMH: f64 = 1.0 / 3.6;

/// A flat placed so that its centre reaches the contact at `t_s`.
fn flat_at(length_m: f64, shape: FlatShape, t_s: f64, speed: f64, d: f64) -> Flat {
    Flat {
        length_m,
        shape,
        angle_rad: speed * t_s / (d / 2.0),
    }
}

/// One impact at 50 ms, run to 150 ms at full resolution.
fn one_impact(p: &ContactParams, length_m: f64, shape: FlatShape, speed: f64) -> ContactHistory {
    let f = flat_at(length_m, shape, 0.05, speed, p.wheel_diameter_m);
    match simulate_contact(p, &[f], speed, 0.15, 1.0 / p.step_s) {
        Ok(h) => h,
        Err(e) => panic!("simulation failed: {e}"),
    }
}

fn max_of(x: &[f64]) -> f64 {
    x.iter().copied().fold(f64::MIN, f64::max)
}

#[test]
fn depth_of_50mm_flat_on_920mm_wheel() {
    let f = Flat {
        length_m: 0.05,
        shape: FlatShape::Fresh,
        angle_rad: 0.0,
    };
    let d = f.depth_m(0.92) * 1e3;
    let w = Flat {
        shape: FlatShape::Worn,
        ..f
    }
    .depth_m(0.92)
        * 1e3;
    eprintln!("50 mm flat on 920 mm wheel: fresh depth {d:.4} mm, worn depth {w:.4} mm");
    assert!((d - 0.68).abs() <= 0.01, "{d}");
    assert!((w - 0.34).abs() <= 0.01, "{w}");
    // The radial profile has that depth at the centre and vanishes at
    // the edges; approx d − x²/2R in between.
    assert!((f.profile_m(0.0, 0.92) * 1e3 - d).abs() < 1e-9);
    assert_eq!(f.profile_m(0.026, 0.92), 0.0);
    let x = 0.015;
    let approx = f.depth_m(0.92) - x * x / 0.92;
    let err = (f.profile_m(x, 0.92) - approx).abs();
    eprintln!("radial deficit at 15 mm from the centre vs d − x²/2R: {err:.1e} m");
    assert!(err < 1e-6, "{err}");
    // Periodic in the circumference.
    let circ = PI * 0.92;
    assert!((f.profile_m(3.0 * circ + x, 0.92) - f.profile_m(x, 0.92)).abs() < 1e-12);
}

#[test]
fn contact_path_of_fresh_flat_tips_over_the_corners() {
    let d = 0.92;
    let r = d / 2.0;
    let f = Flat {
        length_m: 0.05,
        shape: FlatShape::Fresh,
        angle_rad: 1.0,
    };
    let path = match ContactPath::new(&[f], d) {
        Ok(p) => p,
        Err(e) => panic!("{e}"),
    };
    let gamma = (0.05 / d).asin();
    let mut worst = 0.0_f64;
    for k in -300..=300 {
        let x = k as f64 * 1e-4; // ±30 mm about the centre
        let expect = if (x / r).abs() < gamma {
            r * (1.0 - (gamma - (x / r).abs()).cos())
        } else {
            0.0
        };
        worst = worst.max((path.drop_m(r * 1.0 + x) - expect).abs());
    }
    eprintln!(
        "fresh 50 mm contact path: max drop {:.4} mm, worst error vs closed form {:.2e} m",
        path.max_drop_m() * 1e3,
        worst
    );
    assert!(worst < 2e-9, "{worst}");
    // Worn flat: the wheel bridges the middle and rides the flanks, so the
    // path is never deeper than the tread deficit.
    let w = Flat {
        shape: FlatShape::Worn,
        ..f
    };
    let wp = match ContactPath::new(&[w], d) {
        Ok(p) => p,
        Err(e) => panic!("{e}"),
    };
    let mut over = 0.0_f64;
    for k in -300..=300 {
        let s = r + k as f64 * 1e-4;
        over = over.max(wp.drop_m(s) - w.profile_m(s, d));
    }
    eprintln!(
        "worn 50 mm: tread depth {:.4} mm, contact path depth {:.4} mm, path − deficit ≤ {over:.1e} m",
        w.depth_m(d) * 1e3,
        wp.max_drop_m() * 1e3
    );
    assert!(over < 1e-9);
}

#[test]
fn impacts_repeat_every_revolution() {
    let p = ContactParams::default();
    let v = 60.0 * KMH;
    let f = Flat {
        length_m: 0.05,
        shape: FlatShape::Fresh,
        angle_rad: PI,
    };
    let h = match simulate_contact(&p, &[f], v, 1.0, 1.0 / p.step_s) {
        Ok(h) => h,
        Err(e) => panic!("{e}"),
    };
    let circ = PI * p.wheel_diameter_m;
    let period = circ / v;
    eprintln!(
        "circumference {circ:.4} m, period at 60 km/h {period:.6} s, impacts {:?}",
        h.impact_times_s
    );
    assert!(h.impact_times_s.len() >= 5);
    for w in h.impact_times_s.windows(2) {
        let rel = ((w[1] - w[0]) - period).abs() / period;
        assert!(rel < 1e-6, "{rel}");
    }
    // The force history itself repeats: the peak near each impact, and
    // where it falls relative to the impact.
    let mut peaks = Vec::new();
    for &t in &h.impact_times_s {
        let i0 = ((t - 0.005) * h.rate_hz) as usize;
        let i1 = (((t + 0.010) * h.rate_hz) as usize).min(h.force_n.len());
        if i1 <= i0 + 1 || i1 < ((t + 0.010) * h.rate_hz) as usize {
            continue; // window runs past the end
        }
        let (k, pk) = h.force_n[i0..i1]
            .iter()
            .copied()
            .enumerate()
            .fold((0, f64::MIN), |a, (k, x)| if x > a.1 { (k, x) } else { a });
        peaks.push((h.time_s(i0 + k) - t, pk));
    }
    for (dt, pk) in &peaks {
        eprintln!(
            "  peak {:.1} kN at {:+.3} ms from the flat centre",
            pk / 1e3,
            dt * 1e3
        );
    }
    assert!(peaks.len() >= 5);
    let (dt0, pk0) = peaks[0];
    for &(dt, pk) in &peaks[1..] {
        assert!((dt - dt0).abs() <= 2.0 * p.step_s + 1e-12, "{dt} vs {dt0}");
        assert!((pk - pk0).abs() / pk0 < 0.02, "{pk} vs {pk0}");
    }
}

#[test]
fn fresh_50mm_flat_at_60kmh_bridge_sees_well_over_static() {
    let p = ContactParams::default();
    let v = 60.0 * KMH;
    let h = one_impact(&p, 0.05, FlatShape::Fresh, v);
    let crib = max_of(&low_pass(&h.force_n, h.rate_hz, CRIB_BRIDGE_BANDWIDTH_HZ));
    let p2 = max_of(&low_pass(&h.force_n, h.rate_hz, P2_BANDWIDTH_HZ));
    let p0 = p.static_load_n;
    eprintln!(
        "fresh 50 mm, 60 km/h, 100 kN, 750 kg: P1 (unfiltered) peak {:.1} kN = {:.2}×, \
         crib bridge ({CRIB_BRIDGE_BANDWIDTH_HZ} Hz) peak {:.1} kN = {:.2}×, \
         P2 ({P2_BANDWIDTH_HZ} Hz) peak {:.1} kN = {:.2}×, min {:.1} kN; \
         critical speed {:.2} m/s = {:.1} km/h; P1 mode {:.0} Hz, P2 mode {:.1} Hz",
        h.peak_n / 1e3,
        h.peak_n / p0,
        crib / 1e3,
        crib / p0,
        p2 / 1e3,
        p2 / p0,
        h.min_n / 1e3,
        critical_speed_mps(&p),
        critical_speed_mps(&p) * 3.6,
        p.p1_frequency_hz(),
        p.p2_frequency_hz()
    );
    assert!(crib >= 1.5 * p0, "{crib}");
    assert!(p2 >= 1.5 * p0, "{p2}");
    assert!(h.peak_n >= crib && crib >= p2);
    assert_eq!(
        h.min_n, 0.0,
        "the wheel should leave the rail above the critical speed"
    );
    // Worn flat of the same length, for the record.
    let w = one_impact(&p, 0.05, FlatShape::Worn, v);
    let wc = max_of(&low_pass(&w.force_n, w.rate_hz, CRIB_BRIDGE_BANDWIDTH_HZ));
    eprintln!(
        "worn 50 mm, 60 km/h: P1 peak {:.1} kN, crib bridge peak {:.1} kN, min {:.1} kN",
        w.peak_n / 1e3,
        wc / 1e3,
        w.min_n / 1e3
    );
    assert!(wc < crib);
    // For comparison: driving the model with the radial deficit itself
    // (d − x²/2R) instead of the contact path.
    let f = flat_at(0.05, FlatShape::Fresh, 0.05, v, p.wheel_diameter_m);
    let radial = |s: f64| f.profile_m(s, p.wheel_diameter_m);
    let run = match integrate(&p, &radial, v, 0.15, 1.0 / p.step_s) {
        Ok(r) => r,
        Err(e) => panic!("{e}"),
    };
    eprintln!(
        "same flat driven by the radial deficit instead: P1 {:.1} kN, crib {:.1} kN, P2 band {:.1} kN",
        run.peak_n / 1e3,
        max_of(&low_pass(
            &run.force_n,
            1.0 / p.step_s,
            CRIB_BRIDGE_BANDWIDTH_HZ
        )) / 1e3,
        max_of(&low_pass(&run.force_n, 1.0 / p.step_s, P2_BANDWIDTH_HZ)) / 1e3
    );
}

#[test]
fn longer_flats_hit_harder() {
    let p = ContactParams::default();
    let v = 60.0 * KMH;
    let (mut last, mut last_p2) = (0.0, 0.0);
    for l in [0.03, 0.05, 0.07] {
        let h = one_impact(&p, l, FlatShape::Fresh, v);
        let crib = max_of(&low_pass(&h.force_n, h.rate_hz, CRIB_BRIDGE_BANDWIDTH_HZ));
        let p2 = max_of(&low_pass(&h.force_n, h.rate_hz, P2_BANDWIDTH_HZ));
        eprintln!(
            "fresh {:.0} mm at 60 km/h: P1 {:.1} kN, crib bridge {:.1} kN, P2 band {:.1} kN",
            l * 1e3,
            h.peak_n / 1e3,
            crib / 1e3,
            p2 / 1e3
        );
        assert!(crib > last, "{crib} after {last}");
        assert!(p2 > last_p2, "{p2} after {last_p2}");
        (last, last_p2) = (crib, p2);
    }
}

#[test]
fn round_wheel_stays_at_static_load() {
    let p = ContactParams::default();
    let h = match simulate_contact(&p, &[], 80.0 * KMH, 0.5, 20_000.0) {
        Ok(h) => h,
        Err(e) => panic!("{e}"),
    };
    let p0 = p.static_load_n;
    let worst = h
        .force_n
        .iter()
        .map(|f| (f - p0).abs() / p0)
        .fold(0.0, f64::max);
    let worst = worst.max((h.peak_n - p0) / p0).max((p0 - h.min_n) / p0);
    eprintln!("round wheel, 80 km/h, 0.5 s: worst deviation from static {worst:.2e} (relative)");
    assert!(worst < 0.005);
    assert!(h.impact_times_s.is_empty());
    assert_eq!(h.force_n.len(), 10_001);
}

#[test]
fn below_critical_speed_impact_grows_with_speed() {
    let p = ContactParams::default();
    let vc = critical_speed_mps(&p);
    eprintln!("critical speed {vc:.3} m/s = {:.1} km/h", vc * 3.6);
    assert!((vc * 3.6 - 28.5).abs() < 1.5, "{vc}");
    eprintln!(" km/h   P1 kN   crib kN   P2-band kN   min kN   (fresh 50 mm)");
    let mut rows = Vec::new();
    for kmh in [5.0, 10.0, 20.0, 25.0, 30.0, 40.0, 60.0, 80.0, 100.0, 120.0] {
        let h = one_impact(&p, 0.05, FlatShape::Fresh, kmh * KMH);
        let crib = max_of(&low_pass(&h.force_n, h.rate_hz, CRIB_BRIDGE_BANDWIDTH_HZ));
        let p2 = max_of(&low_pass(&h.force_n, h.rate_hz, P2_BANDWIDTH_HZ));
        eprintln!(
            "{kmh:5.0} {:7.1} {:9.1} {:12.1} {:8.1}",
            h.peak_n / 1e3,
            crib / 1e3,
            p2 / 1e3,
            h.min_n / 1e3
        );
        rows.push((kmh, h.peak_n, crib, p2, h.min_n));
    }
    let p0 = p.static_load_n;
    let at = |k: f64| rows.iter().find(|r| r.0 == k).copied();
    let (Some(r10), Some(r20)) = (at(10.0), at(20.0)) else {
        panic!("rows")
    };
    // The impact (P1) increment above static, unfiltered and as a crib
    // bridge sees it, grows with speed below the critical speed. (The
    // P2-band increment does not, for a flat this long at such speeds:
    // at 10 km/h the flat takes 18 ms to pass, longer than the 16 ms P2
    // period, so to the P2 mode it is a slow dip rather than a kink.)
    eprintln!(
        "increments 10 → 20 km/h: P1 {:.1} → {:.1} kN, crib {:.1} → {:.1} kN",
        (r10.1 - p0) / 1e3,
        (r20.1 - p0) / 1e3,
        (r10.2 - p0) / 1e3,
        (r20.2 - p0) / 1e3
    );
    assert!(r20.1 - p0 > 1.5 * (r10.1 - p0), "P1 {} vs {}", r20.1, r10.1);
    assert!(
        r20.2 - p0 > 1.3 * (r10.2 - p0),
        "crib {} vs {}",
        r20.2,
        r10.2
    );
    // Fastest: the wheel keeps contact through the first half of the flat
    // (it only unloads by v²/(aR) of P0 there); what unloading there is
    // comes from the P1 ringing after the impact.
    let r5 = at(5.0).map_or(0.0, |r| r.4);
    assert!(r5 > 0.0 && r10.4 > 0.0);
}

#[test]
fn integrator_matches_jenkins_p2_formula_for_a_dip() {
    // A long, shallow V dip entered and left smoothly: the wheel path
    // turns from falling at α·v to rising at α·v at the joint, a total
    // angle 2α, without the wheel leaving the rail.
    let p = ContactParams::default();
    let v = 80.0 * KMH;
    let alpha = 0.004;
    let s0 = 2.0; // joint position, m
    let ramp = 1.0; // entry/exit smoothing length, m
    // Slope profile: 0 → α smoothly over `ramp` before s0 − ramp … then
    // constant α to the joint, −α after, back to 0 smoothly.
    let slope = move |s: f64| {
        let x = s - s0;
        let smooth = |u: f64| {
            let u = u.clamp(0.0, 1.0);
            u * u * (3.0 - 2.0 * u)
        };
        if x < 0.0 {
            alpha * smooth((x + 2.0 * ramp) / ramp)
        } else {
            -alpha * smooth((2.0 * ramp - x) / ramp)
        }
    };
    // Integrate the slope to a path on a fine grid.
    let ds = 1e-4;
    let n = (6.0 / ds) as usize;
    let mut z = vec![0.0; n + 1];
    for i in 0..n {
        let s = i as f64 * ds;
        z[i + 1] = z[i] + ds * 0.5 * (slope(s) + slope(s + ds));
    }
    let path = move |s: f64| {
        let u = (s / ds).clamp(0.0, n as f64 - 1.0);
        let i = u.floor() as usize;
        z[i] + (u - i as f64) * (z[i + 1] - z[i])
    };
    let run = match integrate(&p, &path, v, s0 / v + 0.1, 1.0 / p.step_s) {
        Ok(r) => r,
        Err(e) => panic!("{e}"),
    };
    let p2 = max_of(&low_pass(&run.force_n, 1.0 / p.step_s, P2_BANDWIDTH_HZ));
    // Jenkins' formula puts the dip in the track, so the track mass
    // starts the P2 motion with the whole change of path velocity. Here
    // the irregularity lies between wheel and rail (as a flat does), and
    // the contact impulse shares that change between the masses: the
    // track takes m_u/(m_u+m_t) of it, and the P2 increment is smaller by
    // that factor.
    let jenkins = p2_estimate_n(&p, 2.0 * alpha, v);
    let share = p.unsprung_kg / (p.unsprung_kg + p.track_mass_kg);
    let p0 = p.static_load_n;
    let expect = p0 + share * (jenkins - p0);
    let rel = (p2 - expect) / (expect - p0);
    eprintln!(
        "dip 2α = {} rad at 80 km/h: simulated P2 {:.1} kN (P1 {:.1} kN); Jenkins formula {:.1} kN, \
         × track share {share:.3} → {:.1} kN; increment error {:+.1} %",
        2.0 * alpha,
        p2 / 1e3,
        run.peak_n / 1e3,
        jenkins / 1e3,
        expect / 1e3,
        rel * 100.0
    );
    assert!(run.min_n > 0.0);
    assert!(rel.abs() < 0.05, "{rel}");
}

#[test]
fn low_pass_is_unity_at_dc_and_minus_3db_at_cutoff() {
    let fs = 10_000.0;
    let dc = low_pass(&[5.0; 1000], fs, 200.0);
    assert!(dc.iter().all(|x| (x - 5.0).abs() < 1e-9));
    let amp = |f: f64| {
        let x: Vec<f64> = (0..20_000)
            .map(|i| (2.0 * PI * f * i as f64 / fs).sin())
            .collect();
        let y = low_pass(&x, fs, 200.0);
        max_of(&y[5000..15_000])
    };
    let (a_c, a_hi) = (amp(200.0), amp(2000.0));
    eprintln!("low-pass 200 Hz at 10 kHz: gain at 200 Hz {a_c:.4}, at 2 kHz {a_hi:.2e}");
    assert!((a_c - 0.5_f64.sqrt()).abs() < 0.01);
    assert!(a_hi < 1e-3);
    // Unusable settings leave the signal alone.
    assert_eq!(low_pass(&[1.0, 2.0], fs, 6000.0), vec![1.0, 2.0]);
    assert_eq!(low_pass(&[1.0, 2.0], fs, f64::NAN), vec![1.0, 2.0]);
}

#[test]
fn bad_parameters_are_errors() {
    let f = [Flat {
        length_m: 0.05,
        shape: FlatShape::Fresh,
        angle_rad: 1.0,
    }];
    let ok = ContactParams::default();
    assert!(simulate_contact(&ok, &f, 10.0, 0.01, 1e4).is_ok());
    let bad_params = [
        ContactParams {
            unsprung_kg: 0.0,
            ..ok
        },
        ContactParams {
            unsprung_kg: -750.0,
            ..ok
        },
        ContactParams {
            track_mass_kg: 0.0,
            ..ok
        },
        ContactParams { step_s: 0.0, ..ok },
        ContactParams {
            step_s: -1e-6,
            ..ok
        },
        ContactParams {
            step_s: f64::NAN,
            ..ok
        },
        ContactParams { step_s: 1e-3, ..ok },
        ContactParams {
            wheel_diameter_m: 0.0,
            ..ok
        },
        ContactParams {
            static_load_n: -1.0,
            ..ok
        },
        ContactParams {
            hertz_n_m15: 0.0,
            ..ok
        },
        ContactParams {
            track_stiffness_n_m: f64::INFINITY,
            ..ok
        },
        ContactParams {
            track_damping_ns_m: -1.0,
            ..ok
        },
    ];
    for p in bad_params {
        let e = simulate_contact(&p, &f, 10.0, 0.01, 1e4);
        eprintln!("{:?}", e.as_ref().err().map(|e| e.to_string()));
        assert!(e.is_err(), "{p:?}");
    }
    for (v, dur, rate) in [
        (0.0, 0.01, 1e4),
        (-5.0, 0.01, 1e4),
        (f64::NAN, 0.01, 1e4),
        (10.0, 0.0, 1e4),
        (10.0, 0.01, 0.0),
    ] {
        assert!(
            simulate_contact(&ok, &f, v, dur, rate).is_err(),
            "{v} {dur} {rate}"
        );
    }
    for bad in [0.0, -0.01, 0.5, f64::NAN] {
        let g = [Flat {
            length_m: bad,
            ..f[0]
        }];
        assert!(simulate_contact(&ok, &g, 10.0, 0.01, 1e4).is_err(), "{bad}");
    }
    let g = [Flat {
        angle_rad: f64::INFINITY,
        ..f[0]
    }];
    assert!(simulate_contact(&ok, &g, 10.0, 0.01, 1e4).is_err());
    // Too fast for the step to cross the flat in 20 steps.
    assert!(matches!(
        simulate_contact(&ok, &f, 600.0, 0.01, 1e4),
        Err(ContactError::StepTooCoarse { .. })
    ));
    assert!(matches!(
        simulate_contact(&ok, &f, 10.0, 1e4, 1e4),
        Err(ContactError::TooManySteps { .. })
    ));
    assert!(
        critical_speed_mps(&ContactParams {
            unsprung_kg: 0.0,
            ..ok
        })
        .is_nan()
    );
}
