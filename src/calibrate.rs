//! `wayside calibrate`: fits the vertical/lateral cross-talk of each rail's
//! bridges from a recorded calibration run.
//!
//! A calibration vehicle whose instrumented wheelsets measure their own
//! vertical and lateral wheel loads runs over the site slowly; its log goes
//! through the same cores as every train (with the cross-talk correction
//! switched off), and for every wheel the bridges' readings (P_m, Q_m) are
//! paired with the wheelset's reference (P, Q). Per rail, least squares fits
//!
//! ```text
//! [P_m]   [c11 c12] [P]   [d1]
//! [Q_m] = [c21 c22] [Q] + [d2]
//! ```
//!
//! (two independent regressions on the columns P, Q, 1). The cross-talk
//! fractions the analysers undo are a = c12 / c11 (what a vertical bridge
//! reads of the lateral force) and b = c21 / c22; c11 and c22 are the
//! bridges' gain against the reference. The condition number of the design
//! matrix (columns scaled to unit length) says whether the loads varied
//! enough, independently, for the fit to mean anything.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{DMatrix, DVector};
use wayside_acquisition::LoadedSite;
use wayside_types::payload::{ResultKind, wheel_flags};
use wayside_types::units::Rail;

use crate::cores::run_log;

/// A reference file's line that is not `run,axle,rail,vertical_kn,lateral_kn`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ReferenceError {
    #[error("line {line}: {what}: {text:?}")]
    Line {
        line: usize,
        what: String,
        text: String,
    },
    #[error("no reference loads")]
    Empty,
}

