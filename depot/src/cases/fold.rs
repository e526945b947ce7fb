//! A subject's cases as a deterministic fold over its history.

use serde::Serialize;

use super::{CaseKind, LEVEL_NAMES};

/// One reading of the subject, judged (`level` 0: clean; `None`: not
/// judged, e.g. too slow for an impact, which neither counts as clean nor
/// as an exceedance).
#[derive(Debug, Clone, PartialEq)]
pub struct Judged {
    pub time_ns: i64,
    pub message_id: String,
    pub site_id: String,
    pub value: Option<f64>,
    /// The static load under a peak (an impact's reading), which the
    /// value is the increment on.
    pub base: Option<f64>,
    pub level: Option<u8>,
}

/// What a person or a repair did to the subject's cases.
#[derive(Debug, Clone, PartialEq)]
pub struct Action {
    pub time_ns: i64,
    pub who: String,
    pub kind: ActionKind,
    pub comment: Option<String>,
}

#[derive(Debug, Clone, PartialEq)]
pub enum ActionKind {
    /// Acknowledges the open case at its current level.
    Acknowledge,
    /// Closes the open case by hand.
    Close,
    /// A repair of the subject (wheel change, bearing change, ...):
    /// closes the open case.
    Repair(String),
}

/// Why a case closed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CloseReason {
    Repair,
    CleanPasses,
    Manual,
}

/// One step of a case's life.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaseEvent {
    pub time_ns: i64,
    /// `opened`, `escalated`, `acknowledged`, `closed`.
    pub what: &'static str,
    pub level: u8,
    /// `depot` for what the readings did, else the person.
    pub who: String,
    pub comment: Option<String>,
}

/// A case: an interval of the subject's history with an exceedance in it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Case {
    pub kind: CaseKind,
    pub subject: String,
    /// Highest level reached.
    pub level: u8,
    pub level_name: &'static str,
    pub acknowledged_level: Option<u8>,
    pub opened_ns: i64,
    pub first_exceedance_ns: i64,
    pub last_exceedance_ns: i64,
    pub closed_ns: Option<i64>,
    pub close_reason: Option<CloseReason>,
    /// Readings at or above each level (1, 2, 3).
    pub counts: [u32; 3],
    /// Clean readings since the last exceedance.
    pub clean_run: u32,
    pub max_value: Option<f64>,
    pub last_value: Option<f64>,
    /// Every reading of the case: those that exceeded and the clean ones
    /// while it was open.
    pub readings: Vec<(i64, String, u8)>,
    pub events: Vec<CaseEvent>,
    /// The sites of its exceedances.
    #[serde(skip)]
    pub exceeded_at: std::collections::BTreeSet<String>,
}

impl Case {
    fn open(kind: CaseKind, subject: &str, r: &Judged, level: u8) -> Case {
        Case {
            kind,
            subject: subject.to_string(),
            level,
            level_name: LEVEL_NAMES[usize::from(level)],
            acknowledged_level: None,
            opened_ns: r.time_ns,
            first_exceedance_ns: r.time_ns,
            last_exceedance_ns: r.time_ns,
            closed_ns: None,
            close_reason: None,
            counts: [0; 3],
            clean_run: 0,
            max_value: None,
            last_value: None,
            readings: Vec::new(),
            events: vec![event(r.time_ns, "opened", level)],
            exceeded_at: std::collections::BTreeSet::new(),
        }
    }

    pub fn is_open(&self) -> bool {
        self.closed_ns.is_none()
    }

    fn exceed(&mut self, r: &Judged, level: u8) {
        if level > self.level {
            self.level = level;
            self.level_name = LEVEL_NAMES[usize::from(level)];
            self.events.push(event(r.time_ns, "escalated", level));
        }
        for l in 1..=level {
            self.counts[usize::from(l) - 1] += 1;
        }
        self.last_exceedance_ns = r.time_ns;
        self.clean_run = 0;
        self.exceeded_at.insert(r.site_id.clone());
        self.note(r, level);
    }

