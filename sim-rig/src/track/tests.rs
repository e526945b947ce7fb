use super::*;

const P: f64 = 100e3;
const XA: f64 = 0.15;
const XB: f64 = 0.45;

/// 60E1 at 0.60 m, pads 150 MN/m, ballast 80 MN/m per rail seat.
fn site() -> TrackModel {
    TrackModel::new(TrackParams::default()).expect("default params are valid")
}

/// Same layout, supports at 24 MN/m so that k/s = 40 MN/m².
fn soft_site() -> TrackModel {
    let p = TrackParams::centred(RailSection::uic60e1(), 0.60, 48e6, 48e6);
    TrackModel::new(p).expect("valid params")
}

#[test]
fn layout_puts_the_site_crib_in_the_middle() {
    let m = site();
    let xs = m.sleeper_positions_m();
    assert_eq!(xs.len(), 60);
    assert!(xs.iter().any(|x| x.abs() < 1e-9));
    assert!(xs.iter().any(|x| (x - 0.6).abs() < 1e-9));
    assert!((xs[0] + 17.4).abs() < 1e-9 && (xs[59] - 18.0).abs() < 1e-9);
    let k = m.params().support_stiffness_n_m();
    eprintln!(
        "support {:.2} MN/m, modulus {:.2} MN/m²",
        k / 1e6,
        m.params().equivalent_modulus_n_m2() / 1e6
    );
}

#[test]
fn crib_shear_single_load_reads_the_load() {
    let s = site().solve(&[(0.30, P)]);
    let diff = s.shear_n(XA) - s.shear_n(XB);
    eprintln!(
        "test1: V(0.15) = {:.3} kN, V(0.45) = {:.3} kN, diff = {:.6} kN ({:.5} % error)",
        s.shear_n(XA) / 1e3,
        s.shear_n(XB) / 1e3,
        diff / 1e3,
        (diff - P).abs() / P * 100.0
    );
    assert!((diff - P).abs() < 0.005 * P);
}

#[test]
fn crib_shear_ignores_a_neighbouring_load() {
    let m = site();
    let one = m.solve(&[(0.30, P)]);
    let two = m.solve(&[(0.30, P), (2.10, P)]);
    let d1 = one.shear_n(XA) - one.shear_n(XB);
    let d2 = two.shear_n(XA) - two.shear_n(XB);
    eprintln!(
        "test2: change from second load = {:.3e} N ({:.2e} % of P)",
        d2 - d1,
        (d2 - d1).abs() / P * 100.0
    );
    assert!((d2 - d1).abs() < 0.005 * P);
}

#[test]
fn winkler_model_underreads_the_crib() {
    let p = TrackParams::default();
    let k = p.equivalent_modulus_n_m2();
    let (e, i) = (p.rail.e_pa, p.rail.i_m4);
    let diff = winkler::shear(P, k, e, i, -0.15) - winkler::shear(P, k, e, i, 0.15);
    eprintln!(
        "test3: Winkler (k = {:.1} MN/m²) crib shear difference = {:.4} P",
        k / 1e6,
        diff / P
    );
    assert!(diff / P < 0.9 && diff / P > 0.7);
}

#[test]
fn winkler_closed_form_60e1() {
    let r = RailSection::uic60e1();
    let k = 40e6;
    let b = winkler::beta(k, r.e_pa, r.i_m4);
    let w0 = winkler::deflection(P, k, r.e_pa, r.i_m4, 0.0);
    let m0 = winkler::moment(P, k, r.e_pa, r.i_m4, 0.0);
    eprintln!(
        "test4: beta = {b:.4} 1/m, w0 = {:.4} mm, M0 = {:.3} kN·m",
        w0 * 1e3,
        m0 / 1e3
    );
    assert!((b - 1.119).abs() < 0.005);
    assert!((w0 * 1e3 - 1.40).abs() < 0.02);
    assert!((m0 / 1e3 - 22.3).abs() < 0.2);
    // V = dM/dx, and the jump at the load is −P.
    let h = 1e-5;
    let x = 0.4;
    let dm = (winkler::moment(P, k, r.e_pa, r.i_m4, x + h)
        - winkler::moment(P, k, r.e_pa, r.i_m4, x - h))
        / (2.0 * h);
    assert!((dm - winkler::shear(P, k, r.e_pa, r.i_m4, x)).abs() < 1.0);
    let jump =
        winkler::shear(P, k, r.e_pa, r.i_m4, 1e-9) - winkler::shear(P, k, r.e_pa, r.i_m4, -1e-9);
    assert!((jump + P).abs() < 1e-3);
}