/// Why a calibration could not be made or written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CalibrationError {
    #[error("cannot read {0}")]
    Read(PathBuf, #[source] std::io::Error),
    #[error("in {0}")]
    Reference(PathBuf, #[source] ReferenceError),
    /// The log and the reference do not give a fit (what is missing, or
    /// why the loads cannot be separated).
    #[error("{0}")]
    Fit(String),
    #[error("{0} is not valid TOML")]
    Toml(PathBuf, #[source] toml_edit::TomlError),
    #[error("{0}: crosstalk is not a table")]
    NotATable(PathBuf),
    #[error("the updated configuration would be invalid")]
    WouldBeInvalid(#[source] Box<wayside_types::ConfigError>),
    #[error("cannot write {0}")]
    Write(PathBuf, #[source] std::io::Error),
}

/// Fewest wheels per rail a fit accepts.
pub const MIN_WHEELS: usize = 6;
/// Largest condition number accepted: beyond it, the vertical and lateral
/// loads of the run were (nearly) proportional or constant.
pub const MAX_CONDITION: f64 = 100.0;

/// One wheel's reference loads from the calibration vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceLoad {
    /// Pass of the calibration vehicle (1 = the first in the log).
    pub run: u32,
    /// Axle from the front of the vehicle in its direction of travel.
    pub axle: u32,
    pub rail: Rail,
    pub vertical_kn: f64,
    pub lateral_kn: f64,
}

/// Reads a reference-load CSV (`run,axle,rail,vertical_kn,lateral_kn`; `#`
/// comments and the header line are skipped).
pub fn read_reference(path: &Path) -> Result<Vec<ReferenceLoad>, CalibrationError> {
    let text = std::fs::read_to_string(path).map_err(|e| CalibrationError::Read(path.into(), e))?;
    parse_reference(&text).map_err(|e| CalibrationError::Reference(path.into(), e))
}

pub fn parse_reference(text: &str) -> Result<Vec<ReferenceLoad>, ReferenceError> {
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with("run,") {
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let bad = |what: &str| ReferenceError::Line {
            line: k + 1,
            what: what.to_string(),
            text: line.to_string(),
        };
        if f.len() != 5 {
            return Err(bad("expected run,axle,rail,vertical_kn,lateral_kn"));
        }
        let run = f[0].parse().map_err(|_| bad("run is not a whole number"))?;
        let axle = f[1]
            .parse()
            .map_err(|_| bad("axle is not a whole number"))?;
        let rail = match f[2] {
            "A" => Rail::A,
            "B" => Rail::B,
            _ => return Err(bad("rail must be A or B")),
        };
        let num = |s: &str, what: &str| -> Result<f64, ReferenceError> {
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(&format!("{what} is not a number")))
        };
        out.push(ReferenceLoad {
            run,
            axle,
            rail,
            vertical_kn: num(f[3], "vertical_kn")?,
            lateral_kn: num(f[4], "lateral_kn")?,
        });
    }
    if out.is_empty() {
        return Err(ReferenceError::Empty);
    }
    Ok(out)
}

/// The fit of one rail.
#[derive(Debug, Clone, PartialEq)]
pub struct RailFit {
    pub rail: Rail,
    pub wheels: usize,
    /// `[[c11, c12], [c21, c22]]`.
    pub matrix: [[f64; 2]; 2],
    /// `[d1, d2]`, kN.
    pub offset_kn: [f64; 2],
    /// Residuals of the vertical and lateral regressions, kN.
    pub residual_rms_kn: [f64; 2],
    pub residual_max_kn: [f64; 2],
    pub condition_number: f64,
    pub vertical_from_lateral: f64,
    pub lateral_from_vertical: f64,
}

/// A wheel's uncorrected vertical and lateral reading, kN, and its flags.
type WheelReading = (f64, f64, u16);

/// The measured and reference loads of one wheel.
#[derive(Debug, Clone, Copy)]
struct Pair {
    rail: Rail,
    measured: [f64; 2],
    reference: [f64; 2],
}

/// Runs the calibration log through the cores and fits each rail.
pub fn calibrate(
    site: &LoadedSite,
    log_text: &str,
    reference: &[ReferenceLoad],
) -> Result<Vec<RailFit>, CalibrationError> {
    let mut raw = site.clone();
    raw.site.crosstalk = Default::default();
    let run = run_log(&raw, log_text);
    // The passes in time order, each with its last (zero-corrected) axles.
    let mut passes: Vec<[u8; 16]> = Vec::new();
    let mut axles: BTreeMap<([u8; 16], u32), [WheelReading; 2]> = BTreeMap::new();
    for r in &run.results {
        match r.result_kind() {
            Some(ResultKind::Pass) => passes.push(r.pass_id),
            Some(ResultKind::Axle) => {
                let w = |k: usize| {
                    (
                        r.wheels[k].vertical_kn as f64,
                        r.wheels[k].lateral_kn as f64,
                        r.wheels[k].flags,
                    )
                };
                axles.insert((r.pass_id, r.axle_index), [w(0), w(1)]);
            }
            _ => {}
        }
    }
    let runs: std::collections::BTreeSet<u32> = reference.iter().map(|r| r.run).collect();
    if passes.len() < runs.len() {
        return Err(CalibrationError::Fit(format!(
            "the log holds {} pass(es), the reference names {} run(s)",
            passes.len(),
            runs.len()
        )));
    }
    let mut pairs = Vec::new();
    for r in reference {
        let Some(pass) = passes.get(r.run as usize - 1).filter(|_| r.run >= 1) else {
            return Err(CalibrationError::Fit(format!(
                "reference run {} has no pass in the log",
                r.run
            )));
        };
        let Some(a) = axles.get(&(*pass, r.axle)) else {
            return Err(CalibrationError::Fit(format!(
                "reference run {} axle {}: the pass has no such axle",
                r.run, r.axle
            )));
        };
        let (p_m, q_m, flags) = a[r.rail.index()];
        if flags & wheel_flags::NO_DATA != 0 || !p_m.is_finite() || !q_m.is_finite() {
            return Err(CalibrationError::Fit(format!(
                "run {} axle {} rail {}: the bridges gave no reading (no data on a vertical or lateral bridge)",
                r.run,
                r.axle,
                r.rail.as_str()
            )));
        }
        pairs.push(Pair {
            rail: r.rail,
            measured: [p_m, q_m],
            reference: [r.vertical_kn, r.lateral_kn],
        });
    }
    let mut fits = Vec::new();
    for rail in [Rail::A, Rail::B] {
        let mine: Vec<&Pair> = pairs.iter().filter(|p| p.rail == rail).collect();
        if mine.is_empty() {
            continue;
        }
        fits.push(fit_rail(rail, &mine)?);
    }
    if fits.is_empty() {
        return Err(CalibrationError::Fit(
            "no wheel of the reference could be paired with a measurement".into(),
        ));
    }
    Ok(fits)
}

fn fit_rail(rail: Rail, pairs: &[&Pair]) -> Result<RailFit, CalibrationError> {
    let n = pairs.len();
    if n < MIN_WHEELS {
        return Err(CalibrationError::Fit(format!(
            "rail {}: {n} wheels, at least {MIN_WHEELS} are needed",
            rail.as_str()
        )));
    }
    let x = DMatrix::from_fn(n, 3, |i, j| match j {
        0 => pairs[i].reference[0],
        1 => pairs[i].reference[1],
        _ => 1.0,
    });
    // Conditioning with the columns scaled to unit length (units aside).
    let mut scaled = x.clone();
    for j in 0..3 {
        let norm = scaled.column(j).norm();
        if norm > 0.0 {
            scaled.column_mut(j).unscale_mut(norm);
        }
    }
    let sv = scaled.svd(false, false).singular_values;
    let (smax, smin) = (sv.max(), sv.min());
    let condition_number = if smin > 0.0 {
        smax / smin
    } else {
        f64::INFINITY
    };
    if condition_number > MAX_CONDITION {
        return Err(CalibrationError::Fit(format!(
            "rail {}: the calibration loads do not vary enough, independently (condition number {condition_number:.3e}, at most {MAX_CONDITION}): run the calibration vehicle with varied vertical and lateral wheel loads",
            rail.as_str()
        )));
    }
    let svd = x.clone().svd(true, true);
    let mut coef = [[0.0; 3]; 2];
    let mut rms = [0.0; 2];
    let mut max = [0.0; 2];
    for (k, c) in coef.iter_mut().enumerate() {
        let y = DVector::from_fn(n, |i, _| pairs[i].measured[k]);
        let beta = svd.solve(&y, 1e-12).map_err(|e| {
            CalibrationError::Fit(format!("rail {}: least squares failed: {e}", rail.as_str()))
        })?;
        let resid = &y - &x * &beta;
        rms[k] = (resid.norm_squared() / n as f64).sqrt();
        max[k] = resid.amax();
        *c = [beta[0], beta[1], beta[2]];
    }
    let matrix = [[coef[0][0], coef[0][1]], [coef[1][0], coef[1][1]]];
    if matrix[0][0].abs() < 1e-6 || matrix[1][1].abs() < 1e-6 {
        return Err(CalibrationError::Fit(format!(
            "rail {}: a bridge does not respond to its own load (gain {:.4} / {:.4})",
            rail.as_str(),
            matrix[0][0],
            matrix[1][1]
        )));
    }
    Ok(RailFit {
        rail,
        wheels: n,
        matrix,
        offset_kn: [coef[0][2], coef[1][2]],
        residual_rms_kn: rms,
        residual_max_kn: max,
        condition_number,
        vertical_from_lateral: matrix[0][1] / matrix[0][0],
        lateral_from_vertical: matrix[1][0] / matrix[1][1],
    })
}

/// What `wayside calibrate` prints.
pub fn report(fits: &[RailFit]) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    for f in fits {
        let _ = writeln!(
            s,
            "rail {}: {} wheels, condition number {:.2}\n  [P_m]   [{:+.4} {:+.4}] [P]   [{:+.3}]\n  [Q_m] = [{:+.4} {:+.4}] [Q] + [{:+.3}]  kN\n  residuals: vertical rms {:.3} kN (max {:.3}), lateral rms {:.3} kN (max {:.3})\n  cross-talk: vertical_from_lateral = {:.4}, lateral_from_vertical = {:.4}; bridge gain against the reference: vertical {:.4}, lateral {:.4}",
            f.rail.as_str(),
            f.wheels,
            f.condition_number,
            f.matrix[0][0],
            f.matrix[0][1],
            f.offset_kn[0],
            f.matrix[1][0],
            f.matrix[1][1],
            f.offset_kn[1],
            f.residual_rms_kn[0],
            f.residual_max_kn[0],
            f.residual_rms_kn[1],
            f.residual_max_kn[1],
            f.vertical_from_lateral,
            f.lateral_from_vertical,
            f.matrix[0][0],
            f.matrix[1][1],
        );
    }
    s
}

/// Writes the fitted cross-talk into the site configuration file as
/// `[crosstalk.rail_a]` / `[crosstalk.rail_b]`, keeping the rest of the
/// file (comments included) as it was.
pub fn write_crosstalk(
    config: &Path,
    fits: &[RailFit],
    note: &str,
) -> Result<(), CalibrationError> {
    let text =
        std::fs::read_to_string(config).map_err(|e| CalibrationError::Read(config.into(), e))?;
    let mut doc: toml_edit::DocumentMut = text
        .parse()
        .map_err(|e| CalibrationError::Toml(config.into(), e))?;
    if !doc.contains_key("crosstalk") {
        doc["crosstalk"] = toml_edit::table();
    }
    let Some(table) = doc["crosstalk"].as_table_mut() else {
        return Err(CalibrationError::NotATable(config.into()));
    };
    for f in fits {
        let key = match f.rail {
            Rail::A => "rail_a",
            Rail::B => "rail_b",
        };
        let mut t = toml_edit::Table::new();
        t["vertical_from_lateral"] = toml_edit::value(round4(f.vertical_from_lateral));
        t["lateral_from_vertical"] = toml_edit::value(round4(f.lateral_from_vertical));
        t.decor_mut().set_prefix(format!(
            "\n# Fitted by wayside calibrate ({note}): {} wheels, condition number {:.2},\n# residuals {:.3} / {:.3} kN rms (vertical / lateral).\n",
            f.wheels, f.condition_number, f.residual_rms_kn[0], f.residual_rms_kn[1]
        ));
        table.insert(key, toml_edit::Item::Table(t));
    }
    let out = doc.to_string();
    // Never leave a configuration the daemon would refuse.
    wayside_types::SiteConfig::from_toml_str(&out, config.parent().unwrap_or(Path::new(".")))
        .map_err(|e| CalibrationError::WouldBeInvalid(Box::new(e)))?;
    let tmp = config.with_extension("toml.calibrate-tmp");
    std::fs::write(&tmp, &out).map_err(|e| CalibrationError::Write(tmp.clone(), e))?;
    std::fs::rename(&tmp, config).map_err(|e| CalibrationError::Write(config.into(), e))?;
    Ok(())
}

fn round4(v: f64) -> f64 {
    (v * 1e4).round() / 1e4
}
