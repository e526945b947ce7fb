//! The histories and peak checks as text for people and as CSV for
//! spreadsheets; JSON is their serde form.

use std::fmt::Write as _;

use crate::history::{VehicleHistory, WheelHistory};
use crate::peaks::PeakCheck;

fn num(v: Option<f64>, decimals: usize) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{v:.decimals$}"))
}

fn text(v: Option<&str>) -> &str {
    v.unwrap_or("-")
}

/// One CSV field: quoted when it holds a separator, quote or line break
/// (RFC 4180); an absent value is empty.
fn field(v: Option<String>) -> String {
    match v {
        None => String::new(),
        Some(s) if s.contains([',', '"', '\n', '\r']) => format!("\"{}\"", s.replace('"', "\"\"")),
        Some(s) => s,
    }
}

fn csv_line(out: &mut String, fields: Vec<Option<String>>) {
    let line: Vec<String> = fields.into_iter().map(field).collect();
    out.push_str(&line.join(","));
    out.push('\n');
}

fn some<T: ToString>(v: T) -> Option<String> {
    Some(v.to_string())
}

/// `wayside-depot wheel`: one line per reading.
pub fn wheel_history_text(h: &WheelHistory) -> String {
    let mut out = String::new();
    if h.readings.is_empty() {
        let _ = writeln!(out, "no readings of wheel {}", h.key);
        return out;
    }
    let _ = writeln!(out, "wheel {}: {} readings", h.key, h.readings.len());
    let _ = writeln!(
        out,
        "{:<24}  {:<8}  {:<36}  {:<8}  {:<10}  {:>6}  {:>3}  {:<9}  {:<4}  {:>7}  {:>7}  {:>6}  {:>5}  {:>6}  {:>5}  valid",
        "time",
        "site",
        "pass",
        "train",
        "direction",
        "km/h",
        "pos",
        "leading",
        "rail",
        "vert kN",
        "peak kN",
        "lat kN",
        "Q/P",
        "imp kN",
        "box K",
    );
    for r in &h.readings {
        let _ = writeln!(
            out,
            "{:<24}  {:<8}  {:<36}  {:<8}  {:<10}  {:>6}  {:>3}  {:<9}  {:<4}  {:>7}  {:>7}  {:>6}  {:>5}  {:>6}  {:>5}  {}",
            r.time,
            r.site_id,
            r.pass_id,
            text(r.train_number.as_deref()),
            text(r.direction.as_deref()),
            num(r.speed_kmh, 1),
            r.vehicle_position
                .map_or_else(|| "-".into(), |p| p.to_string()),
            text(r.orientation.as_deref()),
            r.rail,
            num(r.vertical_kn, 1),
            num(r.peak_kn, 1),
            num(r.lateral_kn, 1),
            num(r.qp, 2),
            num(r.impact_kn, 1),
            num(r.box_above_ambient_k, 1),
            if r.valid { "yes" } else { "no" }
        );
    }
    out
}

/// `wayside-depot wheel --csv`: a header, then one line per reading.
pub fn wheel_history_csv(h: &WheelHistory) -> String {
    let mut out = String::from(
        "wheel_key,time,site_id,pass_id,message_id,train_number,direction,speed_kmh,\
         vehicle_position,orientation,identity_source,axle_index,rail,vertical_kn,peak_kn,\
         lateral_kn,qp,impact_kn,box_above_ambient_k,accel_peak_mps2,valid\n",
    );
    for r in &h.readings {
        csv_line(
            &mut out,
            vec![
                some(&h.key),
                some(&r.time),
                some(&r.site_id),
                some(&r.pass_id),
                some(&r.message_id),
                r.train_number.clone(),
                r.direction.clone(),
                r.speed_kmh.map(|v| v.to_string()),
                r.vehicle_position.map(|v| v.to_string()),
                r.orientation.clone(),
                r.identity_source.clone(),
                some(r.axle_index),
                some(&r.rail),
                r.vertical_kn.map(|v| v.to_string()),
                r.peak_kn.map(|v| v.to_string()),
                r.lateral_kn.map(|v| v.to_string()),
                r.qp.map(|v| v.to_string()),
                r.impact_kn.map(|v| v.to_string()),
                r.box_above_ambient_k.map(|v| v.to_string()),
                r.accel_peak_mps2.map(|v| v.to_string()),
                some(r.valid),
            ],
        );
    }
    out
}

