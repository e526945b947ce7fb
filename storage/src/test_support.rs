//! What the database's unit tests share: a site in a scratch directory and
//! a plain axle result.

use std::path::{Path, PathBuf};

use wayside_types::REFERENCE_SITE_TOML;
use wayside_types::config::SiteConfig;
use wayside_types::payload::{ResultKind, ResultMessage};

/// The reference site with its data directory in `dir`.
pub(crate) fn site_in(dir: &Path) -> SiteConfig {
    let mut s = SiteConfig::from_toml_str(REFERENCE_SITE_TOML, Path::new(".")).expect("site");
    s.override_data_dir(dir.to_path_buf());
    s
}

/// A fresh directory under the system's temporary directory.
pub(crate) fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("wayside-db-{tag}-{}", uuid::Uuid::new_v4()));
    std::fs::create_dir_all(&d).expect("tmp");
    d
}

/// An axle of `pass` with loads `load` (rail A) and `load + 1` (rail B).
pub(crate) fn axle(pass: [u8; 16], index: u32, load: f32) -> ResultMessage {
    let mut r = ResultMessage::new(ResultKind::Axle, pass);
    r.axle_index = index;
    r.t_ns = 1_000 + index as i64;
    r.direction = 1;
    r.speed_mps = 20.0;
    r.wheels[0].vertical_kn = load;
    r.wheels[1].vertical_kn = load + 1.0;
    r
}
