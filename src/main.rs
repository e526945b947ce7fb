//! `wayside`: the wayside monitoring daemon and its tools.

use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context as _;
use clap::{Args, Parser, Subcommand, ValueEnum};
use wayside::export::{WheelFormat, export_wheels, parse_time};
use wayside::pipeline::{self, Input, PipelineConfig, Stage};
use wayside::service;
use wayside_acquisition::{LoadedSite, Pace, SiteLoadError};
use wayside_storage::{PassFilter, Reader};
use wayside_types::REFERENCE_SITE_TOML;

/// Prints to stdout; a closed pipe (`wayside passes | head`) ends the
/// program quietly instead of panicking as `println!` would.
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if write!(std::io::stdout(), $($arg)*).is_err() {
            std::process::exit(0);
        }
    }};
}
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if writeln!(std::io::stdout(), $($arg)*).is_err() {
            std::process::exit(0);
        }
    }};
}

#[derive(Parser)]
#[command(
    name = "wayside",
    version,
    about = "Wayside wheel-rail force, flat and hot-box monitoring"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Check or print site configurations.
    #[command(subcommand)]
    Config(ConfigCommand),
    /// Run the stages (all in this process, or one with --stage).
    Run {
        #[arg(long)]
        config: PathBuf,
        /// Run only this stage.
        #[arg(long, value_enum)]
        stage: Option<Stage>,
        /// Read frames from a candump log instead of the site's CAN interfaces.
        #[arg(long)]
        log: Option<PathBuf>,
        /// Pace of --log.
        #[arg(long, value_enum, default_value_t = PaceArg::Realtime)]
        pace: PaceArg,
        /// After a stop, give the stages this long to drain (storage writes
        /// what it holds) before exiting anyway (all stages in one process).
        #[arg(long, default_value_t = 30)]
        shutdown_limit_s: u64,
        #[command(flatten)]
        common: Common,
    },
    /// Print the appliance's health: stages, buses, channels (silent, dead,
    /// stuck, zero drift, noise), storage and outbox; live from the stages'
    /// health services, else from the database.
    Status {
        /// Site configuration (default: the embedded reference site).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Print every this many seconds until interrupted (0: once).
        #[arg(long, default_value_t = 0)]
        watch_s: u64,
        /// Also serve the figures as Prometheus text on this address
        /// (e.g. 127.0.0.1:9187) while watching.
        #[arg(long)]
        metrics: Option<String>,
        #[command(flatten)]
        common: Common,
    },
    /// Install the systemd units (one per stage and wayside.target), the site
    /// configuration and its DBC under /etc/wayside, and the service user.
    Install {
        /// Site configuration to install.
        #[arg(long)]
        config: PathBuf,
        /// Install under this root instead of / (for images and tests).
        #[arg(long, default_value = "/")]
        root: PathBuf,
        /// Print what would be written instead of writing it.
        #[arg(long)]
        dry_run: bool,
        /// The wayside binary as the units will run it.
        #[arg(long, default_value = "/usr/local/bin/wayside")]
        binary: PathBuf,
        /// The one service user every stage unit runs as.
        #[arg(long, default_value = "wayside")]
        user: String,
        /// systemd watchdog timeout (each stage's loop must turn within it).
        #[arg(long, default_value_t = 10)]
        watchdog_s: u64,
        /// How long systemd lets a stopping stage drain before killing it.
        #[arg(long, default_value_t = 15)]
        stop_timeout_s: u64,
    },
    /// Replay a candump log through the whole pipeline and exit once every
    /// result is stored and acknowledged by the broker.
    Replay {
        /// Site configuration (default: the embedded reference site).
        #[arg(long)]
        config: Option<PathBuf>,
        log: PathBuf,
        /// Give up waiting for the broker's acknowledgements after this many seconds.
        #[arg(long, default_value_t = 60)]
        ack_timeout: u64,
        #[command(flatten)]
        common: Common,
    },
    /// Fit the vertical/lateral cross-talk of each rail's bridges from a
    /// calibration run (a candump log of a calibration vehicle and its
    /// instrumented wheelsets' reference loads); print the fit, and with
    /// --write put it into the site configuration.
    Calibrate {
        /// The calibration run's candump log.
        #[arg(long)]
        log: PathBuf,
        /// Reference wheel loads, CSV: run,axle,rail,vertical_kn,lateral_kn.
        #[arg(long)]
        reference: PathBuf,
        /// Site configuration (default: the embedded reference site).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Write the fitted cross-talk into --config.
        #[arg(long, requires = "config")]
        write: bool,
    },
    /// List the passes stored in a database, or export their wheel results.
    Passes {
        #[arg(long)]
        db: PathBuf,
        /// Print JSON (one train report per pass) instead of a table.
        #[arg(long)]
        json: bool,
        /// Site configuration used to name rails and sides.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Passes that started at or after this time (YYYY-MM-DD or RFC 3339).
        #[arg(long)]
        since: Option<String>,
        /// Passes that started before this time.
        #[arg(long)]
        until: Option<String>,
        /// Passes of this train number (as in timetables, e.g. 1234M).
        #[arg(long)]
        train: Option<String>,
        /// Only passes that raised an alarm.
        #[arg(long)]
        alarms_only: bool,
        /// One pass: its ID or a unique prefix of it.
        #[arg(long)]
        pass: Option<String>,
        /// Export the selected passes' wheel results (one row per wheel).
        #[arg(long, value_enum)]
        export: Option<ExportFormat>,
        /// Write the export to this file instead of standard output.
        #[arg(long, requires = "export")]
        out: Option<PathBuf>,
    },
    /// Draw a stored pass: bridge signals with the detected axles, wheel
    /// loads and Q/P against their limits, alarms, raw samples of alarmed
    /// wheels. SVG or PNG by the output's extension.
    Plot {
        #[arg(long)]
        db: PathBuf,
        /// The pass: its ID or a unique prefix of it.
        #[arg(long)]
        pass: String,
        /// Output file, .svg or .png.
        #[arg(long)]
        out: PathBuf,
        /// Site configuration (limits, channel positions; default: the reference site).
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum ExportFormat {
    Csv,
    Json,
}

#[derive(Args, Clone)]
struct Common {
    /// Override the configuration's storage directory.
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Override the configuration's broker (mqtt://HOST:PORT).
    #[arg(long)]
    broker: Option<String>,
    /// iceoryx2 namespace shared by the stages (default: the site ID).
    #[arg(long)]
    namespace: Option<String>,
}

#[derive(Subcommand)]
enum ConfigCommand {
    /// Validate a site configuration and its DBC; exit 0 if valid.
    Check { file: PathBuf },
    /// Print the documented default (reference) site configuration.
    Default,
}

#[derive(Clone, Copy, ValueEnum)]
enum PaceArg {
    Realtime,
    Fast,
}

/// Readiness and watchdog notifications for systemd, fed by the stages'
/// main loops (nothing happens without NOTIFY_SOCKET).
fn start_watchdog(stages: &[Stage]) -> service::Watchdog {
    service::Watchdog::start(
        stages.to_vec(),
        std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false)),
    )
}

