//! Where a depot's store is: `sqlite:PATH` or a path, or `postgres://`.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// Where the depot keeps what it receives: a SQLite file (the embedded
/// default, `sqlite:PATH` or a plain path) or a PostgreSQL database
/// (`postgres://user:password@host:port/dbname`).
#[derive(Clone, PartialEq, Eq)]
pub enum StoreUrl {
    Sqlite(PathBuf),
    Postgres(String),
}

/// A `--store` that names neither store.
#[derive(Debug, thiserror::Error)]
#[error("{0:?} is not a store: give sqlite:PATH, a file path, or postgres://user@host:port/dbname")]
pub struct StoreUrlError(String);

impl FromStr for StoreUrl {
    type Err = StoreUrlError;
    fn from_str(s: &str) -> Result<StoreUrl, StoreUrlError> {
        if s.starts_with("postgres://") || s.starts_with("postgresql://") {
            Ok(StoreUrl::Postgres(s.to_string()))
        } else if let Some(path) = s.strip_prefix("sqlite:") {
            if path.is_empty() {
                return Err(StoreUrlError(s.into()));
            }
            Ok(StoreUrl::Sqlite(PathBuf::from(path)))
        } else if s.is_empty() || s.contains("://") {
            Err(StoreUrlError(s.into()))
        } else {
            Ok(StoreUrl::Sqlite(PathBuf::from(s)))
        }
    }
}

/// The address without its password, for logs and errors.
impl fmt::Display for StoreUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StoreUrl::Sqlite(p) => write!(f, "sqlite:{}", p.display()),
            StoreUrl::Postgres(u) => {
                // The query may carry a password too (`?password=`).
                let u = u.split('?').next().unwrap_or_default();
                let (scheme, rest) = u.split_once("://").unwrap_or(("postgres", u));
                match rest.split_once('@') {
                    Some((user, host)) => {
                        let user = user.split(':').next().unwrap_or_default();
                        write!(f, "{scheme}://{user}@{host}")
                    }
                    None => write!(f, "{scheme}://{rest}"),
                }
            }
        }
    }
}

impl fmt::Debug for StoreUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "StoreUrl({self})")
    }
}

impl From<&Path> for StoreUrl {
    fn from(p: &Path) -> StoreUrl {
        StoreUrl::Sqlite(p.to_path_buf())
    }
}
impl From<PathBuf> for StoreUrl {
    fn from(p: PathBuf) -> StoreUrl {
        StoreUrl::Sqlite(p)
    }
}
impl From<&PathBuf> for StoreUrl {
    fn from(p: &PathBuf) -> StoreUrl {
        StoreUrl::Sqlite(p.clone())
    }
}
impl From<&StoreUrl> for StoreUrl {
    fn from(u: &StoreUrl) -> StoreUrl {
        u.clone()
    }
}
