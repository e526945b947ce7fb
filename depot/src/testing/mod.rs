//! Helpers for the depot's tests: fixtures of the messages a site sends
//! and a way to store them without a broker. Not part of the interface.

use serde_json::Value;
use wayside_messages::{Validator, Waveform};

use crate::db::{Store, StoreUrl, Stored};

mod mosquitto;
mod pg;

pub use mosquitto::{ConsumerProcess, Mosquitto, publish};
pub use pg::PgServer;

/// Checks `message` as the consumer does and stores it into `db`
/// (created if missing); true if it was new. Panics on a message the
/// consumer would reject, naming why: a fixture that is not accepted is a
/// broken test.
pub fn store_message(db: impl Into<StoreUrl>, topic: &str, message: &Value) -> bool {
    Ingest::open(db).message(topic, message)
}

/// A store kept open for many messages, as one consumer holds it: for
/// tests that store thousands (the fleet) without a broker.
#[allow(missing_debug_implementations)]
pub struct Ingest {
    runtime: tokio::runtime::Runtime,
    store: Store,
    validator: Validator,
    prefix: String,
}

impl Ingest {
    /// Opens (and makes) the store at `db`.
    pub fn open(db: impl Into<StoreUrl>) -> Ingest {
        let url = db.into();
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("a runtime");
        let store = runtime
            .block_on(Store::open(&url, std::time::Duration::ZERO))
            .expect("open the depot's store");
        Ingest {
            runtime,
            store,
            validator: Validator::new().expect("schemas"),
            prefix: wayside_messages::DEFAULT_TOPIC_PREFIX.to_string(),
        }
    }

    /// Checks and stores a site's train report as the consumer does; true
    /// if it was new. Panics, naming why, on one the consumer would reject.
    pub fn train_report(&mut self, report: &wayside_messages::TrainReport) -> bool {
        let topic = wayside_messages::topic(
            &self.prefix,
            &report.site_id,
            wayside_messages::TopicKind::Pass,
        );
        self.store_text(&topic, serde_json::to_string(report).expect("json"))
    }

    /// Checks and stores any message on `topic` as the consumer does.
    pub fn message(&mut self, topic: &str, message: &Value) -> bool {
        self.store_text(topic, serde_json::to_string(message).expect("json"))
    }

    fn store_text(&mut self, topic: &str, text: String) -> bool {
        let checked = self
            .validator
            .check(topic, text.as_bytes(), crate::DEFAULT_MAX_MESSAGE_BYTES)
            .unwrap_or_else(|r| panic!("{topic}: rejected: {} {}", r.reason, r.detail));
        let stored = self
            .runtime
            .block_on(self.store.store(topic, &checked, &text))
            .unwrap_or_else(|e| panic!("{topic}: not stored: {e}"));
        stored == Stored::New
    }
}

/// Stores a waveform file into `db` as the consumer does; true if new.
pub fn store_waveform_file(db: impl Into<StoreUrl>, w: &Waveform) -> bool {
    let bytes = w.to_arrow_ipc().expect("arrow");
    let url = db.into();
    crate::sql::block_on(async {
        let mut store = Store::open(&url, std::time::Duration::ZERO)
            .await
            .expect("open the depot's store");
        store
            .store_waveform(w, &bytes)
            .await
            .expect("store the waveform")
            == Stored::New
    })
    .expect("a runtime")
}

/// A train report with every time moved to `start` (RFC 3339 UTC) plus
/// `axle_step_ms` per axle, under a new message ID `message_id`.
pub fn at_time(mut report: Value, message_id: &str, start: &str, axle_step_ms: u64) -> Value {
    let t0 = crate::time::parse_utc_ns(start).expect("a UTC time");
    report["message_id"] = Value::from(message_id);
    report["start_time"] = Value::from(start);
    let axles = report["axles"].as_array_mut().expect("axles");
    let n = axles.len() as i64;
    for (i, a) in axles.iter_mut().enumerate() {
        let t = t0 + (i as i64 + 1) * axle_step_ms as i64 * 1_000_000;
        a["time"] = Value::from(crate::time::format_utc_ms(t));
    }
    report["end_time"] = Value::from(crate::time::format_utc_ms(
        t0 + (n + 1) * axle_step_ms as i64 * 1_000_000,
    ));
    report
}

