//! `wayside-lab`: the daemon against the simulator (demo, accuracy) and an
//! embedded broker.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use wayside_acquisition::LoadedSite;
use wayside_lab::EmbeddedBroker;
use wayside_lab::accuracy;

/// Prints to stdout; a closed pipe ends the program quietly instead of
/// panicking as `println!` would.
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if writeln!(std::io::stdout(), $($arg)*).is_err() {
            std::process::exit(0);
        }
    }};
}

/// `wayside-lab demo` exits with this when the broker left results unacknowledged.
const EXIT_PENDING: u8 = 3;

mod demo;

#[derive(Parser)]
#[command(
    name = "wayside-lab",
    version,
    about = "The wayside daemon against the simulator: demo, accuracy, an embedded broker"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The embedded default: simulated trains through the whole pipeline into
    /// SQLite and an embedded MQTT broker, with a summary of each train.
    Demo {
        /// Use this broker instead of starting an embedded one.
        #[arg(long)]
        broker: Option<String>,
        /// Where the log, the truth and the database are written.
        #[arg(long, default_value = "demo-data")]
        data_dir: PathBuf,
        /// iceoryx2 namespace of the stages (default: a private one).
        #[arg(long)]
        namespace: Option<String>,
    },
    /// Run the scenario library through the pipeline's cores and print the
    /// errors against the simulator's ground truth.
    Accuracy {
        /// The scenario library.
        #[arg(long, default_value = "scenarios")]
        scenarios: PathBuf,
        /// Print the scores as JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// A local MQTT broker (the embedded rumqttd) on 127.0.0.1, for demos and
    /// tests, until killed.
    Broker {
        /// Port to listen on (0: a free one, printed).
        #[arg(long, default_value_t = 1883)]
        port: u16,
    },
}

fn init_logs(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
    wayside_types::services::quiet_iceoryx_logs();
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logs(match cli.command {
        Command::Broker { .. } => "info,rumqttd=warn",
        _ => "warn,rumqttd=off",
    });
    match run(cli) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("wayside-lab: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<u8> {
    match cli.command {
        Command::Demo {
            broker,
            data_dir,
            namespace,
        } => demo::run(broker, data_dir, namespace),
        Command::Accuracy { scenarios, json } => {
            print_accuracy(&scenarios, json)?;
            Ok(0)
        }
        Command::Broker { port } => {
            let b = if port == 0 {
                EmbeddedBroker::start()?
            } else {
                EmbeddedBroker::start_on(port)?
            };
            outln!("MQTT broker listening on {}", b.url());
            loop {
                std::thread::park();
            }
        }
    }
}

fn print_accuracy(scenarios: &std::path::Path, json: bool) -> anyhow::Result<()> {
    let site = LoadedSite::reference()?;
    let runs = accuracy::evaluate_library(&site, scenarios)?;
    let alarms = accuracy::compare_alarms(&runs, &site.site.thresholds, accuracy::FAULT_SCENARIOS);
    let scores: Vec<_> = runs.into_iter().flat_map(|(_, _, s)| s).collect();
    if json {
        outln!("{}", serde_json::to_string_pretty(&scores)?);
    } else {
        outln!("{}", accuracy::table(&scores).trim_end_matches('\n'));
        outln!(
            "\nalarms against the truth (scenarios with instruments broken on purpose left out: {}):",
            accuracy::FAULT_SCENARIOS.join(", ")
        );
        outln!("{}", accuracy::alarm_table(&alarms).trim_end_matches('\n'));
    }
    Ok(())
}
