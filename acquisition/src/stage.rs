//! The acquisition stage: a frame source bound to the iceoryx2 sample and
//! beacon services.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use wayside_types::payload::{BeaconEvent, SampleBlock};
use wayside_types::services::{self, BEACONS, DropCounter, PortError, SAMPLES};

use crate::assembler::{AcquisitionStats, Assembler, Output};
use crate::codec::WireFormat;
use crate::source::{FrameSource, SourceError, SourceEvent};

/// How the stage runs.
#[derive(Debug, Clone)]
pub struct AcquisitionOptions {
    /// iceoryx2 namespace shared by the stages of one appliance.
    pub namespace: String,
    /// Before publishing, wait this long for the pass detector and the
    /// analysers to subscribe (so that a replay loses nothing at start).
    pub wait_for_consumers: Duration,
    /// Sample-service subscribers to wait for.
    pub expected_consumers: usize,
}

/// Why the stage stopped with an error.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AcquisitionError {
    #[error(transparent)]
    Port(#[from] PortError),
    #[error(transparent)]
    Source(#[from] SourceError),
    #[error("cannot publish on {service}: {detail}")]
    Publish {
        service: &'static str,
        detail: String,
    },
}

/// Reads `source` until it ends or `stop` is raised, publishing sample blocks
/// and beacon readings. Returns the counters.
pub fn run(
    wire: WireFormat,
    source: &mut dyn FrameSource,
    options: &AcquisitionOptions,
    stop: Arc<AtomicBool>,
) -> Result<AcquisitionStats, AcquisitionError> {
    let node = services::create_node(&options.namespace, "acquisition")?;
    let sample_service = services::open_edge::<SampleBlock>(&node, &SAMPLES)?;
    let beacon_service = services::open_edge::<BeaconEvent>(&node, &BEACONS)?;
    let drops = Arc::new(DropCounter::default());
    let samples = services::publisher(&sample_service, &SAMPLES, stop.clone(), drops.clone())?;
    let beacons = services::publisher(&beacon_service, &BEACONS, stop.clone(), drops.clone())?;

    let seen = services::wait_for_subscribers(
        &node,
        &sample_service,
        options.expected_consumers,
        options.wait_for_consumers,
        &stop,
    );
    if seen < options.expected_consumers {
        tracing::warn!(
            seen,
            expected = options.expected_consumers,
            "starting before all consumers subscribed to the sample service"
        );
    }
    use iceoryx2::port::update_connections::UpdateConnections as _;
    let _ = samples.update_connections();
    let _ = beacons.update_connections();

    tracing::info!(source = %source.describe(), "acquisition started");
    let mut asm = Assembler::new(wire);
    let mut out = Vec::with_capacity(16);
    let mut latest_ns = i64::MIN;
    let mut last_check = Instant::now();
    let started = Instant::now();

    let publish = |out: &mut Vec<Output>| -> Result<(), AcquisitionError> {
        for o in out.drain(..) {
            match o {
                Output::Block(b) => {
                    let s = samples
                        .loan_uninit()
                        .map_err(|e| AcquisitionError::Publish {
                            service: SAMPLES.name,
                            detail: format!("{e:?}"),
                        })?;
                    s.write_payload(*b)
                        .send()
                        .map_err(|e| AcquisitionError::Publish {
                            service: SAMPLES.name,
                            detail: format!("{e:?}"),
                        })?;
                }
                Output::Beacon(ev) => {
                    let s = beacons
                        .loan_uninit()
                        .map_err(|e| AcquisitionError::Publish {
                            service: BEACONS.name,
                            detail: format!("{e:?}"),
                        })?;
                    s.write_payload(ev)
                        .send()
                        .map_err(|e| AcquisitionError::Publish {
                            service: BEACONS.name,
                            detail: format!("{e:?}"),
                        })?;
                }
            }
        }
        Ok(())
    };

    loop {
        wayside_types::liveness::beat(wayside_types::liveness::Stage::Acquisition);
        if last_check.elapsed() >= Duration::from_millis(20) {
            last_check = Instant::now();
            if node.wait(Duration::ZERO).is_err() {
                stop.store(true, Ordering::Relaxed);
            }
        }
        if stop.load(Ordering::Relaxed) {
            asm.flush(&mut out);
            publish(&mut out)?;
            break;
        }
        match source.next_event(Duration::from_millis(50))? {
            SourceEvent::Frame(f) => {
                latest_ns = latest_ns.max(f.t_ns);
                asm.push(&f, &mut out);
            }
            SourceEvent::Idle => {
                if latest_ns != i64::MIN {
                    asm.flush_older_than(latest_ns, &mut out);
                }
            }
            SourceEvent::End => {
                asm.finish(&mut out);
                publish(&mut out)?;
                break;
            }
        }
        if !out.is_empty() {
            publish(&mut out)?;
        }
    }

    let src = source.stats();
    let stats = asm.stats_mut();
    stats.bad_lines = src.bad_lines;
    stats.unknown_bus_frames = src.unknown_bus_frames;
    stats.dropped_blocks = drops.dropped.load(Ordering::Relaxed);
    let stats = stats.clone();
    tracing::info!(
        frames = stats.frames,
        blocks = stats.blocks,
        bad_lines = stats.bad_lines,
        unknown_ids = stats.unknown_id_frames,
        lost_frames = stats.lost_frames,
        dropped_blocks = stats.dropped_blocks,
        elapsed_s = started.elapsed().as_secs_f64(),
        "acquisition finished"
    );
    Ok(stats)
}