#[test]
fn discrete_deflection_matches_winkler_on_average() {
    let m = soft_site();
    assert!((m.params().equivalent_modulus_n_m2() - 40e6).abs() < 1.0);
    let r = m.params().rail;
    let w_winkler = winkler::deflection(P, 40e6, r.e_pa, r.i_m4, 0.0);
    let ws: Vec<f64> = (0..13)
        .map(|k| {
            let x = 0.6 * k as f64 / 12.0;
            m.solve(&[(x, P)]).deflection_m(x)
        })
        .collect();
    let mean = ws.iter().sum::<f64>() / ws.len() as f64;
    eprintln!(
        "test5: discrete deflection under load: at sleeper {:.4} mm, mid-bay {:.4} mm, mean {:.4} mm; Winkler {:.4} mm ({:+.2} %)",
        ws[0] * 1e3,
        ws[6] * 1e3,
        mean * 1e3,
        w_winkler * 1e3,
        (mean / w_winkler - 1.0) * 100.0
    );
    assert!((mean / w_winkler - 1.0).abs() < 0.05);
}

#[test]
fn discrete_moment_matches_winkler_roughly() {
    let m = soft_site();
    let r = m.params().rail;
    let m_winkler = winkler::moment(P, 40e6, r.e_pa, r.i_m4, 0.0);
    let at_sleeper = m.solve(&[(0.0, P)]).moment_nm(0.0);
    let mid_bay = m.solve(&[(0.3, P)]).moment_nm(0.3);
    eprintln!(
        "discrete moment under load: at sleeper {:.3} kN·m, mid-bay {:.3} kN·m; Winkler {:.3} kN·m",
        at_sleeper / 1e3,
        mid_bay / 1e3,
        m_winkler / 1e3
    );
    assert!(at_sleeper > 0.0 && mid_bay > at_sleeper);
    let mean = 0.5 * (at_sleeper + mid_bay);
    assert!((mean / m_winkler - 1.0).abs() < 0.1);
}

#[test]
fn crib_influence_line_is_a_box_over_the_crib() {
    let t0 = std::time::Instant::now();
    let m = site();
    let line = m.crib_shear_influence(XA, XB, -3.0, 3.0, 0.005);
    let elapsed = t0.elapsed();
    assert_eq!(line.values.len(), 1201);
    let centre = line.at(0.30);
    let far = line
        .values
        .iter()
        .enumerate()
        .map(|(k, v)| (line.x0_m + k as f64 * line.dx_m, *v))
        .filter(|(x, _)| (x - 0.30).abs() >= 0.6)
        .map(|(_, v)| v.abs())
        .fold(0.0, f64::max);
    eprintln!(
        "test6: build + 1201-point influence line in {:.1} ms; centre {centre:.6}, max |far| {far:.2e}; \
         at A−dx {:.4}, A {:.4}, A+dx {:.4}; at B−dx {:.4}, B {:.4}, B+dx {:.4}",
        elapsed.as_secs_f64() * 1e3,
        line.at(XA - 0.005),
        line.at(XA),
        line.at(XA + 0.005),
        line.at(XB - 0.005),
        line.at(XB),
        line.at(XB + 0.005),
    );
    assert!((centre - 1.0).abs() < 0.01);
    assert!(far < 0.02);
    // Rises through 0.5 at A and falls through it at B, within one step.
    assert!(line.at(XA - 0.005) < 0.5 && line.at(XA + 0.005) > 0.5);
    assert!(line.at(XB - 0.005) > 0.5 && line.at(XB + 0.005) < 0.5);
    assert!((line.at(XA) - 0.5).abs() < 0.01 && (line.at(XB) - 0.5).abs() < 0.01);
    assert_eq!(line.at(-3.5), 0.0);
    assert_eq!(line.at(3.5), 0.0);
}

