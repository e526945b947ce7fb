//! End-to-end replay of the reference site's scenario library: every
//! scenario's candump log through all five stages (iceoryx2 between them, a
//! real SQLite file, an embedded MQTT broker acknowledging every message),
//! timed from start until the last message is acknowledged.
//!
//! Run on one core with
//! `taskset -c 0 cargo bench --bench replay` (the broker and the stages
//! share that core). Prints × real time (signal seconds per wall second)
//! and samples per second.

use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use wayside::pipeline;
use wayside_acquisition::SourceEvent;
use wayside_acquisition::{Assembler, CandumpSource, FrameSource, LoadedSite, Output, Pace};
use wayside_lab::EmbeddedBroker;
use wayside_sim_rig::{LogSink, Scenario, SiteModel, generate_into};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Samples the acquisition decodes from a log (counted once, untimed).
fn count_samples(site: &LoadedSite, log: &Path) -> anyhow::Result<(u64, u64)> {
    let mut src = CandumpSource::open(log, &site.site, Pace::AsFastAsPossible)?;
    let mut asm = Assembler::new(site.wire.clone());
    let mut out = Vec::new();
    let mut samples = 0u64;
    let mut frames = 0u64;
    let mut tally = |out: &mut Vec<Output>| {
        for o in out.drain(..) {
            if let Output::Block(b) = o {
                samples += u64::from(b.n_channels) * u64::from(b.n_samples);
            }
        }
    };
    loop {
        match src.next_event(Duration::ZERO)? {
            SourceEvent::Frame(f) => {
                frames += 1;
                asm.push(&f, &mut out);
                tally(&mut out);
            }
            // A candump log has no ADC scans.
            SourceEvent::Scan(_) | SourceEvent::Idle => {}
            SourceEvent::End => break,
        }
    }
    asm.finish(&mut out);
    tally(&mut out);
    Ok((frames, samples))
}

/// Writes `logs` one after the other into `out`, each shifted in time to
/// start 150 s after the previous one ended (longer than the detector's
/// quiet and standstill times, so that trains stay apart); returns the signal seconds (the
/// gaps, which hold no frames, not counted).
fn concatenate(logs: &[PathBuf], out: &Path) -> anyhow::Result<f64> {
    use std::io::{BufRead as _, Write as _};
    let mut w = BufWriter::new(std::fs::File::create(out)?);
    let (mut offset, mut last) = (0.0f64, f64::NEG_INFINITY);
    let mut signal = 0.0;
    for log in logs {
        let mut first = None;
        let r = std::io::BufReader::new(std::fs::File::open(log)?);
        let mut shift_set = false;
        for line in r.lines() {
            let line = line?;
            let Some(rest) = line.strip_prefix('(') else {
                continue;
            };
            let Some((t, tail)) = rest.split_once(')') else {
                continue;
            };
            let Ok(t) = t.parse::<f64>() else { continue };
            if !shift_set {
                offset = if last.is_finite() {
                    last + 150.0 - t
                } else {
                    0.0
                };
                shift_set = true;
            }
            let t = t + offset;
            first.get_or_insert(t);
            last = last.max(t);
            writeln!(w, "({t:.6}){tail}")?;
        }
        signal += last - first.unwrap_or(last);
    }
    w.flush()?;
    Ok(signal)
}