/// A train report of one two-axle wagon, as a site of `version` 1 or
/// 2 sends it (version 2 adds the vehicle's name and the wheel keys).
pub fn train_report(version: u8) -> Value {
    let methods: serde_json::Map<String, Value> = [
        "vertical_load",
        "speed",
        "vehicle_grouping",
        "lateral_force",
        "derailment_coefficient",
        "axlebox_temperature",
        "derailment_coefficient_short_event",
        "derailment_coefficient_sliding_mean",
        "unloading_ratio",
        "coverage",
        "flat_rail_acceleration",
    ]
    .into_iter()
    .map(|k| (k.to_string(), serde_json::json!("documented method")))
    .chain([(
        "derailment_coefficient_rule".to_string(),
        serde_json::json!("quasi_static"),
    )])
    .collect();
    let wheel = |rail: &str, side: &str| {
        serde_json::json!({
            "rail": rail, "side": side, "vertical_kn": 65.0, "peak_kn": 66.0,
            "lateral_kn": 3.0, "derailment_coefficient": 0.05, "box_above_ambient_k": 12.0,
            "impact_kn": 1.0, "dynamic_ratio": 1.01, "qp_peak": 0.06, "qp_event_ms": 0.0,
            "qp_event_unbounded": false, "qp_limit": 0.8, "qp_sliding_mean": 0.05,
            "coverage": 0.4, "accel_peak_mps2": 3.0, "cribs": 4, "valid": true, "flags": []
        })
    };
    let axle = |i: i64| {
        serde_json::json!({
            "index": i, "vehicle": 1, "time": "2026-01-01T00:00:01.5Z", "speed_kmh": 80.0,
            "spacing_m": if i == 1 { 0.0 } else { 9.0 }, "acceleration_mps2": null,
            "imbalance_percent": 0.5, "unloading_ratio": 0.01, "unloaded_rail": "A",
            "valid": true, "wheels": [wheel("A", "left"), wheel("B", "right")]
        })
    };
    let mut r = serde_json::json!({
        "schema": format!("wayside/train-report/v{version}"),
        "message_id": "0190a000-0000-7000-8000-000000000002",
        "site_id": "K12",
        "pass_id": "0190a000-0000-7000-8000-0000000000fe",
        "train": {"identified": false, "operator": null, "train_number": null, "operation_number": null},
        "start_time": "2026-01-01T00:00:01Z", "end_time": "2026-01-01T00:00:03Z",
        "direction": "increasing", "speed_kmh": 80.0, "axle_count": 2, "vehicle_count": 1,
        "total_load_kn": 260.0, "mass_t": 26.5,
        "validity": {"valid": true, "flags": ["unidentified"]},
        "methods": methods,
        "vehicles": [{
            "index": 1, "first_axle": 1, "axle_count": 2, "load_kn": 260.0, "mass_t": 26.5,
            "load_rail_a_kn": 130.0, "load_rail_b_kn": 130.0, "imbalance_percent": 0.5,
            "diagonal_imbalance_percent": 0.2, "imbalance_convention": "abs(L-R)/(L+R)",
            "unloading_ratio": 0.01,
            "bogies": [{"load_kn": 130.0, "imbalance_percent": 0.5,
                "diagonal_imbalance_percent": null, "unloading_ratio": 0.01}]
        }],
        "axles": [axle(1), axle(2)]
    });
    if version == 2 {
        r["software_version"] = serde_json::json!("wayside 0.1.0");
        r["calibration_version"] = serde_json::json!("cal-0123456789abcdef");
        let v = &mut r["vehicles"][0];
        for (k, x) in [
            ("position", serde_json::json!(1)),
            ("number", serde_json::json!("218124712173")),
            ("class", serde_json::json!("wagon")),
            ("owner", Value::Null),
            ("orientation", serde_json::json!("b_leading")),
            ("identity_source", serde_json::json!("tag")),
            ("tag_reads", serde_json::json!(1)),
        ] {
            v[k] = x;
        }
        for (a, (axle, keys)) in [(2, ["2:R", "2:L"]), (1, ["1:R", "1:L"])]
            .into_iter()
            .enumerate()
        {
            r["axles"][a]["axle_in_vehicle"] = serde_json::json!(axle);
            for (w, key) in keys.iter().enumerate() {
                r["axles"][a]["wheels"][w]["key"] =
                    serde_json::json!(format!("218124712173:{key}"));
            }
        }
    }
    r
}