#[test]
fn support_reactions_balance_the_load() {
    let m = site();
    let loads = [(0.30, P), (2.10, 80e3), (-1.234, 55e3)];
    let s = m.solve(&loads);
    let total: f64 = s.support_reactions_n().iter().map(|(_, r)| r).sum();
    let applied: f64 = loads.iter().map(|(_, p)| p).sum();
    eprintln!(
        "test7: reactions {total:.6} N vs loads {applied:.1} N (rel {:.2e})",
        (total - applied).abs() / applied
    );
    assert!((total - applied).abs() / applied < 1e-6);
    // The moment of the reactions balances the moment of the loads too.
    let mr: f64 = s.support_reactions_n().iter().map(|(x, r)| x * r).sum();
    let ml: f64 = loads.iter().map(|(x, p)| x * p).sum();
    assert!((mr - ml).abs() < 1e-6 * applied);
}

#[test]
fn invalid_parameters_are_rejected() {
    let ok = TrackParams::default();
    let cases = [
        TrackParams {
            sleeper_spacing_m: 0.0,
            ..ok
        },
        TrackParams {
            sleeper_spacing_m: -0.6,
            ..ok
        },
        TrackParams {
            sleeper_spacing_m: f64::NAN,
            ..ok
        },
        TrackParams {
            elements_per_bay: 3,
            ..ok
        },
        TrackParams { sleepers: 1, ..ok },
        TrackParams {
            sleepers: usize::MAX,
            ..ok
        },
        TrackParams {
            pad_stiffness_n_m: f64::INFINITY,
            ..ok
        },
        TrackParams {
            ballast_stiffness_n_m: f64::NAN,
            ..ok
        },
        TrackParams {
            ballast_stiffness_n_m: 0.0,
            ..ok
        },
        TrackParams {
            first_sleeper_x_m: f64::NEG_INFINITY,
            ..ok
        },
        TrackParams {
            rail: RailSection {
                i_m4: -1.0,
                ..ok.rail
            },
            ..ok
        },
        TrackParams {
            rail: RailSection {
                e_pa: f64::NAN,
                ..ok.rail
            },
            ..ok
        },
    ];
    for p in cases {
        let r = TrackModel::new(p);
        eprintln!("test8: {:?}", r.as_ref().err().map(|e| e.to_string()));
        assert!(r.is_err());
    }
    assert!(TrackModel::new(ok).is_ok());
}

#[test]
fn crib_bridge_sensitivity() {
    let r60 = RailSection::uic60e1();
    let r50 = RailSection::jis50n();
    let s60 = crib_bridge_uvv(10e3, 0.0, &r60, 2.0);
    let s50 = crib_bridge_uvv(10e3, 0.0, &r50, 2.0);
    eprintln!("bridge: 60E1 {s60:.3} µV/V per 10 kN, 50N {s50:.3} µV/V per 10 kN (GF 2)");
    assert!((s60 - 27.8).abs() < 0.05);
    // Only the difference matters.
    assert!((crib_bridge_uvv(60e3, 50e3, &r60, 2.0) - s60).abs() < 1e-9);
    let s = site().solve(&[(0.30, P)]);
    let uvv = crib_bridge_uvv(s.shear_n(XA), s.shear_n(XB), &r60, 2.0);
    assert!((uvv - 10.0 * s60).abs() < 0.01 * 10.0 * s60);
}

#[test]
fn results_do_not_depend_on_the_mesh() {
    let base = TrackParams::default();
    let loads = [(0.3, P), (1.337, 70e3)];
    let probes = [0.0, 0.1, 0.3, 0.45, 0.8, 1.2, 1.337, 1.5];
    let reference = TrackModel::new(TrackParams {
        elements_per_bay: 8,
        ..base
    })
    .expect("valid")
    .solve(&loads);
    for epb in [4, 5, 11] {
        let s = TrackModel::new(TrackParams {
            elements_per_bay: epb,
            ..base
        })
        .expect("valid")
        .solve(&loads);
        for &x in &probes {
            let dw = (s.deflection_m(x) - reference.deflection_m(x)).abs();
            let dm = (s.moment_nm(x) - reference.moment_nm(x)).abs();
            assert!(
                dw < 1e-9 * 1e-3 + 1e-7 * reference.deflection_m(x).abs(),
                "w at {x} with {epb}/bay"
            );
            assert!(dm < 1e-6 * P, "M at {x} with {epb}/bay: {dm}");
        }
        for &x in &[0.1, 0.45, 0.8, 1.2, 1.5] {
            let dv = (s.shear_n(x) - reference.shear_n(x)).abs();
            assert!(dv < 1e-6 * P, "V at {x} with {epb}/bay: {dv}");
        }
    }
}

