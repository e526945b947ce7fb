//! `sim-rig`: simulated train passes as candump logs or live CAN, with ground truth.

use std::collections::HashMap;
use std::io::BufWriter;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use wayside_acquisition::{CandumpSource, FrameSource as _, LoadedSite, Pace, SourceEvent};
use wayside_sim_rig::{
    Day, FrameSink, LogSink, Scenario, SiteModel, generate_into, library, open_live,
};

#[derive(Parser)]
#[command(
    name = "sim-rig",
    about = "Simulated train passes with ground truth",
    version
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write a candump log and its ground truth for one scenario.
    Generate {
        #[arg(long)]
        scenario: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        truth: PathBuf,
        /// Site configuration (default: the embedded reference site).
        #[arg(long)]
        site: Option<PathBuf>,
        /// Also write the wheel loads as a calibration vehicle's instrumented
        /// wheelsets measured them (CSV for `wayside calibrate --reference`).
        #[arg(long)]
        reference_loads: Option<PathBuf>,
    },
    /// Send a scenario's frames onto SocketCAN interfaces at real-time pace.
    Live {
        /// Generate this scenario on the fly.
        #[arg(long, conflicts_with = "log", required_unless_present = "log")]
        scenario: Option<PathBuf>,
        /// Or send this candump log, paced by its timestamps.
        #[arg(long)]
        log: Option<PathBuf>,
        /// Interface for the site's first bus, or `BUS=IFACE` pairs
        /// separated by commas (e.g. `can0=vcan0,can1=vcan1`).
        #[arg(long)]
        interface: String,
        #[arg(long)]
        truth: Option<PathBuf>,
        #[arg(long)]
        site: Option<PathBuf>,
        /// Get ready (site, sockets), then wait until this file exists
        /// before sending: a sender started early begins at a set moment,
        /// however long the process took to start.
        #[arg(long)]
        start_when: Option<PathBuf>,
        /// Then wait this long more.
        #[arg(long, default_value_t = 0)]
        start_delay_ms: u64,
    },
    /// Write a day at one site (`scenarios/day/*.toml`): a candump log and
    /// a truth per train (`train-NN.log`, `train-NN.truth.json`) and the
    /// roster booking its booked trains (`roster.toml`, `[[formation]]`
    /// tables to append to the site configuration).
    Day {
        #[arg(long)]
        plan: PathBuf,
        /// The folder to write into (created if missing).
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        site: Option<PathBuf>,
    },
    /// Size a site: the static wheel-load accuracy of 4, 8 and 12 cribs
    /// over 2.4, 4.8 and 7.2 m at each speed and track quality, from a
    /// coach riding many random tracks of the site's track structure.
    SiteDesign {
        #[arg(long)]
        site: Option<PathBuf>,
        /// Speeds, km/h.
        #[arg(long, value_delimiter = ',', default_values_t = [80.0, 130.0, 160.0])]
        speeds: Vec<f64>,
        /// Random tracks per track quality.
        #[arg(long, default_value_t = 16)]
        tracks: u64,
    },
    /// Make a fleet's train reports over a network for many days
    /// (`scenarios/fleet/*.toml`): `reports.jsonl`, one train report v2 a
    /// line in time order, as the sites would uplink them, and
    /// `truth.json`, the degradations injected and what was reported of
    /// them.
    Fleet {
        #[arg(long)]
        plan: PathBuf,
        /// The folder to write into (created if missing).
        #[arg(long)]
        out: PathBuf,
    },
    /// List the scenarios in a folder with their purpose.
    List {
        #[arg(default_value = "scenarios")]
        dir: PathBuf,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("sim-rig: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// `, 4 tag reads (1 missed)` where the tag reader read or missed any
/// tag, else nothing (the summary of an untagged scenario is as it was).
fn tag_summary(t: &wayside_sim_rig::Truth) -> String {
    let sent: usize = t.trains.iter().map(|x| x.tag_reads.len()).sum();
    let missed: u32 = t.trains.iter().map(|x| x.missed_tag_reads).sum();
    if sent == 0 && missed == 0 {
        return String::new();
    }
    format!(", {sent} tag reads ({missed} missed)")
}

fn name_of(p: &std::path::Path) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// `sim-rig day`: every train of the day as its own log and truth.
fn day(
    plan: &std::path::Path,
    out: &std::path::Path,
    site: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    let site = LoadedSite::from_file_or_reference(site)?;
    let day = Day::from_file(plan)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let model = SiteModel::build(&site.site)?;
    let (mut axles, mut reads, mut missed) = (0, 0, 0);
    for (name, sc) in &day.trains {
        let log = out.join(format!("{name}.log"));
        let file = std::fs::File::create(&log)
            .with_context(|| format!("cannot create {}", log.display()))?;
        let mut sink = LogSink {
            out: BufWriter::new(file),
        };
        let t = generate_into(&site.site, &site.wire, &model, sc, name, &mut sink)?;
        let truth = out.join(format!("{name}.truth.json"));
        std::fs::write(&truth, serde_json::to_string_pretty(&t)?)
            .with_context(|| format!("cannot write {}", truth.display()))?;
        for x in &t.trains {
            axles += x.axle_count;
            reads += x.tag_reads.len();
            missed += x.missed_tag_reads;
        }
    }
    let roster = out.join("roster.toml");
    std::fs::write(&roster, day.roster_toml()?)
        .with_context(|| format!("cannot write {}", roster.display()))?;
    println!(
        "{}: {} trains, {axles} axles, {reads} tag reads ({missed} missed) -> {} (roster {})",
        plan.display(),
        day.trains.len(),
        out.display(),
        roster.display()
    );
    Ok(())
}

/// `sim-rig fleet`: the fleet's reports and truth, with the rate.
fn fleet(plan: &std::path::Path, out: &std::path::Path) -> anyhow::Result<()> {
    use std::io::Write as _;
    let plan_text = wayside_sim_rig::fleet::FleetPlan::from_file(plan)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let path = out.join("reports.jsonl");
    let file = std::fs::File::create(&path)
        .with_context(|| format!("cannot create {}", path.display()))?;
    let mut w = BufWriter::new(file);
    let started = std::time::Instant::now();
    let truth = wayside_sim_rig::fleet::generate(&plan_text, |r| {
        serde_json::to_writer(&mut w, r).map_err(std::io::Error::other)?;
        w.write_all(b"\n")
    })?;
    w.flush()
        .with_context(|| format!("cannot write {}", path.display()))?;
    let took = started.elapsed().as_secs_f64();
    let truth_path = out.join("truth.json");
    std::fs::write(&truth_path, serde_json::to_string_pretty(&truth)?)
        .with_context(|| format!("cannot write {}", truth_path.display()))?;
    println!(
        "{}: {} days, {} vehicles, {} reports, {} vehicle passes, {} wheel readings, \
         {} defects -> {} ({took:.1} s, {:.0} reports/s)",
        plan.display(),
        truth.days,
        truth.vehicles.len(),
        truth.reports,
        truth.vehicle_passes,
        truth.wheel_readings,
        truth.defects.len(),
        out.display(),
        truth.reports as f64 / took.max(1e-9)
    );
    Ok(())
}

/// Sends a candump log's frames, paced by their timestamps, read as a
/// replay reads them (the log's interface names are the site's bus
/// interfaces or names).
fn send_log(
    path: &std::path::Path,
    site: &LoadedSite,
    sink: &mut dyn FrameSink,
) -> anyhow::Result<()> {
    // The sink paces the frames: the log is read as fast as it takes them.
    let mut log = CandumpSource::open(path, &site.site, Pace::AsFastAsPossible)?;
    loop {
        match log.next_event(Duration::ZERO)? {
            SourceEvent::Frame(f) => sink.frame(&f, &site.site.buses[f.bus].interface)?,
            SourceEvent::End => break,
            SourceEvent::Scan(_) | SourceEvent::Idle => {}
        }
    }
    let s = log.stats();
    let bad = s.bad_lines + s.unknown_bus_frames;
    if bad > 0 {
        eprintln!(
            "sim-rig: skipped {bad} lines of {} that are not frames of the site",
            path.display()
        );
    }
    Ok(())
}

// Long: one arm per subcommand, each a few calls on what its flags name.
fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Generate {
            scenario,
            out,
            truth,
            site,
            reference_loads,
        } => {
            let site = LoadedSite::from_file_or_reference(site.as_deref())?;
            let sc = Scenario::from_file(&scenario)?;
            let name = name_of(&scenario);
            let file = std::fs::File::create(&out)
                .with_context(|| format!("cannot create {}", out.display()))?;
            let started = Instant::now();
            let model = SiteModel::build(&site.site)?;
            let mut sink = LogSink {
                out: BufWriter::new(file),
            };
            let t = generate_into(&site.site, &site.wire, &model, &sc, &name, &mut sink)?;
            let took = started.elapsed().as_secs_f64();
            std::fs::write(&truth, serde_json::to_string_pretty(&t)?)
                .with_context(|| format!("cannot write {}", truth.display()))?;
            if let Some(path) = &reference_loads {
                std::fs::write(path, t.reference_loads_csv())
                    .with_context(|| format!("cannot write {}", path.display()))?;
            }
            let axles: u32 = t.trains.iter().map(|x| x.axle_count).sum();
            println!(
                "{name}: {} train(s), {axles} axles, {} frames{}, {:.1} s of signals in {took:.2} s ({:.1}x real time) -> {} (truth {})",
                t.trains.len(),
                t.frames,
                tag_summary(&t),
                t.end_s - t.start_s,
                (t.end_s - t.start_s) / took.max(1e-9),
                out.display(),
                truth.display()
            );
            Ok(())
        }
        Command::Live {
            scenario,
            log,
            interface,
            truth,
            site,
            start_when,
            start_delay_ms,
        } => {
            let site = LoadedSite::from_file_or_reference(site.as_deref())?;
            let mut map = HashMap::new();
            for (i, part) in interface.split(',').enumerate() {
                match part.split_once('=') {
                    Some((bus, iface)) => {
                        map.insert(bus.to_string(), iface.to_string());
                    }
                    None => {
                        let bus = site
                            .site
                            .buses
                            .get(i)
                            .map(|b| b.interface.clone())
                            .context("more interfaces than the site has buses")?;
                        map.insert(bus, part.to_string());
                    }
                }
            }
            let mut sink = open_live(&site.site, &map)?;
            if let Some(path) = &start_when {
                while !path.exists() {
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
            }
            std::thread::sleep(std::time::Duration::from_millis(start_delay_ms));
            let what = match (scenario, log) {
                (Some(scenario), _) => {
                    let sc = Scenario::from_file(&scenario)?;
                    let model = SiteModel::build(&site.site)?;
                    let t = generate_into(
                        &site.site,
                        &site.wire,
                        &model,
                        &sc,
                        &name_of(&scenario),
                        &mut sink,
                    )?;
                    if let Some(p) = truth {
                        std::fs::write(&p, serde_json::to_string_pretty(&t)?)
                            .with_context(|| format!("cannot write {}", p.display()))?;
                    }
                    name_of(&scenario)
                }
                (None, Some(log)) => {
                    send_log(&log, &site, &mut sink)?;
                    log.display().to_string()
                }
                (None, None) => anyhow::bail!("give --scenario or --log"),
            };
            println!(
                "{what}: sent {} frames live ({} refused by the kernel, at most {} µs behind schedule)",
                sink.sent, sink.refused, sink.max_late_us
            );
            Ok(())
        }
        Command::Day { plan, out, site } => day(&plan, &out, site.as_deref()),
        Command::Fleet { plan, out } => fleet(&plan, &out),
        Command::SiteDesign {
            site,
            speeds,
            tracks,
        } => site_design(site.as_deref(), &speeds, tracks),
        Command::List { dir } => {
            for p in library(&dir).with_context(|| format!("cannot list {}", dir.display()))? {
                match Scenario::from_file(&p) {
                    Ok(s) => println!("{:<32} {}", name_of(&p), s.purpose),
                    Err(e) => println!("{:<32} INVALID: {:#}", name_of(&p), anyhow::Error::from(e)),
                }
            }
            Ok(())
        }
    }
}

/// `sim-rig site-design`: the table of site layouts.
fn site_design(site: Option<&std::path::Path>, speeds: &[f64], tracks: u64) -> anyhow::Result<()> {
    use wayside_sim_rig::ride::TrackQuality;
    use wayside_sim_rig::ride::design::site_design;
    let site = LoadedSite::from_file_or_reference(site)?;
    let base = wayside_sim_rig::track::DynamicTrackParams::from_site(&site.site.track);
    let layouts: Vec<(usize, f64)> = [4, 8, 12]
        .into_iter()
        .flat_map(|n| [2.4, 4.8, 7.2].map(|l| (n, l)))
        .filter(|(n, l)| *n as f64 * base.sleeper_spacing_m <= l + 1e-9)
        .collect();
    let rows = site_design(
        &base,
        &layouts,
        speeds,
        &[TrackQuality::GermanLow, TrackQuality::GermanHigh],
        tracks,
    )?;
    println!(
        "static wheel-load error of one pass, perfect instruments: a coach on 65 kN wheels, {tracks} tracks per quality, cribs mid-bay"
    );
    println!("track        km/h  cribs  over m  wheels   bias %    2σ %");
    for r in rows {
        println!(
            "{:<11} {:>5.0} {:>6} {:>7.1} {:>7} {:>+8.2} {:>7.2}",
            format!("{:?}", r.quality),
            r.speed_kmh,
            r.cribs,
            r.length_m,
            r.wheels,
            r.bias_percent,
            r.two_sigma_percent
        );
    }
    Ok(())
}