/// `wayside-depot vehicle`: the vehicle, then one line per pass with the
/// wheel keys read in it.
pub fn vehicle_history_text(h: &VehicleHistory) -> String {
    let mut out = String::new();
    if h.passes.is_empty() {
        let _ = writeln!(out, "no passes of vehicle {}", h.number);
        return out;
    }
    let _ = writeln!(
        out,
        "vehicle {} ({}, owner {}): {} passes, first {}, last {}",
        h.number,
        text(h.class.as_deref()),
        text(h.owner.as_deref()),
        h.passes.len(),
        text(h.first_seen.as_deref()),
        text(h.last_seen.as_deref())
    );
    let _ = writeln!(out, "wheels: {}", h.wheel_keys.join(" "));
    let _ = writeln!(
        out,
        "{:<24}  {:<8}  {:<36}  {:<8}  {:>3}  {:<9}  {:<6}  {:>8}  wheel keys",
        "time", "site", "pass", "train", "pos", "leading", "named", "load kN"
    );
    for p in &h.passes {
        let _ = writeln!(
            out,
            "{:<24}  {:<8}  {:<36}  {:<8}  {:>3}  {:<9}  {:<6}  {:>8}  {}",
            text(p.time.as_deref()),
            p.site_id,
            p.pass_id,
            text(p.train_number.as_deref()),
            p.position,
            text(p.orientation.as_deref()),
            text(p.identity_source.as_deref()),
            num(p.load_kn, 1),
            p.wheel_keys.join(" ")
        );
    }
    out
}

/// `wayside-depot vehicle --csv`: one line per pass; its wheel keys
/// separated by spaces in one field.
pub fn vehicle_history_csv(h: &VehicleHistory) -> String {
    let mut out = String::from(
        "number,time,site_id,pass_id,message_id,train_number,direction,position,orientation,\
         identity_source,tag_reads,axle_count,load_kn,mass_t,wheel_keys\n",
    );
    for p in &h.passes {
        csv_line(
            &mut out,
            vec![
                some(&h.number),
                p.time.clone(),
                some(&p.site_id),
                some(&p.pass_id),
                some(&p.message_id),
                p.train_number.clone(),
                p.direction.clone(),
                some(p.position),
                p.orientation.clone(),
                p.identity_source.clone(),
                p.tag_reads.map(|v| v.to_string()),
                some(p.axle_count),
                p.load_kn.map(|v| v.to_string()),
                p.mass_t.map(|v| v.to_string()),
                some(p.wheel_keys.join(" ")),
            ],
        );
    }
    out
}

/// `wayside-depot peaks`: each wheel's peak in the report and from the
/// waveform, and the worst difference.
pub fn peaks_text(c: &PeakCheck) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "pass {} at site {}: {} wheels, worst difference {}{}",
        c.pass_id,
        c.site_id,
        c.wheels.len(),
        c.worst_relative_difference
            .map_or_else(|| "-".into(), |d| format!("{:.3} %", d * 100.0)),
        if c.not_found > 0 {
            format!(", {} reported peaks not found in the waveform", c.not_found)
        } else {
            String::new()
        }
    );
    let _ = writeln!(
        out,
        "{:>4}  {:<4}  {:<18}  {:>9}  {:>9}  {:>7}",
        "axle", "rail", "key", "report kN", "found kN", "diff %"
    );
    for w in &c.wheels {
        let _ = writeln!(
            out,
            "{:>4}  {:<4}  {:<18}  {:>9}  {:>9}  {:>7}",
            w.axle_index,
            w.rail,
            text(w.key.as_deref()),
            num(w.report_peak_kn, 2),
            num(w.recomputed_peak_kn, 2),
            num(w.relative_difference.map(|d| d * 100.0), 3)
        );
    }
    out
}

/// `wayside-depot peaks --csv`.
pub fn peaks_csv(c: &PeakCheck) -> String {
    let mut out = String::from(
        "site_id,pass_id,axle_index,rail,wheel_key,report_peak_kn,recomputed_peak_kn,relative_difference\n",
    );
    for w in &c.wheels {
        csv_line(
            &mut out,
            vec![
                some(&c.site_id),
                some(&c.pass_id),
                some(w.axle_index),
                some(&w.rail),
                w.key.clone(),
                w.report_peak_kn.map(|v| v.to_string()),
                w.recomputed_peak_kn.map(|v| v.to_string()),
                w.relative_difference.map(|v| v.to_string()),
            ],
        );
    }
    out
}

fn utc(ns: i64) -> String {
    crate::time::format_utc_ms(ns)
}

