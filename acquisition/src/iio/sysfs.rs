//! The sysfs side of an IIO device: finding it, reading its scan
//! elements, scales and offsets, and writing its configuration.

use std::path::{Path, PathBuf};

use super::{ScanElement, ScanLayout, ScanLayoutError, ScanType};

/// What went wrong with an IIO device; every variant names the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum IioError {
    #[error(
        "no IIO device {wanted:?} under {root} (found: {})",
        if found.is_empty() { "none".to_string() } else { found.join(", ") }
    )]
    NoDevice {
        root: PathBuf,
        wanted: String,
        found: Vec<String>,
    },
    #[error("cannot read {path}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {value:?} to {path}")]
    Write {
        path: PathBuf,
        value: String,
        source: std::io::Error,
    },
    #[error("{path}: {problem}")]
    Parse { path: PathBuf, problem: String },
    #[error("IIO device {device} ({dir}) has no scan element {channel:?} (it has: {})", available.join(", "))]
    NoElement {
        device: String,
        dir: PathBuf,
        channel: String,
        available: Vec<String>,
    },
    #[error("IIO device {device} ({dir}): {problem}")]
    Layout {
        device: String,
        dir: PathBuf,
        problem: String,
    },
    #[error("IIO device {device} ({dir}): its enabled scan elements cannot be laid out")]
    ElementLayout {
        device: String,
        dir: PathBuf,
        source: ScanLayoutError,
    },
    #[error("cannot open the IIO character device {path}")]
    OpenDevice {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot read the IIO character device {path}")]
    ReadDevice {
        path: PathBuf,
        source: std::io::Error,
    },
}

fn read_text(path: &Path) -> Result<String, IioError> {
    std::fs::read_to_string(path)
        .map(|s| s.trim().to_string())
        .map_err(|source| IioError::Read {
            path: path.to_path_buf(),
            source,
        })
}

fn read_opt(path: &Path) -> Result<Option<String>, IioError> {
    match std::fs::read_to_string(path) {
        Ok(s) => Ok(Some(s.trim().to_string())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(IioError::Read {
            path: path.to_path_buf(),
            source,
        }),
    }
}

fn parse_num<T: std::str::FromStr>(path: &Path, text: &str) -> Result<T, IioError> {
    text.parse::<T>().map_err(|_| IioError::Parse {
        path: path.to_path_buf(),
        problem: format!("{text:?} is not a number"),
    })
}

fn write_text(path: &Path, value: &str) -> Result<(), IioError> {
    std::fs::write(path, value).map_err(|source| IioError::Write {
        path: path.to_path_buf(),
        value: value.to_string(),
        source,
    })
}

/// A scan element as sysfs describes it (enabled or not).
#[derive(Debug, Clone, PartialEq)]
pub struct ElementInfo {
    pub name: String,
    pub enabled: bool,
    pub index: u32,
    pub ty: ScanType,
}

/// One device's sysfs directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IioDeviceDir {
    /// `…/iio:deviceN`.
    pub path: PathBuf,
    /// `iio:deviceN` (also the character device's name).
    pub dev_name: String,
    /// The `name` attribute (the driver's name for the part).
    pub name: String,
}

