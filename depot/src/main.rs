//! `wayside-depot`: the depot's consumer and its reports.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

mod monitoring;

use anyhow::Context as _;
use clap::{Args, Parser, Subcommand};
use monitoring::{CasesCommand, LimitsCommand, SitesCommand};
use wayside_depot::{
    DEFAULT_MAX_MESSAGE_BYTES, DepotOptions, DepotStats, MqttVersion, StoreUrl, WaveformRetention,
    report, report_text,
};

/// Prints to stdout; a closed pipe (`| head`) ends the program quietly
/// instead of panicking as `println!` would.
fn print(text: &str) {
    use std::io::Write as _;
    if std::io::stdout().write_all(text.as_bytes()).is_err() {
        std::process::exit(0);
    }
}

#[derive(Parser)]
#[command(
    name = "wayside-depot",
    version,
    about = "The wayside depot: every site's train reports, alarms and health",
    long_about = "The wayside depot: every site's train reports, alarms and health.\n\n\
        Every command takes --store: a SQLite file (sqlite:PATH or a path; the \
        embedded default for one site) or a PostgreSQL database \
        (postgres://USER:PASSWORD@HOST:PORT/DBNAME; for a network, with any \
        number of consumers sharing the broker's load: consume --share GROUP)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Consume every site's messages from the broker: check each against
    /// its schema, de-duplicate by message ID and store into the depot's
    /// database, until interrupted.
    Consume(ConsumeArgs),
    /// Per-site pass counts, alarms, status and the latest trains.
    Report {
        /// The depot's store (see `consume --help`).
        #[arg(long = "store", visible_alias = "db", value_name = "STORE")]
        db: StoreUrl,
        /// Trains listed per site.
        #[arg(long, default_value_t = 5)]
        latest: usize,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Write a pass's waveform file (Apache Arrow IPC, `wayside/waveform/v1`)
    /// as the site sent it, for pyarrow, pandas or any Arrow reader.
    Waveform {
        /// The depot's store (see `consume --help`).
        #[arg(long = "store", visible_alias = "db", value_name = "STORE")]
        db: StoreUrl,
        /// The site's ID.
        #[arg(long)]
        site: String,
        /// The pass's ID (its train report's `pass_id`).
        #[arg(long)]
        pass: String,
        /// The file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Every reading of one wheel across passes and sites, oldest first.
    Wheel {
        /// The depot's store (see `consume --help`).
        #[arg(long = "store", visible_alias = "db", value_name = "STORE")]
        db: StoreUrl,
        /// The wheel key: vehicle number, axle from the A end, side L or R
        /// (`218124712173:4:R`; the number may be written with its spaces
        /// and dash, `21 81 2471 217-3:4:R`).
        #[arg(long)]
        key: String,
        #[command(flatten)]
        format: Format,
    },
    /// Every pass of one vehicle, oldest first, with its wheel keys.
    Vehicle {
        /// The depot's store (see `consume --help`).
        #[arg(long = "store", visible_alias = "db", value_name = "STORE")]
        db: StoreUrl,
        /// The vehicle number (`948004230017`, `94 80 0423 001-7`,
        /// `TTGX 123456`).
        #[arg(long)]
        number: String,
        #[command(flatten)]
        format: Format,
    },
    /// Find each wheel's peak vertical force of a stored pass again in its
    /// stored waveform, beside the report's.
    Peaks {
        /// The depot's store (see `consume --help`).
        #[arg(long = "store", visible_alias = "db", value_name = "STORE")]
        db: StoreUrl,
        /// The site's ID.
        #[arg(long)]
        site: String,
        /// The pass's ID (its train report's `pass_id`).
        #[arg(long)]
        pass: String,
        /// Exit 1 if a wheel's peaks differ by more than this fraction.
        #[arg(long)]
        tolerance: Option<f64>,
        #[command(flatten)]
        format: Format,
    },
    /// Alarm cases: each wheel's exceedances across passes and sites, with
    /// their lifecycle.
    #[command(subcommand)]
    Cases(CasesCommand),
    /// Each site's bias from the same vehicles weighed at other sites on
    /// one trip: a site whose calibration drifts, found from traffic.
    #[command(subcommand)]
    Sites(SitesCommand),
    /// The limits cases are judged by: per owner, class or vehicle number
    /// prefix, kept in the store for every consumer and command.
    #[command(subcommand)]
    Limits(LimitsCommand),
    /// Delete the waveform files of passes older than the retention (by
    /// the pass's time), keeping reports and readings.
    Prune {
        /// The depot's store (see `consume --help`).
        #[arg(long = "store", visible_alias = "db", value_name = "STORE")]
        db: StoreUrl,
        /// Keep the waveforms of this many days (at least 1).
        #[arg(long, value_parser = retention_days)]
        waveform_retention_days: WaveformRetention,
    },
}

/// How a history or check is printed: text for people by default.
#[derive(Args)]
struct Format {
    /// Print JSON.
    #[arg(long, conflicts_with = "csv")]
    json: bool,
    /// Print CSV (a header line, then one line per row).
    #[arg(long)]
    csv: bool,
}

impl Format {
    fn print<T: serde::Serialize>(
        &self,
        value: &T,
        text: fn(&T) -> String,
        csv: fn(&T) -> String,
    ) -> anyhow::Result<()> {
        if self.json {
            print(&(serde_json::to_string_pretty(value)? + "\n"));
        } else if self.csv {
            print(&csv(value));
        } else {
            print(&text(value));
        }
        Ok(())
    }
}

/// A share group is one topic level: no `/`, `+` or `#`.
fn share_group(text: &str) -> Result<String, String> {
    if text.is_empty() || text.contains(['/', '+', '#']) {
        return Err(format!(
            "{text:?} is not a group name (one topic level, no / + #)"
        ));
    }
    Ok(text.to_string())
}

fn retention_days(text: &str) -> Result<WaveformRetention, String> {
    let days: u32 = text
        .parse()
        .map_err(|_| format!("{text:?} is not a whole number of days"))?;
    WaveformRetention::days(days).ok_or_else(|| "keep at least 1 day".to_string())
}

#[derive(Args)]
struct ConsumeArgs {
    /// The broker (mqtt://HOST:PORT or mqtts://HOST:PORT).
    #[arg(long)]
    broker: String,
    /// Where the depot keeps what it receives. A SQLite file, the embedded
    /// default for one site or a laptop: `sqlite:PATH` or a plain path
    /// (created if missing). A PostgreSQL database, the store for a whole
    /// network with any number of consumers:
    /// `postgres://USER:PASSWORD@HOST:PORT/DBNAME` (the schema is made or
    /// upgraded at start; the server is waited for up to 60 s). `--db` is
    /// the same option.
    #[arg(long = "store", visible_alias = "db", value_name = "STORE")]
    db: StoreUrl,
    /// Client ID of the depot's persistent session. Each consumer of a
    /// shared group needs its own, kept across restarts (`depot-1`,
    /// `depot-2`, ...): the broker holds a member's share of the messages
    /// in its session until it comes back under that ID.
    #[arg(long, default_value = "wayside-depot")]
    client_id: String,
    /// Topic filter.
    #[arg(long, default_value = "wayside/+/#")]
    topic: String,
    /// Share the subscription with every consumer started with the same
    /// GROUP (MQTT 5 shared subscription `$share/GROUP/FILTER`): the
    /// broker gives each message to one of them. For a network's depot on
    /// PostgreSQL with several consumers; implies `--mqtt-version 5`.
    #[arg(long, value_name = "GROUP", value_parser = share_group)]
    share: Option<String>,
    /// MQTT protocol: 3.1.1 (the default, and the embedded broker's) or 5
    /// (sessions with an expiry of a week; needed by --share).
    #[arg(long, value_parser = ["3.1.1", "5"])]
    mqtt_version: Option<String>,
    /// Larger messages are rejected (and counted).
    #[arg(long, default_value_t = DEFAULT_MAX_MESSAGE_BYTES)]
    max_message_bytes: usize,
    /// File with username = "..." and password = "...".
    #[arg(long)]
    credentials: Option<PathBuf>,
    /// CA certificates (PEM) of an mqtts:// broker.
    #[arg(long)]
    ca_file: Option<PathBuf>,
    /// Client certificate (PEM), with --key.
    #[arg(long, requires = "key")]
    cert: Option<PathBuf>,
    /// Private key (PEM) of --cert.
    #[arg(long, requires = "cert")]
    key: Option<PathBuf>,
    /// Delete waveform files of passes older than this many days (by the
    /// pass's time), at start and hourly; without it they are all kept.
    #[arg(long, value_parser = retention_days)]
    waveform_retention_days: Option<WaveformRetention>,
}

/// Logs go to stderr as text or, with `WAYSIDE_LOG_FORMAT=json`, one JSON
/// object per line; `RUST_LOG` sets the levels.
fn init_logs(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    let _ = if std::env::var("WAYSIDE_LOG_FORMAT").is_ok_and(|f| f == "json") {
        builder.json().flatten_event(true).try_init()
    } else {
        builder.try_init()
    };
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logs(match cli.command {
        Command::Consume(_) | Command::Prune { .. } => "info",
        _ => "warn",
    });
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("wayside-depot: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Report { db, latest, json } => {
            let r = report(&db, latest)?;
            if json {
                print(&(serde_json::to_string_pretty(&r)? + "\n"));
            } else {
                print(&report_text(&r));
            }
            Ok(())
        }
        Command::Consume(args) => consume(args),
        Command::Waveform {
            db,
            site,
            pass,
            out,
        } => {
            let bytes = wayside_depot::waveform_of_pass(&db, &site, &pass)?
                .with_context(|| format!("no waveform of pass {pass} from site {site} in {db}"))?;
            std::fs::write(&out, &bytes).with_context(|| format!("writing {}", out.display()))?;
            print(&format!("{} bytes to {}\n", bytes.len(), out.display()));
            Ok(())
        }
        Command::Wheel { db, key, format } => format.print(
            &wayside_depot::wheel_history(&db, &key)?,
            wayside_depot::wheel_history_text,
            wayside_depot::wheel_history_csv,
        ),
        Command::Vehicle { db, number, format } => format.print(
            &wayside_depot::vehicle_history(&db, &number)?,
            wayside_depot::vehicle_history_text,
            wayside_depot::vehicle_history_csv,
        ),
        Command::Peaks {
            db,
            site,
            pass,
            tolerance,
            format,
        } => {
            let check = wayside_depot::recompute_peaks(&db, &site, &pass)?;
            format.print(&check, wayside_depot::peaks_text, wayside_depot::peaks_csv)?;
            match tolerance {
                Some(t) if !check.within(t) => anyhow::bail!(
                    "pass {pass}: worst difference {:.3} %, {} peaks not found; the tolerance is {:.3} %",
                    check.worst_relative_difference.unwrap_or(0.0) * 100.0,
                    check.not_found,
                    t * 100.0
                ),
                _ => Ok(()),
            }
        }
        Command::Cases(c) => monitoring::cases(c),
        Command::Sites(c) => monitoring::sites(c),
        Command::Limits(c) => monitoring::limits(c),
        Command::Prune {
            db,
            waveform_retention_days,
        } => {
            let p = wayside_depot::prune_waveforms(
                &db,
                waveform_retention_days,
                std::time::SystemTime::now(),
            )?;
            print(&format!(
                "{} waveforms ({} bytes) of passes before {} deleted\n",
                p.waveforms, p.bytes, p.before
            ));
            Ok(())
        }
    }
}

