//! `wayside calibrate` on the simulator's calibration run: the fitted
//! cross-talk against the installation's truth, the written configuration,
//! and refusals of unusable calibrations.

use wayside::calibrate::{calibrate, parse_reference, write_crosstalk};
use wayside_acquisition::LoadedSite;
use wayside_sim_rig::{LogSink, Scenario, SiteModel, generate_into};
use wayside_types::SiteConfig;

use crate::common::repo;

fn calibration_run() -> (LoadedSite, String, String, Scenario) {
    let site = LoadedSite::reference().expect("site");
    let model = SiteModel::build(&site.site).expect("model");
    let scenario = Scenario::from_file(&repo().join("scenarios/calibration/calibration-run.toml"))
        .expect("scenario");
    let mut sink = LogSink { out: Vec::new() };
    let truth = generate_into(
        &site.site,
        &site.wire,
        &model,
        &scenario,
        "calibration-run",
        &mut sink,
    )
    .expect("generate");
    let log = String::from_utf8(sink.out).expect("utf8");
    (site, log, truth.reference_loads_csv(), scenario)
}

#[test]
fn calibration_recovers_the_installations_crosstalk_and_writes_it() {
    let (site, log, csv, scenario) = calibration_run();
    let refs = parse_reference(&csv).expect("reference");
    assert_eq!(refs.len(), 32, "16 axles, two wheels each");
    let fits = calibrate(&site, &log, &refs).expect("fit");
    assert_eq!(fits.len(), 2);
    let (a, b) = (
        scenario.sensors.crosstalk_l_to_v,
        scenario.sensors.crosstalk_v_to_l,
    );
    for f in &fits {
        // Within 0.003 of the truth (about 10 % of the cross-talk itself).
        assert!(
            (f.vertical_from_lateral - a).abs() < 0.003
                && (f.lateral_from_vertical - b).abs() < 0.003,
            "{f:?}"
        );
        assert!(f.condition_number < 20.0, "{f:?}");
        assert!(
            f.residual_rms_kn.iter().all(|r| *r < 0.2),
            "residuals {f:?}"
        );
        assert!((f.matrix[0][0] - 1.0).abs() < 0.01 && (f.matrix[1][1] - 1.0).abs() < 0.01);
    }
    // Written into a copy of the site configuration: the comments stay, the
    // daemon reads the per-rail values.
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = dir.path().join("site.toml");
    std::fs::copy(repo().join("config/site.toml"), &cfg).expect("copy");
    std::fs::copy(
        repo().join("config/wayside.dbc"),
        dir.path().join("wayside.dbc"),
    )
    .expect("copy dbc");
    write_crosstalk(&cfg, &fits, "test").expect("write");
    let text = std::fs::read_to_string(&cfg).expect("read");
    assert!(text.contains("# Wayside reference site configuration"));
    assert!(text.contains("Fitted by wayside calibrate (test)"));
    let back = SiteConfig::from_toml_str(&text, dir.path()).expect("valid");
    for f in &fits {
        let (va, vb) = back.crosstalk.for_rail(f.rail);
        assert!((va - f.vertical_from_lateral).abs() < 1e-4);
        assert!((vb - f.lateral_from_vertical).abs() < 1e-4);
    }
    // The site-wide values are left as they were.
    assert_eq!(back.crosstalk.vertical_from_lateral, 0.02);
}

#[test]
fn unusable_calibrations_are_refused_with_the_reason() {
    let (site, log, csv, _) = calibration_run();
    // Lateral loads never varied: the cross-talk cannot be told from the gain.
    let flat: String = csv
        .lines()
        .map(|l| {
            if l.starts_with('#') || l.starts_with("run,") {
                l.to_string()
            } else {
                let mut f: Vec<&str> = l.split(',').collect();
                f[4] = "0.0";
                f.join(",")
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let refs = parse_reference(&flat).expect("parses");
    let err = calibrate(&site, &log, &refs)
        .expect_err("refused")
        .to_string();
    assert!(err.contains("condition number"), "{err}");
    // A malformed line is named.
    let bad = csv.replacen("1,1,A,", "1,x,A,", 1);
    let err = parse_reference(&bad).expect_err("refused").to_string();
    assert!(err.contains("line 3") && err.contains("axle"), "{err}");
    // A reference axle the log does not have.
    let extra = format!("{csv}1,17,A,50.0,1.0\n");
    let err = calibrate(&site, &log, &parse_reference(&extra).expect("parses"))
        .expect_err("refused")
        .to_string();
    assert!(err.contains("axle 17"), "{err}");
}