/// CPU time of this process (all threads: stages and broker), seconds.
fn cpu_s() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return f64::NAN;
    };
    let Some((_, rest)) = stat.rsplit_once(')') else {
        return f64::NAN;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| {
        f.get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    // utime and stime, in clock ticks (100 per second on Linux).
    (ticks(11) + ticks(12)) / 100.0
}

/// One line of the table: `frames` and `passes` blank where they do not
/// apply (a sum, a median).
#[allow(clippy::too_many_arguments)] // the table's columns
fn row(
    name: &str,
    signal_s: f64,
    frames: Option<u64>,
    wall: f64,
    samples: u64,
    passes: Option<u64>,
    cpu: f64,
) {
    let blank = |v: Option<u64>| v.map(|v| v.to_string()).unwrap_or_default();
    println!(
        "{:<28} {:>8.1} {:>9} {:>8.3} {:>10.1} {:>12.0} {:>7} {:>8.2} {:>11.1}",
        name,
        signal_s,
        blank(frames),
        wall,
        signal_s / wall,
        samples as f64 / wall,
        blank(passes),
        cpu,
        signal_s / cpu
    );
}

/// Replays `log` as `wayside replay` does, into a fresh `data_dir`, against
/// the embedded broker; returns the passes stored, wall and CPU seconds.
fn timed_replay(
    site: &LoadedSite,
    broker: &EmbeddedBroker,
    data_dir: PathBuf,
    log: &Path,
    ns: &str,
) -> anyhow::Result<(u64, f64, f64)> {
    let mut s = site.clone();
    s.site.override_data_dir(data_dir);
    s.site.override_broker(&broker.url())?;
    let t = Instant::now();
    let c0 = cpu_s();
    let out = pipeline::replay(&s, log, ns, Duration::from_secs(60))?;
    let wall = t.elapsed().as_secs_f64();
    let cpu = cpu_s() - c0;
    if out.pending > 0 {
        anyhow::bail!(
            "{}: {} messages not acknowledged",
            log.display(),
            out.pending
        );
    }
    Ok((out.passes_stored, wall, cpu))
}

fn main() -> anyhow::Result<()> {
    wayside_types::services::quiet_iceoryx_logs();
    let tmp = tempfile::tempdir()?;
    let site = LoadedSite::reference()?;
    let model = SiteModel::build(&site.site)?;
    let broker = EmbeddedBroker::start()?;

    let mut files: Vec<PathBuf> = std::fs::read_dir(repo().join("scenarios"))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|x| x == "toml")
                && p.file_stem().is_some_and(|s| s != "fleet")
        })
        .collect();
    files.sort();

    println!(
        "{:<28} {:>8} {:>9} {:>8} {:>10} {:>12} {:>7} {:>8} {:>11}",
        "scenario",
        "signal s",
        "frames",
        "wall s",
        "x realtime",
        "samples/s",
        "passes",
        "cpu s",
        "x RT per cpu"
    );
    let (mut sig_total, mut wall_total, mut samples_total, mut cpu_total) = (0.0, 0.0, 0u64, 0.0);
    let mut logs = Vec::new();
    for (k, file) in files.iter().enumerate() {
        let name = file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let sc = Scenario::from_file(file)?;
        let log = tmp.path().join(format!("{name}.log"));
        let mut sink = LogSink {
            out: BufWriter::new(std::fs::File::create(&log)?),
        };
        let truth = generate_into(&site.site, &site.wire, &model, &sc, &name, &mut sink)?;
        drop(sink);
        let signal_s = truth.end_s - truth.start_s;
        let (frames, samples) = count_samples(&site, &log)?;

        let (passes, wall, cpu) = timed_replay(
            &site,
            &broker,
            tmp.path().join(format!("data-{name}")),
            &log,
            &format!("bench-{}-{k}", std::process::id()),
        )?;
        row(
            &name,
            signal_s,
            Some(frames),
            wall,
            samples,
            Some(passes),
            cpu,
        );
        cpu_total += cpu;
        logs.push(log.clone());
        sig_total += signal_s;
        wall_total += wall;
        samples_total += samples;
    }
    row(
        "library",
        sig_total,
        None,
        wall_total,
        samples_total,
        None,
        cpu_total,
    );

    // The library as one continuous log (each scenario shifted to follow the
    // previous one): one start-up, as an appliance sees traffic.
    let all = tmp.path().join("library.log");
    let signal_s = concatenate(&logs, &all)?;
    let (frames, samples) = count_samples(&site, &all)?;
    // Five runs (each into a fresh database): a shared VM's neighbours move
    // single runs by 10-15 %, so the median is the figure to quote.
    let mut runs = Vec::new();
    for run in 0..5 {
        let (passes, wall, cpu) = timed_replay(
            &site,
            &broker,
            tmp.path().join(format!("data-library-{run}")),
            &all,
            &format!("bench-{}-all-{run}", std::process::id()),
        )?;
        let name = format!("library as one log, run {}", run + 1);
        row(
            &name,
            signal_s,
            Some(frames),
            wall,
            samples,
            Some(passes),
            cpu,
        );
        runs.push((wall, cpu));
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (wall, cpu) = (
        median(runs.iter().map(|r| r.0).collect()),
        median(runs.iter().map(|r| r.1).collect()),
    );
    row(
        "library as one log, median",
        signal_s,
        Some(frames),
        wall,
        samples,
        None,
        cpu,
    );
    println!(
        "target: >= 200x real time on one core (affinity: {})",
        std::fs::read_to_string("/proc/self/status")
            .ok()
            .and_then(|s| s
                .lines()
                .find(|l| l.starts_with("Cpus_allowed_list"))
                .map(|l| l.split_whitespace().last().unwrap_or("?").to_string()))
            .unwrap_or_else(|| "?".into())
    );
    Ok(())
}