/// `wayside-depot cases list`: one line per case. (A `Vec`: the
/// command prints every format from one value.)
#[allow(clippy::ptr_arg)]
pub fn cases_text(cases: &Vec<crate::cases::CaseRow>) -> String {
    let mut out = String::new();
    if cases.is_empty() {
        out.push_str("no cases\n");
        return out;
    }
    let _ = writeln!(
        out,
        "{:<13}  {:<24}  {:<6}  {:<11}  {:<24}  {:<24}  {:>5}  {:>5}  {:>5}  {:>9}  {:<46}  case",
        "kind",
        "subject",
        "state",
        "level",
        "opened",
        "last exceedance",
        "≥1",
        "≥2",
        "≥3",
        "max",
        "closed"
    );
    for c in cases {
        let closed = match (c.closed_ns, &c.close_reason) {
            (Some(t), Some(r)) => format!("{} ({})", utc(t), r.replace('_', " ")),
            _ => "-".into(),
        };
        let _ = writeln!(
            out,
            "{:<13}  {:<24}  {:<6}  {:<11}  {:<24}  {:<24}  {:>5}  {:>5}  {:>5}  {:>9}  {closed:<46}  {}",
            c.kind,
            c.subject,
            c.state,
            c.level_name,
            utc(c.opened_ns),
            utc(c.last_exceedance_ns),
            c.counts[0],
            c.counts[1],
            c.counts[2],
            format!("{} {}", num(c.max_value, 2), c.unit),
            c.case_id,
        );
    }
    out
}

/// `wayside-depot cases list --csv`.
#[allow(clippy::ptr_arg)]
pub fn cases_csv(cases: &Vec<crate::cases::CaseRow>) -> String {
    let mut out = String::from(
        "case_id,kind,subject,vehicle_number,state,level,level_name,acknowledged_level,opened,\
         first_exceedance,last_exceedance,closed,close_reason,count_l1,count_l2,count_l3,readings,\
         max_value,unit,predicted_level,predicted,prediction_basis\n",
    );
    for c in cases {
        csv_line(
            &mut out,
            vec![
                some(&c.case_id),
                some(&c.kind),
                some(&c.subject),
                some(&c.vehicle_number),
                some(&c.state),
                some(c.level),
                some(&c.level_name),
                c.acknowledged_level.map(|l| l.to_string()),
                some(utc(c.opened_ns)),
                some(utc(c.first_exceedance_ns)),
                some(utc(c.last_exceedance_ns)),
                c.closed_ns.map(utc),
                c.close_reason.clone(),
                some(c.counts[0]),
                some(c.counts[1]),
                some(c.counts[2]),
                some(c.readings),
                c.max_value.map(|v| v.to_string()),
                some(&c.unit),
                c.predicted_level.map(|l| l.to_string()),
                c.predicted_ns.map(utc),
                c.prediction_basis.clone(),
            ],
        );
    }
    out
}

/// `wayside-depot sites health`: one line per site. (A `Vec`, as the
/// command prints every format from one value.)
#[allow(clippy::ptr_arg)]
pub fn site_health_text(sites: &Vec<crate::cases::sites::SiteBias>) -> String {
    let mut out = String::new();
    if sites.is_empty() {
        out.push_str("no vehicle weighed at two sites on one trip\n");
        return out;
    }
    let _ = writeln!(
        out,
        "{:<12}  {:>8}  {:>6}  {:>6}  {:>8}  flagged",
        "site", "bias %", "± %", "passes", "vehicles"
    );
    for b in sites {
        let _ = writeln!(
            out,
            "{:<12}  {:>+8.2}  {:>6.2}  {:>6}  {:>8}  {}",
            b.site_id,
            b.bias_percent,
            b.se_percent,
            b.pairs,
            b.vehicles,
            if b.flagged { "FLAGGED" } else { "-" }
        );
    }
    out
}

/// `wayside-depot sites health --csv`.
#[allow(clippy::ptr_arg)]
pub fn site_health_csv(sites: &Vec<crate::cases::sites::SiteBias>) -> String {
    let mut out = String::from("site_id,bias_percent,se_percent,passes,vehicles,flagged\n");
    for b in sites {
        csv_line(
            &mut out,
            vec![
                some(&b.site_id),
                some(b.bias_percent),
                some(b.se_percent),
                some(b.pairs),
                some(b.vehicles),
                some(b.flagged),
            ],
        );
    }
    out
}

/// `wayside-depot sites subtract`: one line per group, largest change
/// first.
#[allow(clippy::ptr_arg)]
pub fn subtract_text(groups: &Vec<crate::cases::subtract::QpDifference>) -> String {
    let mut out = String::new();
    if groups.is_empty() {
        out.push_str("no group read in both periods\n");
        return out;
    }
    let _ = writeln!(
        out,
        "{:<12}  {:<10}  {:<4}  {:>4}  {:>6}  {:>7}  {:>6}  {:>7}  {:>7}  {:>6}",
        "class", "direction", "rail", "axle", "n A", "Q/P A", "n B", "Q/P B", "B - A", "±"
    );
    for g in groups {
        let _ = writeln!(
            out,
            "{:<12}  {:<10}  {:<4}  {:>4}  {:>6}  {:>7.3}  {:>6}  {:>7.3}  {:>+7.3}  {:>6.3}",
            text(g.class.as_deref()),
            text(g.direction.as_deref()),
            g.rail,
            g.running_axle.map_or_else(|| "-".into(), |a| a.to_string()),
            g.n_a,
            g.mean_a,
            g.n_b,
            g.mean_b,
            g.difference,
            g.se
        );
    }
    out
}