/// Exit codes.
const EXIT_ERROR: u8 = 1;
const EXIT_CONFIG: u8 = 2;
const EXIT_PENDING: u8 = 3;

/// Logs are structured events (tracing) with fields such as `pass_id`,
/// `train` and `axle`. Under systemd (`JOURNAL_STREAM` set) they go to the
/// journal with their fields (`journalctl -u wayside-storage PASS_ID=…`);
/// otherwise to stderr, as text or, with `WAYSIDE_LOG_FORMAT=json`, one
/// JSON object per line. `RUST_LOG` sets the levels.
fn init_logs(default: &str) {
    use tracing_subscriber::layer::SubscriberExt as _;
    use tracing_subscriber::util::SubscriberInitExt as _;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let journal = std::env::var_os("JOURNAL_STREAM")
        .and_then(|_| tracing_journald::layer().ok())
        .map(|l| l.with_field_prefix(None));
    let registry = tracing_subscriber::registry().with(filter);
    let _ = match journal {
        Some(j) => registry.with(j).try_init(),
        None if std::env::var("WAYSIDE_LOG_FORMAT").is_ok_and(|f| f == "json") => registry
            .with(
                tracing_subscriber::fmt::layer()
                    .json()
                    .flatten_event(true)
                    .with_writer(std::io::stderr),
            )
            .try_init(),
        None => registry
            .with(tracing_subscriber::fmt::layer().with_writer(std::io::stderr))
            .try_init(),
    };
    wayside_types::services::quiet_iceoryx_logs();
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let default_logs = match cli.command {
        Command::Passes { .. }
        | Command::Plot { .. }
        | Command::Config(_)
        | Command::Status { .. }
        | Command::Install { .. } => "warn",
        _ => "info",
    };
    init_logs(default_logs);
    match run(cli) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("wayside: {e:#}");
            let config_error = e
                .chain()
                .any(|c| c.downcast_ref::<SiteLoadError>().is_some());
            ExitCode::from(if config_error {
                EXIT_CONFIG
            } else {
                EXIT_ERROR
            })
        }
    }
}

