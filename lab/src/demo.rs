//! `wayside-lab demo`: simulated trains through the whole pipeline into
//! SQLite and a broker, each train's summary next to the simulator's truth.

use std::io::BufWriter;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context as _;
use wayside::pipeline;
use wayside::summary::train_summary;
use wayside_acquisition::LoadedSite;
use wayside_lab::EmbeddedBroker;
use wayside_sim_rig::{LogSink, Scenario, SiteModel, generate_into};
use wayside_storage::Reader;

/// Scenarios the demo runs, embedded so that the binary runs anywhere.
const DEMO_SCENARIOS: [(&str, &str); 2] = [
    (
        "commuter-4car-80kmh",
        include_str!("../../scenarios/commuter-4car-80kmh.toml"),
    ),
    (
        "freight-no-beacon",
        include_str!("../../scenarios/freight-no-beacon.toml"),
    ),
];

pub fn run(broker: Option<String>, data_dir: PathBuf, ns: Option<String>) -> anyhow::Result<u8> {
    std::fs::create_dir_all(&data_dir)
        .with_context(|| format!("cannot create {}", data_dir.display()))?;
    let data_dir = data_dir
        .canonicalize()
        .with_context(|| format!("cannot resolve {}", data_dir.display()))?;
    let broker_url = match broker {
        Some(url) => url,
        None => {
            let b = EmbeddedBroker::start()?;
            outln!("embedded MQTT broker listening on {}", b.url());
            b.url()
        }
    };
    let mut site = LoadedSite::reference()?;
    site.site.override_data_dir(data_dir.clone());
    site.site.override_broker(&broker_url).context("--broker")?;

    // Simulate the trains into one log, one after the other.
    let log_path = data_dir.join("demo.log");
    let file = std::fs::File::create(&log_path)
        .with_context(|| format!("cannot create {}", log_path.display()))?;
    let mut w = LogSink {
        out: BufWriter::new(file),
    };
    let model = SiteModel::build(&site.site)?;
    let mut start = None;
    let mut truths = Vec::new();
    for (name, text) in DEMO_SCENARIOS {
        let mut sc = Scenario::from_toml_str(text, name)?;
        if let Some(s) = start {
            sc.start_unix_s = s;
        }
        let truth = generate_into(&site.site, &site.wire, &model, &sc, name, &mut w)?;
        start = Some(truth.end_s + 1.0);
        truths.push(truth);
    }
    drop(w);
    let truth_path = data_dir.join("demo-truth.json");
    std::fs::write(&truth_path, serde_json::to_string_pretty(&truths)?)
        .with_context(|| format!("cannot write {}", truth_path.display()))?;
    outln!(
        "simulated {} trains on site {} -> {}",
        truths.len(),
        site.site.site.id,
        log_path.display()
    );

    let ns = ns.unwrap_or_else(|| format!("demo-{}", std::process::id()));
    let out = pipeline::replay(&site, &log_path, &ns, Duration::from_secs(60))?;
    outln!(
        "pipeline: {} frames decoded, {} passes stored, {} train reports acknowledged by {} in {:.2} s\n",
        out.acquisition.decoded_frames,
        out.passes_stored,
        out.acknowledged,
        broker_url,
        out.elapsed.as_secs_f64()
    );
    let reader = Reader::open(&out.database)?;
    for p in reader.passes()? {
        let r = reader.report(&site.site, &p.pass_id)?;
        outln!("{}", train_summary(&r));
    }
    for t in truths
        .iter()
        .flat_map(|t| t.trains.iter().map(move |r| (t, r)))
    {
        outln!(
            "simulator truth for {}: {} axles, {:.2} t at {:.1} km/h",
            t.0.scenario,
            t.1.axle_count,
            t.1.mass_t,
            t.1.speed_kmh
        );
    }
    outln!("\nresults: {}", out.database.display());
    if out.pending > 0 {
        eprintln!(
            "wayside: {} result(s) were not acknowledged by the broker",
            out.pending
        );
        return Ok(crate::EXIT_PENDING);
    }
    Ok(0)
}
