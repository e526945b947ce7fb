//! Each wheel's peak vertical force found again in the stored waveform
//! (`wayside-depot peaks`): the depot checks a site's figures from the
//! site's own traces, by the method `scripts/waveform_peaks.py` uses with
//! pyarrow alone.

use serde::{Deserialize as _, Serialize};
use wayside_messages::{TrainReport, Waveform, WaveformChannel, WaveformError};

use crate::DepotError;
use crate::db::{Store, StoreUrl};
use crate::sql::{SqlError, args};
use crate::time::parse_utc_ns;

/// Why the peaks could not be found again.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PeakError {
    #[error("no train report of pass {pass_id} from site {site_id}")]
    NoReport { site_id: String, pass_id: String },
    #[error("no waveform of pass {pass_id} from site {site_id}")]
    NoWaveform { site_id: String, pass_id: String },
    #[error("the stored report {message_id} cannot be read")]
    Report {
        message_id: String,
        #[source]
        error: serde_json::Error,
    },
    #[error("the stored waveform of pass {pass_id} cannot be read")]
    Waveform {
        pass_id: String,
        #[source]
        error: WaveformError,
    },
    #[error("report {message_id}: axle {axle} has time {time:?}, which is not a UTC time")]
    AxleTime {
        message_id: String,
        axle: i64,
        time: String,
    },
    #[error(transparent)]
    Depot(#[from] DepotError),
}

/// One wheel's peak as reported and as found in the waveform.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct WheelPeak {
    pub axle_index: i64,
    pub rail: String,
    pub key: Option<String>,
    pub report_peak_kn: Option<f64>,
    /// `None` where the axle's speed is unknown or under 0.5 m/s, or no
    /// vertical bridge of the rail has a sample in the window.
    pub recomputed_peak_kn: Option<f64>,
    /// `|recomputed - report| / |report|`; `None` without both peaks.
    pub relative_difference: Option<f64>,
}

/// A pass's peaks checked against its waveform.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct PeakCheck {
    pub site_id: String,
    pub pass_id: String,
    pub message_id: String,
    pub wheels: Vec<WheelPeak>,
    /// The largest relative difference of the wheels with both peaks.
    pub worst_relative_difference: Option<f64>,
    /// Wheels with a reported peak that the waveform does not show.
    pub not_found: usize,
}

impl PeakCheck {
    /// Every reported peak was found, within `tolerance` (a fraction).
    pub fn within(&self, tolerance: f64) -> bool {
        self.not_found == 0
            && self
                .worst_relative_difference
                .is_none_or(|d| d <= tolerance)
    }
}

/// Finds every wheel's peak vertical force of a stored pass again in its
/// stored waveform and sets it beside the report's.
///
/// The method, the same as `scripts/waveform_peaks.py`: each vertical
/// bridge's zero is the median (the upper one of an even count) of its
/// samples in the first 0.25 s, before the train. The axle is over a
/// bridge at its report time plus the bridge's distance from the first
/// bridge in the direction of travel divided by the axle's speed; the
/// window is the bridge's crib length (0.2 m where not given) centred on
/// that time, in samples from `t0_ns` by `period_ns`. The wheel's peak is
/// the highest sample above zero in the windows of its rail's bridges;
/// lost samples (NaN) are skipped. Axles slower than 0.5 m/s have none.
pub fn recompute_peaks(
    store: impl Into<StoreUrl>,
    site_id: &str,
    pass_id: &str,
) -> Result<PeakCheck, PeakError> {
    let db = store.into();
    let report = crate::sql::block_on(async {
        let mut store = Store::open_for_reading(&db, 2).await?;
        let r = async {
            let mut s = store.db.session().await?;
            let mut tx = s.begin_read().await?;
            let row = tx
                .query_opt(
                    "SELECT m.message_id, m.payload FROM passes p JOIN messages m ON m.message_id = p.message_id
                     WHERE p.site_id = ?1 AND p.pass_id = ?2 ORDER BY p.received_ns LIMIT 1",
                    args![site_id, pass_id],
                )
                .await?;
            row.map(|r| Ok::<_, SqlError>((r.get::<String>(0)?, r.get::<String>(1)?)))
                .transpose()
        }
        .await;
        r.map_err(|e| store.error(e))
    })
    .map_err(DepotError::Runtime)??;
    let (message_id, payload) = report.ok_or_else(|| PeakError::NoReport {
        site_id: site_id.into(),
        pass_id: pass_id.into(),
    })?;
    let report = serde_json::from_str::<serde_json::Value>(&payload)
        .and_then(|v| TrainReport::deserialize(&v))
        .map_err(|error| PeakError::Report {
            message_id: message_id.clone(),
            error,
        })?;
    let bytes =
        crate::waveform_of_pass(&db, site_id, pass_id)?.ok_or_else(|| PeakError::NoWaveform {
            site_id: site_id.into(),
            pass_id: pass_id.into(),
        })?;
    let waveform = Waveform::from_arrow_ipc(&bytes).map_err(|error| PeakError::Waveform {
        pass_id: pass_id.into(),
        error,
    })?;
    let wheels = peaks_of(&report, &waveform)?;
    let worst = wheels
        .iter()
        .filter_map(|w| w.relative_difference)
        .reduce(f64::max);
    let not_found = wheels
        .iter()
        .filter(|w| w.report_peak_kn.is_some_and(|p| p != 0.0) && w.recomputed_peak_kn.is_none())
        .count();
    Ok(PeakCheck {
        site_id: site_id.into(),
        pass_id: pass_id.into(),
        message_id,
        wheels,
        worst_relative_difference: worst,
        not_found,
    })
}