fn consume(args: ConsumeArgs) -> anyhow::Result<()> {
    let broker = wayside_messages::parse_broker(&args.broker).context("--broker")?;
    let mut o = DepotOptions::new(broker, args.db);
    o.client_id = args.client_id;
    o.topic_filter = args.topic;
    o.mqtt_version = match args.mqtt_version.as_deref() {
        Some("5") => MqttVersion::V5,
        Some(_) => MqttVersion::V311,
        None if args.share.is_some() => MqttVersion::V5,
        None => MqttVersion::V311,
    };
    o.share_group = args.share;
    o.max_message_bytes = args.max_message_bytes;
    o.waveform_retention = args.waveform_retention_days;
    if let Some(path) = &args.credentials {
        o.credentials = Some(wayside_messages::Credentials::from_file(path)?);
    }
    if let Some(ca_file) = args.ca_file {
        o.tls = Some(wayside_messages::TlsFiles {
            ca_file,
            client: args.cert.zip(args.key),
        });
    }
    let stop = stop_on_signal()?;
    wayside_depot::run(&o, Arc::new(DepotStats::default()), stop).context("the depot consumer")?;
    Ok(())
}

/// Raises the returned flag on SIGINT or SIGTERM.
fn stop_on_signal() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            rt.block_on(async {
                use tokio::signal::unix::{SignalKind, signal};
                let Ok(mut term) = signal(SignalKind::terminate()) else {
                    return;
                };
                tokio::select! {
                    _ = term.recv() => {}
                    _ = tokio::signal::ctrl_c() => {}
                }
                flag.store(true, Ordering::SeqCst);
            })
        })?;
    Ok(stop)
}