fn load(path: Option<&Path>, common: &Common) -> anyhow::Result<LoadedSite> {
    let mut site = LoadedSite::from_file_or_reference(path)?;
    if let Some(dir) = &common.data_dir {
        site.site.override_data_dir(dir.clone());
    }
    if let Some(url) = &common.broker {
        site.site.override_broker(url).context("--broker")?;
    }
    Ok(site)
}

fn namespace(common: &Common, site: &LoadedSite) -> String {
    common
        .namespace
        .clone()
        .unwrap_or_else(|| site.site.site.id.clone())
}

fn run(cli: Cli) -> anyhow::Result<u8> {
    match cli.command {
        Command::Config(ConfigCommand::Default) => {
            out!("{REFERENCE_SITE_TOML}");
            Ok(0)
        }
        Command::Config(ConfigCommand::Check { file }) => Ok(config_check(&file)),
        Command::Run {
            config,
            stage,
            log,
            pace,
            shutdown_limit_s,
            common,
        } => {
            run_stages(&config, stage, log, pace, shutdown_limit_s, &common)?;
            Ok(0)
        }
        Command::Status {
            config,
            watch_s,
            metrics,
            common,
        } => status(config.as_deref(), watch_s, metrics.as_deref(), &common),
        Command::Install {
            config,
            root,
            dry_run,
            binary,
            user,
            watchdog_s,
            stop_timeout_s,
        } => {
            let plan = service::InstallPlan {
                root,
                config,
                binary,
                user,
                watchdog_s,
                stop_timeout_s,
            };
            install(&plan, dry_run)?;
            Ok(0)
        }
        Command::Replay {
            config,
            log,
            ack_timeout,
            common,
        } => replay(config.as_deref(), &log, ack_timeout, &common),
        Command::Calibrate {
            log,
            reference,
            config,
            write,
        } => {
            calibrate(&log, &reference, config.as_deref(), write)?;
            Ok(0)
        }
        Command::Passes {
            db,
            json,
            config,
            since,
            until,
            train,
            alarms_only,
            pass,
            export,
            out,
        } => {
            let filter = PassFilter {
                since_ns: since
                    .as_deref()
                    .map(parse_time)
                    .transpose()
                    .context("--since")?,
                until_ns: until
                    .as_deref()
                    .map(parse_time)
                    .transpose()
                    .context("--until")?,
                train,
                alarms_only,
                pass_id: pass,
            };
            match export {
                Some(format) => export_wheel_rows(&db, &filter, format, out.as_deref())?,
                None => passes(&db, &filter, config.as_deref(), json)?,
            }
            Ok(0)
        }
        Command::Plot {
            db,
            pass,
            out,
            config,
        } => {
            plot(&db, &pass, &out, config.as_deref())?;
            Ok(0)
        }
    }
}

/// `wayside config check`: the exit code (0 valid, [`EXIT_CONFIG`] not).
fn config_check(file: &Path) -> u8 {
    match LoadedSite::from_file(file) {
        Ok(site) => {
            outln!(
                "{}: valid: site {}, {} channels, {} stations",
                file.display(),
                site.site.site.id,
                site.site.channels.len(),
                site.site.stations.len()
            );
            for l in site.wire.bus_loads(&site.site) {
                outln!(
                    "  bus {}: {:.0} frames/s, worst-case load {:.1} % (limit {:.0} %)",
                    l.name,
                    l.frames_per_s,
                    l.load_fraction * 100.0,
                    l.max_load_fraction * 100.0
                );
            }
            0
        }
        Err(e) => {
            eprintln!("{e}");
            EXIT_CONFIG
        }
    }
}

