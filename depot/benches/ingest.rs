//! The depot's ingest: how fast 1 and 3 consumers drain a backlog into
//! SQLite and into PostgreSQL, and how much memory a consumer takes while
//! it does.
//!
//! The backlog is one day of a network of 100 sites after an outage:
//! `WAYSIDE_BENCH_REPORTS` train reports (20,000 by default), of 4 to 20
//! four-axle wagons each (96 wheels on average), queued in a real
//! mosquitto for the consumers' sessions while they are away. The clock
//! runs from starting the consumers to the last report committed.
//!
//! `cargo bench -p wayside-depot --bench ingest` (figures in BENCHMARKS.md;
//! `WAYSIDE_BENCH_ONLY=postgresql:3` runs one store and group size).

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use wayside_depot::testing::{ConsumerProcess, Mosquitto, PgServer, publish, site_train};

const SITES: usize = 100;

fn backlog(n: usize) -> (Vec<(String, Vec<u8>)>, u64) {
    let mut wheels = 0u64;
    let messages = (0..n)
        .map(|i| {
            let s = i % SITES;
            let vehicles = 4 + (i * 7 + s) % 17;
            wheels += vehicles as u64 * 8;
            let site = format!("S{s:03}");
            // A fleet of 200,000 wagons, each train a consist of its own.
            let r = site_train(
                &site,
                s as u64,
                (i / SITES) as u64,
                vehicles,
                (i as u64 * 20) % 200_000,
            );
            (
                format!("wayside/{site}/pass"),
                serde_json::to_vec(&r).expect("json"),
            )
        })
        .collect();
    (messages, wheels)
}

/// Messages stored so far.
fn stored(store: &str) -> i64 {
    if let Some(path) = store.strip_prefix("sqlite:") {
        let Ok(c) =
            rusqlite::Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
        else {
            return 0;
        };
        c.query_row("SELECT COUNT(*) FROM messages", [], |r| r.get(0))
            .unwrap_or(0)
    } else {
        let out = Command::new("psql")
            .args(["-X", "-A", "-t", "-q", "-d", store])
            .args(["-c", "SELECT COUNT(*) FROM messages"])
            .output()
            .expect("psql");
        String::from_utf8_lossy(&out.stdout)
            .trim()
            .parse()
            .unwrap_or(0)
    }
}

struct Figures {
    seconds: f64,
    peak_rss_mib: f64,
}

fn run(
    bin: &Path,
    dir: &Path,
    store: &str,
    members: usize,
    messages: &[(String, Vec<u8>)],
) -> Figures {
    let mut broker = Mosquitto::start(dir);
    // The members subscribe once, then are away while the backlog queues
    // in their sessions.
    let group: Vec<_> = (1..=members)
        .map(|m| ConsumerProcess::start(bin, &broker, store, m))
        .collect();
    for c in &group {
        c.wait_logged("depot subscribed", 1);
    }
    for c in group {
        c.stop();
    }
    let t = Instant::now();
    publish(&broker, messages);
    eprintln!(
        "  backlog of {} queued in {:.1} s",
        messages.len(),
        t.elapsed().as_secs_f64()
    );
    let t0 = Instant::now();
    let group: Vec<_> = (1..=members)
        .map(|m| ConsumerProcess::start(bin, &broker, store, m))
        .collect();
    let n = messages.len() as i64;
    let mut peak = 0u64;
    loop {
        let got = stored(store);
        peak = peak.max(
            group
                .iter()
                .filter_map(|c| c.peak_rss_kib())
                .max()
                .unwrap_or(0),
        );
        if got >= n {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(1800),
            "{got} of {n} stored"
        );
        // Not more often: each look is a psql process on the same two
        // cores as the consumers.
        std::thread::sleep(Duration::from_millis(250));
    }
    let seconds = t0.elapsed().as_secs_f64();
    for c in &group {
        peak = peak.max(c.peak_rss_kib().unwrap_or(0));
    }
    let shares: Vec<u64> = group.into_iter().map(ConsumerProcess::stop).collect();
    eprintln!("  stored by each member: {shares:?}");
    broker.stop();
    Figures {
        seconds,
        peak_rss_mib: peak as f64 / 1024.0,
    }
}

fn main() {
    // `cargo bench` passes `--bench`; any other argument filters nothing.
    let n: usize = std::env::var("WAYSIDE_BENCH_REPORTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20_000);
    let bin = Path::new(env!("CARGO_BIN_EXE_wayside-depot"));
    let (messages, wheels) = backlog(n);
    let bytes: usize = messages.iter().map(|m| m.1.len()).sum();
    println!(
        "backlog: {n} reports from {SITES} sites, {wheels} wheel readings, {:.0} MB of JSON",
        bytes as f64 / 1e6
    );
    println!(
        "{:<12} {:>9} {:>9} {:>12} {:>15} {:>14}",
        "store", "consumers", "drain s", "reports/s", "wheel rows/s", "peak RSS MiB"
    );
    let pg = PgServer::start();
    // `WAYSIDE_BENCH_ONLY=postgresql:3` runs one of them.
    let only = std::env::var("WAYSIDE_BENCH_ONLY").ok();
    for (name, members) in [
        ("sqlite", 1),
        ("sqlite", 3),
        ("postgresql", 1),
        ("postgresql", 3),
    ] {
        if only
            .as_ref()
            .is_some_and(|o| *o != format!("{name}:{members}"))
        {
            continue;
        }
        let dir = tempfile::tempdir().expect("tmp");
        let store = if name == "sqlite" {
            format!("sqlite:{}", dir.path().join("depot.db").display())
        } else {
            let db = format!("bench{members}");
            let out = Command::new("psql")
                .args([
                    "-X",
                    "-q",
                    "-d",
                    &pg.url(),
                    "-c",
                    &format!("CREATE DATABASE {db}"),
                ])
                .output()
                .expect("psql");
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            pg.url().replace("/postgres", &format!("/{db}"))
        };
        let f = run(bin, dir.path(), &store, members, &messages);
        println!(
            "{:<12} {:>9} {:>9.1} {:>12.0} {:>15.0} {:>14.1}",
            name,
            members,
            f.seconds,
            n as f64 / f.seconds,
            wheels as f64 / f.seconds,
            f.peak_rss_mib
        );
    }
}
