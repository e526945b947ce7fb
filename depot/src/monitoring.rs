//! The depot's condition-monitoring commands: cases, limits and site
//! health.

use std::path::PathBuf;

use anyhow::Context as _;
use clap::{Args, Subcommand};
use wayside_depot::StoreUrl;

use crate::{Format, print};

#[derive(Subcommand)]
pub(crate) enum SitesCommand {
    /// A site's Q/P in period B against period A, by vehicle class,
    /// direction, rail and running axle (1 = the vehicle's leading axle;
    /// temporal subtraction): what changed at the site, not in the
    /// traffic.
    Subtract {
        /// The depot's store (see `consume --help`).
        #[arg(long = "store", visible_alias = "db", value_name = "STORE")]
        db: StoreUrl,
        /// The site's ID.
        #[arg(long)]
        site: String,
        /// The first period, `FROM..TO` (UTC times; TO not included).
        #[arg(long, value_parser = period)]
        a: (i64, i64),
        /// The second period.
        #[arg(long, value_parser = period)]
        b: (i64, i64),
        #[command(flatten)]
        format: Format,
    },
    /// A site's Q/P day by day over a period, by vehicle class, direction,
    /// rail and running axle: its mean and 95th percentile.
    Qp {
        /// The depot's store (see `consume --help`).
        #[arg(long = "store", visible_alias = "db", value_name = "STORE")]
        db: StoreUrl,
        /// The site's ID.
        #[arg(long)]
        site: String,
        /// The period, `FROM..TO` (UTC times; TO not included).
        #[arg(long, value_parser = period)]
        period: (i64, i64),
        /// Only this rail (`A` or `B`).
        #[arg(long)]
        rail: Option<String>,
        /// Only this running axle (1 = the vehicle's leading axle).
        #[arg(long)]
        axle: Option<i64>,
        #[command(flatten)]
        format: Format,
    },
    /// Every site's bias over a window of traffic (flagged beyond 1 % on
    /// 50 passes or more).
    Health {
        /// The depot's store (see `consume --help`).
        #[arg(long = "store", visible_alias = "db", value_name = "STORE")]
        db: StoreUrl,
        /// The window's end (UTC, `2026-12-24T10:00:00Z`); now if not given.
        #[arg(long, value_parser = utc_time)]
        until: Option<i64>,
        /// The window's length.
        #[arg(long, default_value_t = 24.0)]
        hours: f64,
        #[command(flatten)]
        format: Format,
    },
}

#[derive(Subcommand)]
pub(crate) enum LimitsCommand {
    /// Load a limits file (TOML: [default] and [[profile]] tables) and
    /// fold every case again by it.
    Load {
        /// The depot's store (see `consume --help`).
        #[arg(long = "store", visible_alias = "db", value_name = "STORE")]
        db: StoreUrl,
        /// The limits file.
        file: PathBuf,
    },
    /// Print the limits file loaded (or say the built-in limits are used).
    Show {
        /// The depot's store (see `consume --help`).
        #[arg(long = "store", visible_alias = "db", value_name = "STORE")]
        db: StoreUrl,
    },
}

#[derive(Subcommand)]
pub(crate) enum CasesCommand {
    /// Fold again every wheel's cases from its stored readings (impact,
    /// hot box, Q/P, wheel load, by the reference limits).
    Rebuild {
        /// The depot's store (see `consume --help`).
        #[arg(long = "store", visible_alias = "db", value_name = "STORE")]
        db: StoreUrl,
    },
    /// Acknowledge an open case at its level.
    Ack(ActArgs),
    /// Close an open case by hand, saying why.
    Close {
        #[command(flatten)]
        act: ActArgs,
        /// Why it is closed.
        #[arg(long)]
        reason: String,
    },
    /// Record a repair of the case's wheel: it closes the wheel's open
    /// cases that the repair ends (a bearing change its hot box, a wheel
    /// its impact, Q/P and load, a wheelset all of them).
    Repair {
        #[command(flatten)]
        act: ActArgs,
        /// What was done.
        #[arg(long, value_parser = ["wheel_turning", "wheel_change", "wheelset_change", "bearing_change", "load_corrected", "other"])]
        kind: String,
    },
    /// One case: its state, what happened to it and the readings it
    /// rests on.
    Show {
        /// The depot's store (see `consume --help`).
        #[arg(long = "store", visible_alias = "db", value_name = "STORE")]
        db: StoreUrl,
        /// The case (`cases list` shows its ID).
        #[arg(long)]
        id: String,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// The cases, newest opened first.
    List {
        /// The depot's store (see `consume --help`).
        #[arg(long = "store", visible_alias = "db", value_name = "STORE")]
        db: StoreUrl,
        /// Closed cases too.
        #[arg(long)]
        all: bool,
        /// Only this kind.
        #[arg(long, value_parser = ["wheel_impact", "hot_bearing", "high_qp", "overload", "imbalance"])]
        kind: Option<String>,
        /// Only this vehicle (as stored: `218124712173`).
        #[arg(long)]
        vehicle: Option<String>,
        #[command(flatten)]
        format: Format,
    },
}

/// Who acts on which case, and when.
#[derive(Args)]
pub(crate) struct ActArgs {
    /// The depot's store (see `consume --help`).
    #[arg(long = "store", visible_alias = "db", value_name = "STORE")]
    db: StoreUrl,
    /// The case (`cases list` shows its ID).
    #[arg(long)]
    id: String,
    /// Who acts (kept in the case's events).
    #[arg(long)]
    who: String,
    /// A comment kept with the action.
    #[arg(long)]
    comment: Option<String>,
    /// When (UTC, `2026-12-24T10:00:00Z`); now if not given.
    #[arg(long, value_parser = utc_time)]
    time: Option<i64>,
}

fn utc_time(text: &str) -> Result<i64, String> {
    wayside_depot::cases::parse_time(text)
        .ok_or_else(|| format!("{text:?} is not a UTC time (2026-12-24T10:00:00Z)"))
}

fn act(
    a: ActArgs,
    kind: wayside_depot::cases::ActionKind,
    extra: Option<String>,
) -> anyhow::Result<()> {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0);
    let comment = match (extra, a.comment) {
        (Some(x), Some(c)) => Some(format!("{x}: {c}")),
        (x, c) => x.or(c),
    };
    let act = wayside_depot::cases::Act {
        case_id: a.id,
        who: a.who,
        kind,
        comment,
        time_ns: a.time.unwrap_or(now),
        recorded_ns: now,
    };
    let c = wayside_depot::cases::act_on_case(&a.db, &act)?;
    print(&wayside_depot::cases_text(&vec![c]));
    Ok(())
}

