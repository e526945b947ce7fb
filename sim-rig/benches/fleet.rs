//! How fast the fleet simulator makes a network's reports: the 30-day
//! plan of the tests, and 90 days of a 100-site network (25 suburban
//! lines of 4 sites, 5 freight lines of 8 crossing them), each report
//! written as JSON. Run with `cargo bench -p wayside-sim-rig --bench fleet`.

use std::fmt::Write as _;
use std::time::Instant;

use wayside_sim_rig::fleet::{FleetPlan, generate};

/// The 100-site plan, as TOML.
fn network(days: u32) -> String {
    let mut t = format!("seed = 100\nstart = \"2026-01-01\"\ndays = {days}\n");
    for s in 0..100 {
        let _ = writeln!(t, "[[site]]\nid = \"S{s:03}\"");
    }
    let line = |t: &mut String, name: &str, sites: &[usize]| {
        let ids: Vec<String> = sites.iter().map(|s| format!("\"S{s:03}\"")).collect();
        let n = sites.len();
        let _ = writeln!(
            t,
            "[[line]]\nname = \"{name}\"\nsites = [{}]\nminutes = [{}]\nspeed_kmh = [{}]",
            ids.join(", "),
            vec!["12.0"; n - 1].join(", "),
            vec!["100.0"; n].join(", ")
        );
    };
    for l in 0..25 {
        line(
            &mut t,
            &format!("L{l}"),
            &[4 * l, 4 * l + 1, 4 * l + 2, 4 * l + 3],
        );
        let _ = writeln!(
            t,
            "[[train]]\nname = \"E{l}_\"\nkind = \"emu\"\nsets = 6\ncars = 4\nline = \"L{l}\"\n\
             departures_h = [5.0, 13.0, 21.0]"
        );
    }
    for f in 0..5 {
        let sites: Vec<usize> = (0..8).map(|k| (f * 4 + k * 13 + 1) % 100).collect();
        line(&mut t, &format!("F{f}"), &sites);
        let _ = writeln!(
            t,
            "[[train]]\nname = \"F{f}_\"\nkind = \"freight\"\nsets = 4\ncars = 30\nline = \"F{f}\"\n\
             departures_h = [1.0, 12.0]\nmax_speed_kmh = 100.0"
        );
    }
    t
}

fn run(name: &str, plan: &FleetPlan) {
    let mut bytes = 0usize;
    let t0 = Instant::now();
    let truth = generate(plan, |r| {
        bytes += serde_json::to_vec(r).map_err(std::io::Error::other)?.len();
        Ok::<(), std::io::Error>(())
    });
    let wall = t0.elapsed().as_secs_f64();
    match truth {
        Ok(t) => println!(
            "{name:<26} {:>5} {:>6} {:>8} {:>10} {:>8.1} {:>9.0} {:>11.0} {:>9.0}",
            t.days,
            t.vehicles.len(),
            t.reports,
            t.wheel_readings,
            wall,
            t.reports as f64 / wall,
            t.wheel_readings as f64 / wall,
            bytes as f64 / 1e6
        ),
        Err(e) => {
            eprintln!("{name}: {e}");
            std::process::exit(1);
        }
    }
}

fn main() {
    println!(
        "{:<26} {:>5} {:>6} {:>8} {:>10} {:>8} {:>9} {:>11} {:>9}",
        "plan", "days", "veh", "reports", "wheels", "wall s", "reports/s", "wheels/s", "JSON MB"
    );
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/fleet");
    match FleetPlan::from_file(&dir.join("network-30d.toml")) {
        Ok(p) => run("network-30d", &p),
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    }
    match FleetPlan::from_toml_str(&network(90), "100 sites") {
        Ok(p) => run("100 sites, 90 days", &p),
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    }
}