/// `wayside run`: every stage in this process, or one.
fn run_stages(
    config: &Path,
    stage: Option<Stage>,
    log: Option<PathBuf>,
    pace: PaceArg,
    shutdown_limit_s: u64,
    common: &Common,
) -> anyhow::Result<()> {
    let site = load(Some(config), common)?;
    let cfg = PipelineConfig {
        namespace: namespace(common, &site),
        site,
        input: match log {
            Some(path) => Input::Log {
                path,
                pace: match pace {
                    PaceArg::Realtime => Pace::RealTime,
                    PaceArg::Fast => Pace::AsFastAsPossible,
                },
            },
            None => Input::Live,
        },
        exit_on_end_of_stream: false,
    };
    pipeline::clean_dead_nodes(&cfg.namespace);
    match stage {
        Some(stage) => {
            let watchdog = start_watchdog(&[stage]);
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let r = pipeline::run_stage(stage, &cfg, &pipeline::Counters::default(), stop);
            watchdog.finish();
            Ok(r.map(|_| ())?)
        }
        None => {
            let watchdog = start_watchdog(&Stage::START_ORDER);
            let r = pipeline::run_all_within(&cfg, Duration::from_secs(shutdown_limit_s));
            watchdog.finish();
            Ok(r?)
        }
    }
}

/// `wayside status`: once, or every `watch_s`, optionally serving metrics.
fn status(
    config: Option<&Path>,
    watch_s: u64,
    metrics: Option<&str>,
    common: &Common,
) -> anyhow::Result<u8> {
    let site = load(config, common)?;
    let ns = namespace(common, &site);
    if let Some(addr) = metrics {
        let local = wayside::status::serve_metrics(addr, &site, &ns)
            .with_context(|| format!("cannot serve metrics on {addr}"))?;
        eprintln!("metrics on http://{local}/metrics");
    }
    loop {
        let st = wayside::status::collect(&site, &ns, Duration::from_millis(500));
        out!("{}", wayside::status::render(&st));
        if watch_s == 0 && metrics.is_none() {
            return Ok(0);
        }
        std::thread::sleep(Duration::from_secs(watch_s.max(1)));
        outln!();
    }
}

/// `wayside install`.
fn install(plan: &service::InstallPlan, dry_run: bool) -> anyhow::Result<()> {
    // Refuse a configuration that would not start.
    LoadedSite::from_file(&plan.config)?;
    let files = service::plan_files(plan)?;
    if dry_run {
        for f in &files {
            outln!(
                "would write {} ({} bytes)",
                service::under_root(&plan.root, &f.path).display(),
                f.contents.len()
            );
        }
        if plan.root == Path::new("/") {
            outln!("would create system user {} if missing", plan.user);
        }
        return Ok(());
    }
    for line in service::install(plan, &files)? {
        outln!("{line}");
    }
    Ok(())
}

/// `wayside replay`: the exit code (0, or [`EXIT_PENDING`]).
fn replay(
    config: Option<&Path>,
    log: &Path,
    ack_timeout: u64,
    common: &Common,
) -> anyhow::Result<u8> {
    let site = load(config, common)?;
    let ns = common
        .namespace
        .clone()
        .unwrap_or_else(|| format!("replay-{}", std::process::id()));
    let out = pipeline::replay(&site, log, &ns, Duration::from_secs(ack_timeout))?;
    let a = &out.acquisition;
    outln!(
        "replayed {}: {} frames ({} bad lines, {} unknown IDs, {} lost frames) in {:.2} s",
        log.display(),
        a.frames,
        a.bad_lines,
        a.unknown_id_frames,
        a.lost_frames,
        out.elapsed.as_secs_f64()
    );
    outln!(
        "{} passes stored in {}; {} messages published, {} acknowledged",
        out.passes_stored,
        out.database.display(),
        out.published,
        out.acknowledged
    );
    if out.pending > 0 {
        eprintln!(
            "wayside: the broker did not acknowledge {} result(s) within {ack_timeout} s; they stay in the outbox of {}",
            out.pending,
            out.database.display()
        );
        return Ok(EXIT_PENDING);
    }
    Ok(0)
}