    fn note(&mut self, r: &Judged, level: u8) {
        self.last_value = r.value;
        if let Some(v) = r.value
            && self.max_value.is_none_or(|m| v > m)
        {
            self.max_value = Some(v);
        }
        self.readings.push((r.time_ns, r.message_id.clone(), level));
    }

    fn close(&mut self, time_ns: i64, why: CloseReason, who: &str, comment: Option<String>) {
        self.closed_ns = Some(time_ns);
        self.close_reason = Some(why);
        self.events.push(CaseEvent {
            time_ns,
            what: "closed",
            level: self.level,
            who: who.to_string(),
            comment,
        });
    }
}

fn event(time_ns: i64, what: &'static str, level: u8) -> CaseEvent {
    CaseEvent {
        time_ns,
        what,
        level,
        who: "depot".into(),
        comment: None,
    }
}

/// Either step of a subject's history, in one time order.
enum Step<'a> {
    Reading(&'a Judged),
    Action(&'a Action),
}

impl Step<'_> {
    /// Event time, then actions before readings of the same instant (a
    /// repair at t closes before a reading at t is judged), then by
    /// message ID, or by who and what for actions: a total order, so the
    /// fold does not depend on the order the history was given in.
    fn key(&self) -> (i64, u8, &str, u8, &str) {
        match self {
            Step::Action(a) => {
                let (rank, what) = match &a.kind {
                    ActionKind::Acknowledge => (0, ""),
                    ActionKind::Close => (1, ""),
                    ActionKind::Repair(r) => (2, r.as_str()),
                };
                (a.time_ns, 0, a.who.as_str(), rank, what)
            }
            Step::Reading(r) => (r.time_ns, 1, r.message_id.as_str(), 0, ""),
        }
    }
}

/// The cases of one subject from its judged readings and its actions,
/// oldest first. The same history in any order gives the same cases.
pub fn fold(
    kind: CaseKind,
    subject: &str,
    readings: &[Judged],
    actions: &[Action],
    clean_passes_to_close: u32,
) -> Vec<Case> {
    let mut steps: Vec<Step<'_>> = readings
        .iter()
        .map(Step::Reading)
        .chain(actions.iter().map(Step::Action))
        .collect();
    steps.sort_by(|a, b| a.key().cmp(&b.key()));
    let mut cases: Vec<Case> = Vec::new();
    for step in steps {
        let open = cases.last_mut().filter(|c| c.is_open());
        match (step, open) {
            (Step::Reading(r), None) => {
                if let Some(level @ 1..) = r.level {
                    let mut c = Case::open(kind, subject, r, level);
                    c.exceed(r, level);
                    cases.push(c);
                }
            }
            (Step::Reading(r), Some(c)) => match r.level {
                Some(level @ 1..) => c.exceed(r, level),
                // Q/P is the site's as much as the wheel's (a curve's
                // flanging wheels against a tangent's): only a site that
                // saw the exceedance can see it gone.
                Some(0) if kind == CaseKind::HighQp && !c.exceeded_at.contains(&r.site_id) => {}
                Some(0) => {
                    c.clean_run += 1;
                    c.note(r, 0);
                    if c.clean_run >= clean_passes_to_close.max(1) {
                        c.close(r.time_ns, CloseReason::CleanPasses, "depot", None);
                    }
                }
                _ => {}
            },
            (Step::Action(a), Some(c)) => match &a.kind {
                ActionKind::Acknowledge => {
                    c.acknowledged_level = Some(c.level);
                    c.events.push(CaseEvent {
                        time_ns: a.time_ns,
                        what: "acknowledged",
                        level: c.level,
                        who: a.who.clone(),
                        comment: a.comment.clone(),
                    });
                }
                ActionKind::Close => {
                    c.close(a.time_ns, CloseReason::Manual, &a.who, a.comment.clone())
                }
                ActionKind::Repair(what) => {
                    let comment = Some(match &a.comment {
                        Some(c) => format!("{what}: {c}"),
                        None => what.clone(),
                    });
                    c.close(a.time_ns, CloseReason::Repair, &a.who, comment);
                }
            },
            // Nothing open: an action has nothing to act on.
            (Step::Action(_), None) => {}
        }
    }
    cases
}