/// The zero of a bridge: the median of its first `n` samples that are not
/// lost, 0 if all are.
fn zero_of(samples: &[f32], n: usize) -> f64 {
    let mut quiet: Vec<f64> = samples
        .iter()
        .take(n)
        .filter(|v| !v.is_nan())
        .map(|&v| f64::from(v))
        .collect();
    quiet.sort_by(f64::total_cmp);
    quiet.get(quiet.len() / 2).copied().unwrap_or(0.0)
}

/// The highest sample above `zero` of `ch` between `from_ns` and `to_ns`
/// (sample indices truncated as the script's `int()` does).
fn window_max(ch: &WaveformChannel, zero: f64, from_ns: f64, to_ns: f64) -> Option<f64> {
    let period = ch.period_ns as f64;
    let t0 = ch.t0_ns as f64;
    let len = ch.samples.len() as i64;
    let i0 = (((from_ns - t0) / period) as i64).clamp(0, len) as usize;
    let i1 = (((to_ns - t0) / period) as i64 + 1).clamp(0, len) as usize;
    ch.samples
        .get(i0..i1.max(i0))?
        .iter()
        .filter(|v| !v.is_nan())
        .map(|&v| f64::from(v) - zero)
        .reduce(f64::max)
}

/// Every wheel's peak from the waveform (see [`recompute_peaks`]).
fn peaks_of(report: &TrainReport, w: &Waveform) -> Result<Vec<WheelPeak>, PeakError> {
    let bridges: Vec<(&WaveformChannel, f64, f64)> = w
        .channels
        .iter()
        .filter(|c| c.kind == "vertical_bridge" && c.period_ns > 0)
        .filter_map(|c| {
            let zero = zero_of(&c.samples, (0.25e9 / c.period_ns as f64) as usize);
            Some((c, c.position_m?, zero))
        })
        .collect();
    let increasing = report.direction.as_deref() != Some("decreasing");
    let first_x = bridges
        .iter()
        .map(|b| b.1)
        .reduce(if increasing { f64::min } else { f64::max });
    let sign = if increasing { 1.0 } else { -1.0 };
    let mut out = Vec::new();
    for axle in &report.axles {
        let v = axle.speed_kmh.unwrap_or(0.0) / 3.6;
        let t_axle = parse_utc_ns(&axle.time).ok_or_else(|| PeakError::AxleTime {
            message_id: report.message_id.clone(),
            axle: axle.index,
            time: axle.time.clone(),
        })? as f64;
        for wheel in &axle.wheels {
            let found = match first_x {
                Some(first_x) if v > 0.5 => bridges
                    .iter()
                    .filter(|b| b.0.rail.as_deref() == Some(wheel.rail.as_str()))
                    .filter_map(|&(ch, x, zero)| {
                        let t_over = t_axle + (x - first_x) * sign / v * 1e9;
                        // As the script's `crib_length_m or 0.2`: zero means unknown too.
                        let crib = ch.crib_length_m.filter(|&c| c != 0.0).unwrap_or(0.2);
                        let half = crib / 2.0 / v * 1e9;
                        window_max(ch, zero, t_over - half, t_over + half)
                    })
                    .reduce(f64::max),
                _ => None,
            };
            let relative_difference = match (wheel.peak_kn, found) {
                (Some(want), Some(got)) if want != 0.0 => Some((got - want).abs() / want.abs()),
                _ => None,
            };
            out.push(WheelPeak {
                axle_index: axle.index,
                rail: wheel.rail.clone(),
                key: wheel.key.clone(),
                report_peak_kn: wheel.peak_kn,
                recomputed_peak_kn: found,
                relative_difference,
            });
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::train_report;

    /// A bridge on rail `rail` at `x` m: zero at 2 kN, and `kn` above it
    /// for 1 ms around `peak_ns`, sampled every 0.5 ms from `t0`.
    fn bridge(rail: &str, x: f64, t0: i64, peak_ns: i64, kn: f32) -> WaveformChannel {
        let period = 500_000;
        let samples = (0..4000)
            .map(|i| {
                let t = t0 + i * period;
                if (t - peak_ns).abs() <= 500_000 {
                    2.0 + kn
                } else if i == 7 {
                    f32::NAN
                } else {
                    2.0
                }
            })
            .collect();
        WaveformChannel {
            channel: format!("{rail}-V{x}"),
            kind: "vertical_bridge".into(),
            rail: Some(rail.into()),
            position_m: Some(x),
            crib_length_m: Some(0.2),
            unit: "kN".into(),
            t0_ns: t0,
            period_ns: period,
            samples,
        }
    }

    #[test]
    fn the_peak_is_found_over_the_bridge_the_axle_crosses_and_above_its_zero() {
        let report = TrainReport::deserialize(&train_report(2)).expect("report");
        let axle_ns = parse_utc_ns(&report.axles[0].time).expect("time");
        // 80 km/h: 0.6 m further on is 27 ms later.
        let later = axle_ns + (0.6 / (80.0 / 3.6) * 1e9) as i64;
        let t0 = axle_ns - 1_000_000_000;
        let w = Waveform {
            message_id: "0190a000-0000-7000-8000-000000000003".into(),
            site_id: "K12".into(),
            pass_id: report.pass_id.clone(),
            software_version: "wayside 0.1.0".into(),
            calibration_version: "cal-0123456789abcdef".into(),
            channels: vec![
                bridge("A", 0.0, t0, axle_ns, 66.0),
                bridge("A", 0.6, t0, later, 70.0),
                // Rail B's bridge peaks away from the axle: not its wheel's.
                bridge("B", 0.0, t0, axle_ns + 200_000_000, 99.0),
            ],
        };
        let peaks = peaks_of(&report, &w).expect("peaks");
        assert_eq!(peaks.len(), 4);
        assert_eq!(peaks[0].rail, "A");
        assert_eq!(peaks[0].recomputed_peak_kn, Some(70.0));
        assert_eq!(peaks[0].key.as_deref(), Some("218124712173:2:R"));
        let d = peaks[0].relative_difference.expect("difference");
        assert!((d - 4.0 / 66.0).abs() < 1e-12, "{d}");
        assert_eq!(peaks[1].recomputed_peak_kn, Some(0.0), "only the zero on B");
    }

    #[test]
    fn a_standing_axle_has_no_peak_rather_than_a_wrong_one() {
        let mut r = train_report(2);
        r["axles"][0]["speed_kmh"] = serde_json::json!(1.0);
        let report = TrainReport::deserialize(&r).expect("report");
        let w = Waveform {
            message_id: "0190a000-0000-7000-8000-000000000003".into(),
            site_id: "K12".into(),
            pass_id: report.pass_id.clone(),
            software_version: "wayside 0.1.0".into(),
            calibration_version: "cal-0123456789abcdef".into(),
            channels: vec![bridge("A", 0.0, 0, 0, 1.0)],
        };
        let peaks = peaks_of(&report, &w).expect("peaks");
        assert_eq!(peaks[0].recomputed_peak_kn, None);
        assert_eq!(peaks[0].relative_difference, None);
        assert!(peaks[2].recomputed_peak_kn.is_none(), "no samples then");
    }
}
