//! Human-readable summaries of stored passes.

use std::fmt::Write as _;

use wayside_messages::TrainReport;

/// A few lines describing one train, as an engineer reads them.
pub fn train_summary(r: &TrainReport) -> String {
    let mut s = String::new();
    let id = match (&r.train.train_number, r.train.identified) {
        (Some(n), true) => format!(
            "train {n} (operator {}, operation {})",
            r.train
                .operator
                .map(|o| o.to_string())
                .unwrap_or_else(|| "?".into()),
            r.train
                .operation_number
                .map(|o| o.to_string())
                .unwrap_or_else(|| "?".into())
        ),
        _ => "UNIDENTIFIED train (no beacon)".to_string(),
    };
    let _ = writeln!(
        s,
        "{id}\n  pass {}  at {}  direction {}",
        r.pass_id,
        r.start_time.as_deref().unwrap_or("?"),
        r.direction.as_deref().unwrap_or("unknown")
    );
    let _ = writeln!(
        s,
        "  {} axles, {} vehicles, {:.1} km/h, total load {:.1} kN, mass {:.2} t{}",
        r.axle_count,
        r.vehicle_count,
        r.speed_kmh.unwrap_or(f64::NAN),
        r.total_load_kn.unwrap_or(f64::NAN),
        r.mass_t.unwrap_or(f64::NAN),
        if r.validity.valid {
            String::new()
        } else {
            format!("  [not valid: {}]", r.validity.flags.join(", "))
        }
    );
    for v in &r.vehicles {
        let _ = writeln!(
            s,
            "    vehicle {:>2}: axles {:>3}-{:<3} {:>7.2} t   rail A {:>6.1} kN  rail B {:>6.1} kN  imbalance {:>4.1} %",
            v.index,
            v.first_axle,
            v.first_axle + v.axle_count - 1,
            v.mass_t.unwrap_or(f64::NAN),
            v.load_rail_a_kn.unwrap_or(f64::NAN),
            v.load_rail_b_kn.unwrap_or(f64::NAN),
            v.imbalance_percent.unwrap_or(f64::NAN),
        );
    }
    let wheels = r.axles.iter().flat_map(|a| a.wheels.iter());
    let qp = wheels
        .clone()
        .filter_map(|w| w.derailment_coefficient)
        .fold(f64::NAN, f64::max);
    let hot = wheels
        .filter_map(|w| w.box_above_ambient_k)
        .fold(f64::NAN, f64::max);
    let _ = writeln!(
        s,
        "  highest derailment coefficient {qp:.3}, hottest axlebox {hot:.1} K above ambient"
    );
    s
}
