//! Threshold profiles: the limits a wheel is judged by, per owner, fleet
//! or vehicle class, from a TOML file loaded into the store
//! (`wayside-depot limits load FILE`).
//!
//! ```toml
//! [default]                    # changes to the built-in limits
//! clean_passes_to_close = 3
//!
//! [[profile]]
//! name = "wagons of TTGX"
//! owner = "TTGX"               # match on owner, class or number_prefix
//! impact_peak_kn = [250.0, 356.0, 400.0]
//! box_above_ambient_k = { maintenance = 90.0, stop = 105.0 }
//! ```
//!
//! A list of limits is by level from advisory (`nan` for a level with
//! none), or a table by level name.
//!
//! A vehicle takes the first profile whose `number_prefix` its number
//! starts with, else the first of its owner, else of its class, else the
//! default. Each profile changes only the limits it names; the rest are
//! the default's.

use std::path::{Path, PathBuf};

use super::Limits;

/// One profile, its match and its limits (the default's where it names
/// none).
#[derive(Debug, Clone, PartialEq)]
pub struct Profile {
    pub name: String,
    pub number_prefix: Option<String>,
    pub owner: Option<String>,
    pub class: Option<String>,
    pub limits: Limits,
}

/// The limits of every vehicle.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Profiles {
    pub default: Limits,
    pub profiles: Vec<Profile>,
}

/// A limits file that cannot be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ProfilesError {
    #[error("limits file {path}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("limits file {path}: not TOML")]
    Toml {
        path: PathBuf,
        #[source]
        source: Box<toml::de::Error>,
    },
    #[error("limits file {path}: {table}")]
    Limits {
        path: PathBuf,
        table: String,
        #[source]
        source: Box<toml::de::Error>,
    },
    #[error("limits file {path}: {what}")]
    Shape { path: PathBuf, what: String },
}

const MATCH_KEYS: [&str; 4] = ["name", "number_prefix", "owner", "class"];

impl Profiles {
    /// Reads a limits file.
    pub fn load(path: &Path) -> Result<Profiles, ProfilesError> {
        let text = std::fs::read_to_string(path).map_err(|source| ProfilesError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Profiles::parse(&text, path)
    }

    /// Reads the text of a limits file (`path` names it in errors).
    pub fn parse(text: &str, path: &Path) -> Result<Profiles, ProfilesError> {
        let shape = |what: String| ProfilesError::Shape {
            path: path.to_path_buf(),
            what,
        };
        let mut doc: toml::Table = text.parse().map_err(|source| ProfilesError::Toml {
            path: path.to_path_buf(),
            source: Box::new(source),
        })?;
        let default_table = match doc.remove("default") {
            Some(toml::Value::Table(t)) => t,
            Some(_) => return Err(shape("[default] is not a table".into())),
            None => toml::Table::new(),
        };
        let profile_tables = match doc.remove("profile") {
            Some(toml::Value::Array(a)) => a,
            Some(_) => {
                return Err(shape(
                    "profile is not an array of tables ([[profile]])".into(),
                ));
            }
            None => Vec::new(),
        };
        if let Some(k) = doc.keys().next() {
            return Err(shape(format!(
                "unknown key {k:?} (only [default] and [[profile]])"
            )));
        }
        let limits = |table: toml::Table, name: &str| {
            toml::Value::Table(table)
                .try_into::<Limits>()
                .map_err(|source| ProfilesError::Limits {
                    path: path.to_path_buf(),
                    table: name.to_string(),
                    source: Box::new(source),
                })
        };
        let default = limits(default_table.clone(), "[default]")?;
        let mut profiles = Vec::new();
        for (i, p) in profile_tables.into_iter().enumerate() {
            let toml::Value::Table(mut p) = p else {
                return Err(shape(format!("profile {} is not a table", i + 1)));
            };
            let text = |p: &mut toml::Table, k: &str| -> Result<Option<String>, ProfilesError> {
                match p.remove(k) {
                    None => Ok(None),
                    Some(toml::Value::String(s)) => Ok(Some(s)),
                    Some(_) => Err(shape(format!("profile {}: {k} is not text", i + 1))),
                }
            };
            let name = text(&mut p, MATCH_KEYS[0])?.unwrap_or_else(|| format!("profile {}", i + 1));
            let (number_prefix, owner, class) = (
                text(&mut p, "number_prefix")?,
                text(&mut p, "owner")?,
                text(&mut p, "class")?,
            );
            if number_prefix.is_none() && owner.is_none() && class.is_none() {
                return Err(shape(format!(
                    "{name}: matches no vehicle (give number_prefix, owner or class)"
                )));
            }
            // One level deep: a profile's `bearing_trend` changes only the
            // keys it names of the default's.
            let mut merged = default_table.clone();
            for (k, v) in p {
                match (merged.get_mut(&k), v) {
                    (Some(toml::Value::Table(base)), toml::Value::Table(t)) => base.extend(t),
                    (_, v) => {
                        merged.insert(k, v);
                    }
                }
            }
            profiles.push(Profile {
                limits: limits(merged, &name)?,
                name,
                number_prefix,
                owner,
                class,
            });
        }
        Ok(Profiles { default, profiles })
    }

    /// The limits of a vehicle (its number as stored, its owner and class
    /// if known).
    pub fn for_vehicle(&self, number: &str, owner: Option<&str>, class: Option<&str>) -> &Limits {
        let by = |f: &dyn Fn(&Profile) -> bool| self.profiles.iter().find(|p| f(p));
        by(&|p| {
            p.number_prefix
                .as_deref()
                .is_some_and(|n| number.starts_with(n))
        })
        .or_else(|| by(&|p| p.owner.is_some() && p.owner.as_deref() == owner))
        .or_else(|| by(&|p| p.class.is_some() && p.class.as_deref() == class))
        .map_or(&self.default, |p| &p.limits)
    }
}
