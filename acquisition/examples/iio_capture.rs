//! Records the IIO captures of the signals a CAN log carries.
//!
//! ```text
//! cargo run -p wayside-acquisition --example iio_capture -- \
//!     CAN_SITE IIO_SITE LOG OUT_DIR
//! ```
//!
//! The IIO site's recorded sysfs trees are copied to a scratch directory,
//! set up for capture there (its configured channels and the timestamp
//! enabled), and the scans of the log's frames are written to
//! `OUT_DIR/iio:deviceN` in the layout the kernel would use.

use std::path::{Path, PathBuf};

use wayside_acquisition::testing::{captures_from_log, copy_tree};
use wayside_acquisition::{IioDeviceDir, LoadedSite};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let [can_site, iio_site, log, out] = args.as_slice() else {
        return Err("usage: iio_capture CAN_SITE IIO_SITE LOG OUT_DIR".into());
    };
    let can = LoadedSite::from_file(can_site)?;
    let iio = LoadedSite::from_file(iio_site)?;
    let scratch = std::env::temp_dir().join(format!("iio-capture-{}", std::process::id()));
    copy_tree(&iio.site.iio.sysfs_root, &scratch)?;
    let mut layouts = Vec::new();
    let mut names = Vec::new();
    for g in &iio.wire.iio_groups {
        let dev = &iio.site.iio_devices[g.device];
        let dir = IioDeviceDir::find(&scratch, &dev.device)?;
        let wanted: Vec<&str> = g.columns.iter().map(|c| c.element.as_str()).collect();
        dir.configure(&wanted, dev.sample_rate_hz, dev.buffer_scans)?;
        layouts.push(dir.layout()?);
        names.push(dir.dev_name.clone());
    }
    let captures = captures_from_log(&can, &iio, &layouts, log)?;
    std::fs::create_dir_all(out)?;
    for ((name, bytes), layout) in names.iter().zip(&captures).zip(&layouts) {
        let path = Path::new(out).join(name);
        std::fs::write(&path, bytes)?;
        println!(
            "{}: {} scans of {} bytes",
            path.display(),
            bytes.len() / layout.scan_bytes,
            layout.scan_bytes
        );
    }
    std::fs::remove_dir_all(&scratch)?;
    Ok(())
}
