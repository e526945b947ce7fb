//! Helpers for tests that run the daemon's cores on variants of the
//! reference site.

use std::path::Path;

use wayside_acquisition::LoadedSite;

/// The reference site's configuration without its approach axle counters:
/// a site that knows a train's end only from its beacon's consist, its
/// roster or the quiet rule.
pub fn reference_toml_without_counters() -> String {
    let mut out = String::new();
    let mut block = String::new();
    let flush = |block: &mut String, out: &mut String| {
        if !block.contains("kind = \"axle_counter\"") {
            out.push_str(block);
        }
        block.clear();
    };
    for line in wayside_types::REFERENCE_SITE_TOML.lines() {
        if line.starts_with('[') {
            flush(&mut block, &mut out);
        }
        block.push_str(line);
        block.push('\n');
    }
    flush(&mut block, &mut out);
    out
}

/// The reference site without its approach axle counters
/// ([`reference_toml_without_counters`]).
pub fn reference_without_counters() -> LoadedSite {
    let site = wayside_types::config::SiteConfig::from_toml_str(
        &reference_toml_without_counters(),
        Path::new("."),
    )
    .expect("reference site without counters");
    assert!(
        site.channels_of(wayside_types::config::ChannelKind::AxleCounter)
            .next()
            .is_none()
    );
    let wire = wayside_acquisition::WireFormat::build(wayside_types::REFERENCE_DBC, &site)
        .expect("wire format");
    LoadedSite {
        site,
        wire,
        config_path: None,
    }
}