/// A waveform of one vertical bridge whose first sample is at `t0_ns`.
pub fn waveform(t0_ns: i64) -> Waveform {
    Waveform {
        message_id: format!("0190a000-0000-7000-8000-{:012x}", t0_ns.rem_euclid(1 << 40)),
        site_id: "K12".into(),
        pass_id: "0190a000-0000-7000-8000-0000000000fe".into(),
        software_version: "wayside 0.1.0".into(),
        calibration_version: "cal-0123456789abcdef".into(),
        channels: vec![wayside_messages::WaveformChannel {
            channel: "A-V1".into(),
            kind: "vertical_bridge".into(),
            rail: Some("A".into()),
            position_m: Some(0.3),
            crib_length_m: Some(0.2),
            unit: "kN".into(),
            t0_ns,
            period_ns: 500_000,
            samples: vec![0.5, 64.0, f32::NAN, 0.25],
        }],
    }
}

/// A message ID made from two numbers (UUID-shaped, as the schemas want).
pub fn message_id(high: u64, low: u64) -> String {
    format!(
        "0190{:04x}-{:04x}-7000-8000-{:012x}",
        (high >> 16) & 0xffff,
        high & 0xffff,
        low & 0xffff_ffff_ffff
    )
}

/// A version 2 report of a train of `vehicles` named four-axle wagons
/// from site `site`, its `seq`th pass of the day 2026-12-01 (one every
/// two minutes), under IDs of its own. The wagons are numbered from
/// `first_wagon` (0 to 999,999): trains given the same one share their
/// wagons, whose histories then cross sites as a fleet's do.
pub fn site_train(
    site: &str,
    site_index: u64,
    seq: u64,
    vehicles: usize,
    first_wagon: u64,
) -> Value {
    let mut r = train_report(2);
    let start_ns = 1_764_547_200_000_000_000i64 + seq as i64 * 120_000_000_000;
    let id = message_id(site_index, seq);
    r = at_time(r, &id, &crate::time::format_utc_ms(start_ns), 40);
    r["site_id"] = Value::from(site);
    r["pass_id"] = Value::from(message_id(site_index | 0x8000, seq));
    let wagon = r["vehicles"][0].clone();
    let first_axle = r["axles"][0].clone();
    let mut vs = Vec::new();
    let mut axles = Vec::new();
    for v in 0..vehicles {
        let number = wayside_vehicle::Evn::with_check_digit(
            31_806_000_000 + (first_wagon + v as u64) % 1_000_000,
        )
        .expect("a wagon number")
        .compact();
        let mut w = wagon.clone();
        w["index"] = Value::from(v + 1);
        w["position"] = Value::from(v + 1);
        w["first_axle"] = Value::from(4 * v + 1);
        w["axle_count"] = Value::from(4);
        w["number"] = Value::from(number.clone());
        w["orientation"] = Value::from("a_leading");
        w["bogies"] = serde_json::json!([w["bogies"][0].clone(), w["bogies"][0].clone()]);
        vs.push(w);
        for a in 0..4 {
            let index = 4 * v + a + 1;
            let mut x = first_axle.clone();
            x["index"] = Value::from(index);
            x["vehicle"] = Value::from(v + 1);
            x["axle_in_vehicle"] = Value::from(a + 1);
            x["spacing_m"] = Value::from(if index == 1 { 0.0 } else { 2.5 });
            x["time"] = Value::from(crate::time::format_utc_ms(
                start_ns + index as i64 * 40_000_000,
            ));
            for (w, side) in [(0, "L"), (1, "R")] {
                x["wheels"][w]["key"] = Value::from(format!("{number}:{}:{side}", a + 1));
            }
            axles.push(x);
        }
    }
    r["axle_count"] = Value::from(axles.len());
    r["vehicle_count"] = Value::from(vehicles);
    r["vehicles"] = Value::from(vs);
    r["axles"] = Value::from(axles);
    r
}