#[test]
fn shear_is_the_slope_of_the_moment_and_fields_are_continuous() {
    let s = site().solve(&[(0.30, P), (0.337, 20e3)]);
    let h = 1e-6;
    for &x in &[0.01, 0.15, 0.2, 0.33, 0.5, 0.59, 0.75, 1.0, -0.4] {
        let dm = (s.moment_nm(x + h) - s.moment_nm(x - h)) / (2.0 * h);
        assert!(
            (dm - s.shear_n(x)).abs() < 1e-4 * P,
            "x = {x}: dM/dx {dm} vs V {}",
            s.shear_n(x)
        );
    }
    // Across element boundaries (every 0.075 m) deflection and moment are
    // continuous; at the loads only the shear jumps, by −P.
    for &x in &[0.075, 0.225, 0.3, 0.525] {
        // 2h times a slope of order 1e-3 leaves ~2e-9 m.
        assert!((s.deflection_m(x - h) - s.deflection_m(x + h)).abs() < 1e-8);
        assert!((s.moment_nm(x - h) - s.moment_nm(x + h)).abs() < 1.0);
    }
    let jump = s.shear_n(0.3 + h) - s.shear_n(0.3 - h);
    assert!((jump + P).abs() < 1e-3 * P);
    // And at a sleeper it jumps up by the reaction.
    let r0 = s
        .support_reactions_n()
        .iter()
        .find(|(x, _)| x.abs() < 1e-9)
        .map(|(_, r)| *r)
        .expect("sleeper at 0");
    let jump = s.shear_n(h) - s.shear_n(-h);
    assert!((jump - r0).abs() < 1e-3 * P);
    // Beyond the free ends nothing is carried.
    assert_eq!(s.shear_n(30.0), 0.0);
    assert!(s.deflection_m(-30.0).is_nan());
}

#[test]
fn deflection_influence_is_reciprocal() {
    let m = site();
    let line = m.deflection_influence(0.3, -2.0, 2.0, 0.01);
    let w = m.solve(&[(0.3, 1.0)]);
    for &y in &[-1.5, -0.2, 0.0, 0.3, 0.77, 1.9] {
        let a = line.at(y);
        let b = w.deflection_m(y);
        assert!(
            (a - b).abs() < 1e-6 * b.abs().max(1e-12),
            "y = {y}: {a} vs {b}"
        );
    }
    let ml = m.moment_influence(0.3, -2.0, 2.0, 0.01);
    assert!(ml.at(0.3) > 0.0);
    assert!((ml.at(0.3) - m.solve(&[(0.3, 1.0)]).moment_nm(0.3)).abs() < 1e-9);
}

#[test]
fn presets_and_serde_names() {
    assert_eq!(RailSection::by_name("60E1"), Some(RailSection::uic60e1()));
    assert_eq!(RailSection::by_name("60e1"), Some(RailSection::uic60e1()));
    assert_eq!(RailSection::by_name("50N"), Some(RailSection::jis50n()));
    assert_eq!(RailSection::by_name("JIS 50N"), Some(RailSection::jis50n()));
    assert_eq!(RailSection::by_name("UIC54"), None);
    let empty = InfluenceLine {
        x0_m: 0.0,
        dx_m: 0.0,
        values: Vec::new(),
    };
    assert_eq!(empty.at(0.0), 0.0);
    let bad = site().crib_shear_influence(XA, XB, 0.0, 1.0, 0.0);
    assert!(bad.values.is_empty());
    let reversed = site().crib_shear_influence(XA, XB, 1.0, 0.0, 0.1);
    assert_eq!(reversed.values.len(), 11);
}
