//! The depot's condition monitoring against the fleet simulator's truth
//! over many random fleets: the month of `scenarios/fleet/network-30d.toml`
//! under other seeds (`WAYSIDE_FLEET_SEEDS`, default `1,2,3,4,5`), each
//! stored into SQLite as the tests store it. Per seed: the cases, those
//! on healthy vehicles (per 10,000 vehicle passes), whether each injected
//! defect opened its case on its wheel or vehicle, the flat's prediction
//! a week ahead, the bearing trend's lead, the drifting site's flag and
//! bias error, the lubrication's error.
//!
//! `cargo bench -p wayside-depot --bench fleet` (figures in BENCHMARKS.md).

use wayside_depot::StoreUrl;
use wayside_depot::cases::list_cases;
use wayside_sim_rig::fleet::generate;

// The tests' feed, shared so that the bench measures what they assert.
#[path = "../tests/fleet/feed.rs"]
mod feed;

fn main() {
    let seeds: Vec<u64> = std::env::var("WAYSIDE_FLEET_SEEDS")
        .unwrap_or_else(|_| "1,2,3,4,5".into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    println!(
        "{:>5} {:>6} {:>6} {:>7} {:>9} {:>8} {:>9} {:>10} {:>9} {:>9} {:>7}",
        "seed",
        "ingest",
        "cases",
        "false",
        "/10k vp",
        "found",
        "flat d",
        "bearing h",
        "flag +d",
        "bias err",
        "lube"
    );
    let (mut false_total, mut passes_total) = (0usize, 0u64);
    for seed in seeds {
        let mut plan = feed::plan();
        plan.seed = seed;
        let truth = generate(&plan, |_| Ok::<(), std::convert::Infallible>(())).expect("truth");
        let dir = tempfile::tempdir().expect("tmp");
        let store = StoreUrl::from(dir.path().join("depot.db"));
        let seen = feed::feed(&store, &plan, &truth);
        let all = list_cases(&store, false, None, None).expect("cases");
        let false_list: Vec<String> = feed::false_cases(&all, &truth)
            .iter()
            .map(|c| {
                format!(
                    "{} {} level {} max {:?}",
                    c.kind, c.subject, c.level, c.max_value
                )
            })
            .collect();
        let false_cases = false_list.len();
        let found = truth
            .defects
            .iter()
            .filter(|d| {
                all.iter().any(|c| {
                    c.kind == feed::expected_kind(&d.kind).as_str()
                        && c.vehicle_number == d.vehicle_number
                        && d.wheel_key.as_ref().is_none_or(|k| *k == c.subject)
                })
            })
            .count();
        let bearing = feed::defect(&truth, "warm_bearing");
        let tripped = feed::first(bearing, |r| r.2 >= 94.4);
        let lead_h = all
            .iter()
            .filter(|c| Some(&c.subject) == bearing.wheel_key.as_ref() && c.kind == "hot_bearing")
            .map(|c| (tripped - c.opened_ns) as f64 / 3.6e12)
            .fold(f64::NEG_INFINITY, f64::max);
        let health = feed::health(&store, &truth, &plan);
        let flag = health
            .iter()
            .find(|h| h.drifting.as_ref().is_some_and(|b| b.flagged))
            .map(|h| f64::from(h.day) - feed::one_percent_day(&plan));
        let bias_err = health
            .iter()
            .filter_map(|h| Some((h.drifting.as_ref()?.bias_percent - h.true_percent).abs()))
            .fold(0.0, f64::max);
        let other_flags: usize = health.iter().map(|h| h.others_flagged.len()).sum();
        let lube = feed::lubrication(&store, &truth, &plan)
            .iter()
            .map(|(_, _, m, t)| m.map_or(f64::INFINITY, |m| (m - t).abs()))
            .fold(0.0, f64::max);
        false_total += false_cases;
        passes_total += truth.vehicle_passes;
        let show = |x: Option<f64>| x.map_or_else(|| "none".into(), |x| format!("{x:+.2}"));
        println!(
            "{seed:>5} {:>5.1}s {:>6} {:>7} {:>9.2} {:>6}/{} {:>9} {:>10.1} {:>9} {:>8.2}% {:>7.3}{}",
            seen.seconds,
            all.len(),
            false_cases,
            false_cases as f64 * 1e4 / truth.vehicle_passes as f64,
            found,
            truth.defects.len(),
            show(feed::prediction_error_days(&truth, &seen)),
            lead_h,
            show(flag),
            bias_err,
            lube,
            if other_flags > 0 {
                format!("  ({other_flags} flags of healthy sites)")
            } else {
                String::new()
            }
        );
        for f in false_list {
            println!("      false: {f}");
        }
    }
    println!(
        "false cases: {false_total} in {passes_total} vehicle passes ({:.2} per 10,000)",
        false_total as f64 * 1e4 / passes_total.max(1) as f64
    );
}
