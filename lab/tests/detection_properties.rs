//! Property tests of the pass detector: random consists, speeds, noise and
//! reversals, each checked against the simulator's truth.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use wayside_acquisition::LoadedSite;
use wayside_lab::accuracy::{count_events, run_cores};
use wayside_sim_rig::{Scenario, SiteModel};
use wayside_types::payload::DetectorEventKind;

fn random_scenario(rng: &mut StdRng, reverse: bool) -> String {
    let speed: f64 = if reverse {
        rng.random_range(6.0..20.0)
    } else {
        rng.random_range(6.0..200.0)
    };
    let increasing = rng.random::<bool>();
    let mut vehicles = String::new();
    let mut train_len = 0.0;
    for _ in 0..rng.random_range(1..5) {
        let wheelbase: f64 = rng.random_range(1.8..2.8);
        let centres: f64 = rng.random_range(7.0..18.0);
        let length = centres + wheelbase + rng.random_range(2.5..6.0);
        train_len += length;
        vehicles += &format!(
            "[[vehicle]]\nlength_m = {length:.2}\nbogie_centres_m = {centres:.2}\nwheelbase_m = {wheelbase:.2}\nwheel_load_kn = {:.1}\nimbalance_percent = {:.1}\n",
            rng.random_range(25.0..120.0),
            rng.random_range(-8.0..8.0),
        );
    }
    let mut text = format!(
        "purpose = \"random\"\nseed = {}\nspeed_kmh = {speed:.2}\ndirection = \"{}\"\nlead_in_s = 3.0\nlead_out_s = 4.0\nmax_duration_s = 300.0\n\
         [sensors]\nbridge_noise_kn = {:.2}\nbridge_zero_kn = {:.2}\nmains_uvv = {:.2}\ngain_error_percent = 0.3\n",
        rng.random::<u32>(),
        if increasing {
            "increasing"
        } else {
            "decreasing"
        },
        rng.random_range(0.1..1.0),
        rng.random_range(-3.0..3.0),
        rng.random_range(0.0..3.0),
    );
    if reverse {
        // Stop with the train over the site (its front past the cribs by
        // 1 m to its length less 1 m), stand, then go back.
        let v = speed / 3.6;
        // Distance from the train's start to the far end of the crib zone
        // (the reference site: cribs 0.15–2.25 m; the simulator starts the
        // front 3 s of travel before the site's edge, 1 m beyond its outermost sensor).
        let to_far_end = if increasing {
            0.15 + 1.0 + 2.1 + 3.0 * v
        } else {
            7.0 - 0.15 + 3.0 * v
        };
        let stop_at = to_far_end + rng.random_range(1.0..(train_len - 1.0).max(1.5));
        let brake_at = 1.0;
        let decel = v * v / (2.0 * (stop_at - v * brake_at));
        text += &format!(
            "[[phase]]\nat_s = {brake_at:.3}\nduration_s = {:.4}\naccel_mps2 = -{decel:.5}\n\
             [[phase]]\nat_s = {:.3}\nduration_s = 10.0\naccel_mps2 = -0.3\n",
            v / decel,
            brake_at + v / decel + rng.random_range(3.0..15.0)
        );
    }
    text + &vehicles
}

#[test]
fn random_trains_are_counted_exactly_and_noise_alone_makes_no_axle() {
    let site = LoadedSite::reference().expect("site");
    let model = SiteModel::build(&site.site).expect("model");
    let mut rng = StdRng::seed_from_u64(0x5EED_0001);
    for case in 0..12 {
        let text = random_scenario(&mut rng, false);
        let scenario = Scenario::from_toml_str(&text, "random").expect("scenario");
        let run = run_cores(&site, &model, &scenario, "random").expect("run");
        let truth = &run.truth.trains[0];
        let axles = count_events(&run, DetectorEventKind::Axle);
        let passes = count_events(&run, DetectorEventKind::PassStart);
        assert_eq!(passes, 1, "case {case}:\n{text}");
        assert_eq!(axles as u32, truth.axle_count, "case {case}:\n{text}");
        // Before the first axle and after the last only noise reached the
        // detector: no event may fall there.
        let (first, last) = ((truth.first_axle_s - 0.5) * 1e9, (truth.end_s - 0.1) * 1e9);
        for e in &run.events {
            if e.event_kind() == Some(DetectorEventKind::Axle) {
                assert!(
                    (e.t_ns as f64) > first && (e.t_ns as f64) < last,
                    "case {case}: axle outside the train"
                );
            }
        }
    }
}

#[test]
fn reversal_conserves_the_axle_count() {
    let site = LoadedSite::reference().expect("site");
    let model = SiteModel::build(&site.site).expect("model");
    let mut rng = StdRng::seed_from_u64(0x5EED_0002);
    let mut reversed = 0;
    for case in 0..10 {
        let text = random_scenario(&mut rng, true);
        let scenario = Scenario::from_toml_str(&text, "random-reverse").expect("scenario");
        let run = run_cores(&site, &model, &scenario, "random-reverse").expect("run");
        let truth = &run.truth.trains[0];
        let reached = truth
            .axles
            .iter()
            .filter(|a| a.station_times_s.iter().any(|s| !s.is_empty()))
            .count();
        let passes = count_events(&run, DetectorEventKind::PassStart);
        let axles = count_events(&run, DetectorEventKind::Axle);
        if truth.reverses {
            reversed += 1;
        }
        assert_eq!(passes, 1, "case {case}: one pass\n{text}");
        assert_eq!(
            axles, reached,
            "case {case}: axles in = axles counted\n{text}"
        );
    }
    assert!(reversed >= 5, "only {reversed} cases reversed");
}
