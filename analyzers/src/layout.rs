//! The site as the analysers see it: where each instrument stands, which
//! channels they keep samples of, and when an axle is at a track position.

use wayside_types::config::{ChannelKind, SiteConfig, Thresholds};
use wayside_types::payload::DetectorEvent;
use wayside_types::units::Rail;

/// A crib bridge, vertical or lateral.
#[derive(Debug, Clone)]
pub(crate) struct Crib {
    pub(crate) site_index: usize,
    pub(crate) rail: Rail,
    /// The station whose time the detector gives the wheel at this crib
    /// (`usize::MAX` for a lateral bridge, timed by its position).
    pub(crate) station: usize,
    pub(crate) length_m: f64,
    pub(crate) x_m: f64,
}

/// An axlebox scanner.
#[derive(Debug, Clone)]
pub(crate) struct Scanner {
    pub(crate) site_index: usize,
    pub(crate) rail: Rail,
    pub(crate) x_m: f64,
}

/// A rail accelerometer.
#[derive(Debug, Clone)]
pub(crate) struct Accelerometer {
    pub(crate) site_index: usize,
    pub(crate) rail: Rail,
    pub(crate) x_m: f64,
    pub(crate) rate_hz: f64,
}

/// The instruments, their configuration and the thresholds, from the site.
#[derive(Debug)]
pub(crate) struct Layout {
    /// Vertical bridges, station by station.
    pub(crate) cribs: Vec<Crib>,
    /// Lateral bridges (same crib geometry as the vertical ones).
    pub(crate) laterals: Vec<Crib>,
    pub(crate) scanners: Vec<Scanner>,
    pub(crate) ambient: Option<usize>,
    pub(crate) accels: Vec<Accelerometer>,
    pub(crate) wheel_diameter_m: f64,
    pub(crate) stations_x: Vec<f64>,
    pub(crate) min_qp_load_kn: f64,
    /// The detector's threshold for a wheel in a crib.
    pub(crate) wheel_on_kn: f64,
    pub(crate) th: Thresholds,
    /// Cross-talk per rail: vertical reads a·Q, lateral reads b·P.
    pub(crate) crosstalk: [(f64, f64); 2],
    /// Site channel index → the sample period of a channel the analysers
    /// keep a ring of.
    pub(crate) periods_ns: Vec<Option<i64>>,
}

impl Layout {
    pub(crate) fn new(site: &SiteConfig) -> Layout {
        let mut cribs = Vec::new();
        let mut periods_ns = vec![None; site.channels.len()];
        for (si, st) in site.stations.iter().enumerate() {
            for &ci in &st.channels {
                let Some(ch) = site.channel(ci) else { continue };
                if ch.kind != ChannelKind::VerticalBridge {
                    continue;
                }
                cribs.push(Crib {
                    site_index: ci.as_usize(),
                    rail: ch.rail.unwrap_or(Rail::A),
                    station: si,
                    length_m: ch.crib_length_m.unwrap_or(0.3),
                    x_m: ch.position_m.unwrap_or(0.0),
                });
                periods_ns[ci.as_usize()] = Some((1e9 / ch.sample_rate_hz).round() as i64);
            }
        }
        let mut laterals = Vec::new();
        let mut scanners = Vec::new();
        let mut ambient = None;
        let mut accels = Vec::new();
        for ch in &site.channels {
            let period = (1e9 / ch.sample_rate_hz.max(1e-3)).round() as i64;
            let site_index = ch.index.as_usize();
            let rail = ch.rail.unwrap_or(Rail::A);
            let x_m = ch.position_m.unwrap_or(0.0);
            match ch.kind {
                ChannelKind::LateralBridge => laterals.push(Crib {
                    site_index,
                    rail,
                    station: usize::MAX,
                    length_m: ch.crib_length_m.unwrap_or(0.3),
                    x_m,
                }),
                ChannelKind::AxleboxScanner => scanners.push(Scanner {
                    site_index,
                    rail,
                    x_m,
                }),
                ChannelKind::AmbientTemperature => ambient = Some(site_index),
                ChannelKind::RailAccelerometer => accels.push(Accelerometer {
                    site_index,
                    rail,
                    x_m,
                    rate_hz: ch.sample_rate_hz,
                }),
                _ => continue,
            }
            periods_ns[site_index] = Some(period);
        }
        Layout {
            cribs,
            laterals,
            scanners,
            ambient,
            accels,
            wheel_diameter_m: site.detection.nominal_wheel_diameter_m,
            stations_x: site.stations.iter().map(|s| s.position_m).collect(),
            min_qp_load_kn: site.thresholds.min_vertical_for_qp_kn,
            wheel_on_kn: site.detection.wheel_on_kn,
            th: site.thresholds.clone(),
            crosstalk: [
                site.crosstalk.for_rail(Rail::A),
                site.crosstalk.for_rail(Rail::B),
            ],
            periods_ns,
        }
    }

    /// Half the longest vertical crib, m (at least 0.15).
    pub(crate) fn half_crib_m(&self) -> f64 {
        self.cribs.iter().map(|c| c.length_m).fold(0.3, f64::max) / 2.0
    }

    /// When the axle was (or will be) at track position `x`: the line
    /// through its times over the stations.
    pub(crate) fn time_at(&self, ev: &DetectorEvent, x: f64) -> Option<i64> {
        let pts: Vec<(f64, f64)> = self
            .stations_x
            .iter()
            .zip(&ev.station_t_ns[..ev.n_stations as usize])
            .filter(|(_, t)| **t != DetectorEvent::NO_TIME)
            .map(|(x, t)| (*x, (*t - ev.t_ns) as f64 * 1e-9))
            .collect();
        let n = pts.len() as f64;
        if pts.len() < 2 {
            return None;
        }
        let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
        let mt = pts.iter().map(|p| p.1).sum::<f64>() / n;
        let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
        let sxt: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - mt)).sum();
        if sxx <= 0.0 {
            return None;
        }
        let slope = sxt / sxx;
        let dt = mt + slope * (x - mx);
        // A standing or badly timed axle puts the position out of reach.
        (dt.is_finite() && dt.abs() < 600.0).then(|| ev.t_ns + (dt * 1e9) as i64)
    }
}

/// The axle's speed, m/s, never below 0.05 (a standing axle's windows
/// stay finite).
pub(crate) fn speed_mps(ev: &DetectorEvent) -> f64 {
    (ev.speed_mps as f64).max(0.05)
}

/// The latest time the detector gives the axle at a station (its own time
/// where it gives none).
pub(crate) fn last_station_t(ev: &DetectorEvent) -> i64 {
    ev.station_t_ns[..ev.n_stations as usize]
        .iter()
        .copied()
        .filter(|&t| t != DetectorEvent::NO_TIME)
        .max()
        .unwrap_or(ev.t_ns)
}