pub(crate) fn cases(c: CasesCommand) -> anyhow::Result<()> {
    match c {
        CasesCommand::Show { db, id, json } => {
            let d = wayside_depot::cases::case_detail(&db, &id)?
                .with_context(|| format!("no case {id:?} in {db}"))?;
            if json {
                print(&(serde_json::to_string_pretty(&d)? + "\n"));
            } else {
                print(&wayside_depot::case_text(&d));
            }
            Ok(())
        }
        CasesCommand::Rebuild { db } => {
            let r = wayside_depot::cases::rebuild_cases(&db)?;
            print(&format!(
                "{} wheels folded again: {} cases, {} open\n",
                r.subjects, r.cases, r.open
            ));
            Ok(())
        }
        CasesCommand::Ack(a) => act(a, wayside_depot::cases::ActionKind::Acknowledge, None),
        CasesCommand::Close { act: a, reason } => {
            act(a, wayside_depot::cases::ActionKind::Close, Some(reason))
        }
        CasesCommand::Repair { act: a, kind } => {
            act(a, wayside_depot::cases::ActionKind::Repair(kind), None)
        }
        CasesCommand::List {
            db,
            all,
            kind,
            vehicle,
            format,
        } => {
            let kind = kind.and_then(|k| {
                serde_json::from_value::<wayside_depot::cases::CaseKind>(serde_json::Value::from(k))
                    .ok()
            });
            let cases = wayside_depot::cases::list_cases(&db, !all, kind, vehicle.as_deref())?;
            format.print(&cases, wayside_depot::cases_text, wayside_depot::cases_csv)
        }
    }
}

/// `2026-11-01T00:00:00Z..2026-11-15T00:00:00Z`.
fn period(text: &str) -> Result<(i64, i64), String> {
    let bad = || format!("{text:?} is not a period FROM..TO of UTC times");
    let (from, to) = text.split_once("..").ok_or_else(bad)?;
    let from = wayside_depot::cases::parse_time(from.trim()).ok_or_else(bad)?;
    let to = wayside_depot::cases::parse_time(to.trim()).ok_or_else(bad)?;
    if to <= from {
        return Err(format!("{text:?}: the period ends before it starts"));
    }
    Ok((from, to))
}

pub(crate) fn sites(c: SitesCommand) -> anyhow::Result<()> {
    match c {
        SitesCommand::Subtract {
            db,
            site,
            a,
            b,
            format,
        } => {
            let d = wayside_depot::cases::site_subtract(&db, &site, a, b)?;
            format.print(
                &d,
                wayside_depot::subtract_text,
                wayside_depot::subtract_csv,
            )
        }
        SitesCommand::Qp {
            db,
            site,
            period,
            rail,
            axle,
            format,
        } => {
            let mut days = wayside_depot::cases::site_qp_daily(&db, &site, period.0, period.1)?;
            days.retain(|d| {
                rail.as_ref().is_none_or(|r| *r == d.rail)
                    && axle.is_none_or(|a| d.running_axle == Some(a))
            });
            format.print(
                &days,
                wayside_depot::qp_days_text,
                wayside_depot::qp_days_csv,
            )
        }
        SitesCommand::Health {
            db,
            until,
            hours,
            format,
        } => {
            let until = until.unwrap_or_else(|| {
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_nanos() as i64)
            });
            anyhow::ensure!(hours > 0.0 && hours.is_finite(), "--hours must be above 0");
            let since = until.saturating_sub((hours * 3.6e12) as i64);
            let sites = wayside_depot::cases::site_health(&db, since, until)?;
            format.print(
                &sites,
                wayside_depot::site_health_text,
                wayside_depot::site_health_csv,
            )
        }
    }
}

pub(crate) fn limits(c: LimitsCommand) -> anyhow::Result<()> {
    match c {
        LimitsCommand::Load { db, file } => {
            let text = std::fs::read_to_string(&file)
                .with_context(|| format!("limits file {}", file.display()))?;
            let r = wayside_depot::cases::load_limits(&db, &text, &file)?;
            print(&format!(
                "limits loaded from {}; {} wheels folded again: {} cases, {} open\n",
                file.display(),
                r.subjects,
                r.cases,
                r.open
            ));
            Ok(())
        }
        LimitsCommand::Show { db } => {
            match wayside_depot::cases::limits_text(&db)? {
                Some(t) => print(&t),
                None => print("the built-in limits (no limits file loaded)\n"),
            }
            Ok(())
        }
    }
}
