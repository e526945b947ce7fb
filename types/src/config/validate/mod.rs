//! Validation: one function per section of the file, each reporting its
//! problems under the section's dotted keys and building its runtime part.
//! The sections are checked in the order the problems are listed in.

mod channels;
mod detection;
mod inputs;
mod roster;
mod site;
mod stations;
mod storage;
mod thresholds;
mod uplink;

use std::path::{Path, PathBuf};

use super::CONFIG_VERSION;
use super::error::{ConfigError, ConfigProblem};
use super::raw::RawSiteConfig;
use super::runtime::{IioPaths, SiteConfig, TravelDirection};

/// The problems found so far, in the order they were found.
struct Problems(Vec<ConfigProblem>);

impl Problems {
    fn push(&mut self, key: impl Into<String>, problem: impl Into<String>) {
        self.0.push(ConfigProblem {
            key: key.into(),
            problem: problem.into(),
        });
    }
    fn positive(&mut self, key: &str, v: f64) {
        if !(v.is_finite() && v > 0.0) {
            self.push(key, format!("must be a positive number, got {v}"));
        }
    }
    fn finite(&mut self, key: &str, v: f64) {
        if !v.is_finite() {
            self.push(key, format!("must be a finite number, got {v}"));
        }
    }
}

fn valid_identifier(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 64
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

fn parse_direction(s: &str) -> Option<TravelDirection> {
    match s {
        "increasing" => Some(TravelDirection::Increasing),
        "decreasing" => Some(TravelDirection::Decreasing),
        _ => None,
    }
}

/// A path from the file: relative ones are relative to `base_dir`.
fn resolve(base_dir: &Path, s: &str) -> PathBuf {
    let path = PathBuf::from(s);
    if path.is_absolute() {
        path
    } else {
        base_dir.join(path)
    }
}

impl RawSiteConfig {
    /// Checks every value and builds the runtime configuration.
    pub fn validate(&self, base_dir: &Path) -> Result<SiteConfig, ConfigError> {
        let mut p = Problems(Vec::new());
        check_version(self.config_version, &mut p);
        let site = site::validate_site(&self.site, &mut p);
        let track = site::validate_track(&self.track, &mut p);
        let inputs = inputs::validate_inputs(&self.buses, &self.iio_devices, &mut p);
        let channels = channels::validate_channels(self, &inputs, &mut p);
        let stations = stations::validate_stations(&channels, &self.detection, &mut p);
        let detection = detection::validate_detection(&self.detection, &mut p);
        let formations = roster::validate_formations(&self.formations, &mut p);
        let thresholds = thresholds::validate_thresholds(&self.thresholds, &mut p);
        let storage = storage::validate_storage(&self.storage, base_dir, &mut p);
        thresholds::validate_crosstalk(&self.crosstalk, &mut p);
        let uplink = uplink::validate_uplink(&self.uplink, base_dir, &mut p);

        if !p.0.is_empty() {
            return Err(ConfigError::Invalid(p.0));
        }
        Ok(SiteConfig {
            site,
            track,
            dbc_file: resolve(base_dir, &self.can.dbc_file),
            buses: inputs.buses,
            iio: IioPaths {
                sysfs_root: resolve(base_dir, &self.iio.sysfs_root),
                dev_root: resolve(base_dir, &self.iio.dev_root),
            },
            iio_devices: inputs.iio_devices,
            channels,
            stations,
            detection,
            thresholds,
            storage,
            uplink,
            crosstalk: self.crosstalk,
            formations,
        })
    }
}

fn check_version(version: u32, p: &mut Problems) {
    if version != CONFIG_VERSION {
        p.push(
            "config_version",
            format!("this build reads version {CONFIG_VERSION}, the file says {version}"),
        );
    }
}