impl IioDeviceDir {
    /// Finds a device by its `name` attribute or its `iio:deviceN` directory.
    pub fn find(root: &Path, wanted: &str) -> Result<IioDeviceDir, IioError> {
        let entries = std::fs::read_dir(root).map_err(|source| IioError::Read {
            path: root.to_path_buf(),
            source,
        })?;
        let mut found = Vec::new();
        let mut dirs: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("iio:device"))
            })
            .collect();
        dirs.sort();
        for path in dirs {
            let dev_name = path
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or_default()
                .to_string();
            let name = read_opt(&path.join("name"))?.unwrap_or_default();
            if dev_name == wanted || name == wanted {
                return Ok(IioDeviceDir {
                    path,
                    dev_name,
                    name,
                });
            }
            found.push(format!("{dev_name} ({name})"));
        }
        Err(IioError::NoDevice {
            root: root.to_path_buf(),
            wanted: wanted.to_string(),
            found,
        })
    }

    /// The directory holding the scan elements: `buffer0/` on current
    /// kernels, `scan_elements/` on older ones (still there as a legacy
    /// alias).
    pub fn scan_dir(&self) -> PathBuf {
        let legacy = self.path.join("scan_elements");
        if legacy.is_dir() {
            legacy
        } else {
            self.path.join("buffer0")
        }
    }

    /// The buffer's attribute directory (`buffer/` or `buffer0/`).
    pub fn buffer_dir(&self) -> PathBuf {
        let legacy = self.path.join("buffer");
        if legacy.is_dir() {
            legacy
        } else {
            self.path.join("buffer0")
        }
    }

    /// Every scan element of the device, in index order.
    pub fn elements(&self) -> Result<Vec<ElementInfo>, IioError> {
        let dir = self.scan_dir();
        let entries = std::fs::read_dir(&dir).map_err(|source| IioError::Read {
            path: dir.clone(),
            source,
        })?;
        let mut names: Vec<String> = entries
            .filter_map(|e| e.ok())
            .filter_map(|e| e.file_name().to_str().map(str::to_string))
            .filter_map(|n| {
                n.strip_prefix("in_")
                    .and_then(|n| n.strip_suffix("_en"))
                    .map(str::to_string)
            })
            .collect();
        names.sort();
        let mut out = Vec::new();
        for name in names {
            let en_path = dir.join(format!("in_{name}_en"));
            let en: u32 = parse_num(&en_path, &read_text(&en_path)?)?;
            let idx_path = dir.join(format!("in_{name}_index"));
            let index: u32 = parse_num(&idx_path, &read_text(&idx_path)?)?;
            let ty_path = dir.join(format!("in_{name}_type"));
            let ty = read_text(&ty_path)?
                .parse::<ScanType>()
                .map_err(|e| IioError::Parse {
                    path: ty_path.clone(),
                    problem: e.to_string(),
                })?;
            out.push(ElementInfo {
                name,
                enabled: en != 0,
                index,
                ty,
            });
        }
        out.sort_by_key(|e| e.index);
        Ok(out)
    }

    /// `in_<name>_<attr>`, else the attribute shared by the channel's type
    /// (`in_voltage_scale` for `voltage3`, `in_voltage-voltage_scale` for
    /// `voltage0-voltage1`).
    fn channel_attr(&self, name: &str, attr: &str) -> Result<Option<f64>, IioError> {
        let shared: String = name.chars().filter(|c| !c.is_ascii_digit()).collect();
        for n in [name, shared.as_str()] {
            let path = self.path.join(format!("in_{n}_{attr}"));
            if let Some(text) = read_opt(&path)? {
                return parse_num(&path, &text).map(Some);
            }
        }
        Ok(None)
    }

    /// The layout of the enabled elements with their scales and offsets.
    pub fn layout(&self) -> Result<ScanLayout, IioError> {
        let mut elements = Vec::new();
        for e in self.elements()?.into_iter().filter(|e| e.enabled) {
            let (scale, offset) = if e.name == "timestamp" {
                (1.0, 0.0)
            } else {
                (
                    self.channel_attr(&e.name, "scale")?.unwrap_or(1.0),
                    self.channel_attr(&e.name, "offset")?.unwrap_or(0.0),
                )
            };
            elements.push(ScanElement {
                name: e.name,
                index: e.index,
                ty: e.ty,
                offset_bytes: 0,
                scale,
                offset,
            });
        }
        ScanLayout::new(elements).map_err(|source| IioError::ElementLayout {
            device: self.name.clone(),
            dir: self.scan_dir(),
            source,
        })
    }

    /// The clock of the timestamp channel (`realtime` unless the device
    /// says otherwise).
    pub fn timestamp_clock(&self) -> Result<String, IioError> {
        Ok(read_opt(&self.path.join("current_timestamp_clock"))?
            .unwrap_or_else(|| "realtime".into()))
    }

    /// The device's sampling frequency attribute, if it has one.
    pub fn sampling_frequency_path(&self) -> Option<PathBuf> {
        ["sampling_frequency", "in_voltage_sampling_frequency"]
            .into_iter()
            .map(|n| self.path.join(n))
            .find(|p| p.exists())
    }

    /// Sets the device up for buffered capture of `wanted` (plus the
    /// timestamp, when the device has one): the buffer is disabled, exactly
    /// these elements enabled, the rate and buffer length written and read
    /// back, and the buffer enabled.
    pub fn configure(
        &self,
        wanted: &[&str],
        sample_rate_hz: f64,
        buffer_scans: u32,
    ) -> Result<(), IioError> {
        let enable = self.buffer_dir().join("enable");
        write_text(&enable, "0")?;
        let elements = self.elements()?;
        for w in wanted {
            if !elements.iter().any(|e| e.name == *w) {
                return Err(IioError::NoElement {
                    device: self.name.clone(),
                    dir: self.scan_dir(),
                    channel: (*w).to_string(),
                    available: elements.iter().map(|e| e.name.clone()).collect(),
                });
            }
        }
        let dir = self.scan_dir();
        for e in &elements {
            let on = e.name == "timestamp" || wanted.contains(&e.name.as_str());
            let path = dir.join(format!("in_{}_en", e.name));
            write_text(&path, if on { "1" } else { "0" })?;
            let back: u32 = parse_num(&path, &read_text(&path)?)?;
            if (back != 0) != on {
                return Err(IioError::Parse {
                    path,
                    problem: format!("wrote {}, the device kept {back}", u8::from(on)),
                });
            }
        }
        if let Some(path) = self.sampling_frequency_path() {
            write_text(&path, &format_rate(sample_rate_hz))?;
            let back: f64 = parse_num(&path, &read_text(&path)?)?;
            if (back - sample_rate_hz).abs() > sample_rate_hz * 1e-3 {
                return Err(IioError::Parse {
                    path,
                    problem: format!(
                        "the device runs at {back} Hz, not the configured {sample_rate_hz} Hz"
                    ),
                });
            }
        }
        write_text(&self.buffer_dir().join("length"), &buffer_scans.to_string())?;
        write_text(&enable, "1")
    }

    /// Stops the capture (best effort, at shutdown).
    pub fn disable(&self) {
        let _ = std::fs::write(self.buffer_dir().join("enable"), "0");
    }

    /// The configured rate as the device reports it, if it can.
    pub fn sampling_frequency(&self) -> Result<Option<f64>, IioError> {
        match self.sampling_frequency_path() {
            Some(p) => {
                let t = read_text(&p)?;
                parse_num(&p, &t).map(Some)
            }
            None => Ok(None),
        }
    }
}

fn format_rate(hz: f64) -> String {
    if hz.fract() == 0.0 {
        format!("{}", hz as u64)
    } else {
        format!("{hz}")
    }
}