/// `wayside calibrate`.
fn calibrate(
    log: &Path,
    reference: &Path,
    config: Option<&Path>,
    write: bool,
) -> anyhow::Result<()> {
    let site = LoadedSite::from_file_or_reference(config)?;
    let text =
        std::fs::read_to_string(log).with_context(|| format!("cannot read {}", log.display()))?;
    let refs = wayside::calibrate::read_reference(reference)?;
    let fits = wayside::calibrate::calibrate(&site, &text, &refs)
        .with_context(|| format!("calibration from {}", log.display()))?;
    out!("{}", wayside::calibrate::report(&fits));
    if write && let Some(path) = config {
        let note = format!(
            "{} against {}",
            log.file_name().unwrap_or_default().to_string_lossy(),
            reference.file_name().unwrap_or_default().to_string_lossy()
        );
        wayside::calibrate::write_crosstalk(path, &fits, &note)?;
        outln!("written to [crosstalk] of {}", path.display());
    }
    Ok(())
}

/// `wayside passes --export`: the selected passes' wheel rows.
fn export_wheel_rows(
    db: &Path,
    filter: &PassFilter,
    format: ExportFormat,
    out: Option<&Path>,
) -> anyhow::Result<()> {
    let reader = Reader::open(db)?;
    let format = match format {
        ExportFormat::Csv => WheelFormat::Csv,
        ExportFormat::Json => WheelFormat::Json,
    };
    match out {
        Some(path) => {
            let mut f = BufWriter::new(
                std::fs::File::create(path)
                    .with_context(|| format!("cannot create {}", path.display()))?,
            );
            let n = export_wheels(&reader, filter, format, &mut f)
                .with_context(|| format!("{}", path.display()))?;
            eprintln!("wrote {n} wheel results to {}", path.display());
        }
        None => {
            let mut stdout = std::io::stdout().lock();
            export_wheels(&reader, filter, format, &mut stdout)?;
        }
    }
    Ok(())
}

/// `wayside passes`: a table, or the train reports as JSON.
fn passes(db: &Path, filter: &PassFilter, config: Option<&Path>, json: bool) -> anyhow::Result<()> {
    let site = LoadedSite::from_file_or_reference(config)?;
    let reader = Reader::open(db)?;
    let passes = reader.passes_filtered(filter)?;
    if json {
        let mut reports = Vec::new();
        for p in &passes {
            reports.push(reader.report(&site.site, &p.pass_id)?);
        }
        outln!("{}", serde_json::to_string_pretty(&reports)?);
        return Ok(());
    }
    outln!(
        "{:<36}  {:<27}  {:<8}  {:>5}  {:>7}  {:>9}  {:<10} {:>6}  uplink",
        "pass",
        "start",
        "train",
        "axles",
        "km/h",
        "mass t",
        "direction",
        "alarms"
    );
    for p in &passes {
        outln!(
            "{:<36}  {:<27}  {:<8}  {:>5}  {:>7.1}  {:>9.2}  {:<10} {:>6}  {}",
            p.pass_id,
            p.start.as_deref().unwrap_or("?"),
            p.train_number.as_deref().unwrap_or("-"),
            p.axle_count.unwrap_or(0),
            p.speed_kmh.unwrap_or(f64::NAN),
            p.mass_t.unwrap_or(f64::NAN),
            p.direction.as_deref().unwrap_or("?"),
            p.alarm_count,
            if p.status != "complete" {
                "incomplete"
            } else if p.uplink_pending {
                "pending"
            } else {
                "acknowledged"
            }
        );
    }
    outln!("{} passes", passes.len());
    Ok(())
}

/// `wayside plot`.
fn plot(db: &Path, pass: &str, out: &Path, config: Option<&Path>) -> anyhow::Result<()> {
    let site = LoadedSite::from_file_or_reference(config)?;
    let reader = Reader::open(db)?;
    let p = wayside::plot::plot_pass(&reader, &site.site, pass, out)
        .with_context(|| format!("{}", db.display()))?;
    outln!(
        "{}: pass {}: {} bridge traces, {} axles, {} alarms, {} raw windows",
        out.display(),
        p.pass_id,
        p.traces,
        p.axles,
        p.alarms,
        p.raw_windows
    );
    Ok(())
}