/// `wayside-depot sites qp`: one line per group and day.
#[allow(clippy::ptr_arg)]
pub fn qp_days_text(days: &Vec<crate::cases::subtract::QpDay>) -> String {
    let mut out = String::new();
    if days.is_empty() {
        out.push_str("no Q/P read at the site in the period\n");
        return out;
    }
    let _ = writeln!(
        out,
        "{:<10}  {:<12}  {:<10}  {:<4}  {:>4}  {:>6}  {:>6}  {:>6}",
        "day", "class", "direction", "rail", "axle", "n", "mean", "p95"
    );
    for d in days {
        let _ = writeln!(
            out,
            "{:<10}  {:<12}  {:<10}  {:<4}  {:>4}  {:>6}  {:>6.3}  {:>6.3}",
            d.day,
            text(d.class.as_deref()),
            text(d.direction.as_deref()),
            d.rail,
            d.running_axle.map_or_else(|| "-".into(), |a| a.to_string()),
            d.n,
            d.mean,
            d.p95
        );
    }
    out
}

/// `wayside-depot sites qp --csv`.
#[allow(clippy::ptr_arg)]
pub fn qp_days_csv(days: &Vec<crate::cases::subtract::QpDay>) -> String {
    let mut out = String::from("day,class,direction,rail,running_axle,n,mean,p95\n");
    for d in days {
        csv_line(
            &mut out,
            vec![
                some(&d.day),
                d.class.clone(),
                d.direction.clone(),
                some(&d.rail),
                d.running_axle.map(|a| a.to_string()),
                some(d.n),
                some(d.mean),
                some(d.p95),
            ],
        );
    }
    out
}

/// `wayside-depot sites subtract --csv`.
#[allow(clippy::ptr_arg)]
pub fn subtract_csv(groups: &Vec<crate::cases::subtract::QpDifference>) -> String {
    let mut out =
        String::from("class,direction,rail,running_axle,n_a,mean_a,n_b,mean_b,difference,se\n");
    for g in groups {
        csv_line(
            &mut out,
            vec![
                g.class.clone(),
                g.direction.clone(),
                some(&g.rail),
                g.running_axle.map(|a| a.to_string()),
                some(g.n_a),
                some(g.mean_a),
                some(g.n_b),
                some(g.mean_b),
                some(g.difference),
                some(g.se),
            ],
        );
    }
    out
}

/// `wayside-depot cases show`: the case, what happened to it, and its
/// readings.
pub fn case_text(d: &crate::cases::CaseDetail) -> String {
    let mut out = cases_text(&vec![d.case.clone()]);
    if let (Some(level), Some(t)) = (d.case.predicted_level, d.case.predicted_ns) {
        let name = crate::cases::LEVEL_NAMES
            .get(level as usize)
            .copied()
            .unwrap_or("?");
        let _ = writeln!(
            out,
            "predicted {name} by {} ({})",
            utc(t),
            text(d.case.prediction_basis.as_deref())
        );
    }
    out.push_str("events:\n");
    for e in &d.events {
        let _ = writeln!(
            out,
            "  {}  {:<12}  level {}  {}{}",
            utc(e.time_ns),
            e.what,
            e.level,
            e.who,
            e.comment
                .as_deref()
                .map(|c| format!(": {c}"))
                .unwrap_or_default()
        );
    }
    let _ = writeln!(out, "readings ({}):", d.readings.len());
    for r in &d.readings {
        let _ = writeln!(
            out,
            "  {}  {:<8}  {:<36}  {:>6} km/h  {:>9} {}{}",
            utc(r.time_ns),
            r.site_id,
            r.pass_id,
            num(r.speed_kmh, 1),
            num(r.value, 2),
            d.case.unit,
            if r.valid { "" } else { "  (invalid)" }
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_fields_with_separators_are_quoted_and_absent_ones_empty() {
        let mut out = String::new();
        csv_line(
            &mut out,
            vec![some("8103"), some("a,b"), some("say \"hi\""), None],
        );
        assert_eq!(out, "8103,\"a,b\",\"say \"\"hi\"\"\",\n");
    }
}
