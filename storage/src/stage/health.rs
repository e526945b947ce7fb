//! Storage's own health: the report it publishes (its state, what it holds,
//! the database's size) for uplink and `wayside status`, and the periodic
//! retention run with the health events it leaves.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use wayside_types::payload::{StorageHealth, storage_state};
use wayside_types::units::now_ns;

use super::Writer;
use crate::error::Chain;
use crate::schema::free_bytes;
use crate::writer::{HealthEvent, Store};

/// How often health is reported at the least.
const HEALTH_EVERY: Duration = Duration::from_secs(5);

impl Writer<'_> {
    /// Deletes what retention allows, once its interval has passed.
    pub(super) fn retention(&mut self) {
        if self.refusal.is_some() || Instant::now() < self.next_retention {
            return;
        }
        self.next_retention =
            Instant::now() + Duration::from_secs(self.site.storage.retention_interval_s);
        let Some(store) = self.store.as_mut() else {
            return;
        };
        self.stats.retention_runs.fetch_add(1, Ordering::Relaxed);
        match store.apply_retention(now_ns()) {
            Ok(out) => {
                self.db_bytes = out.bytes_after;
                let deleted = out.passes_deleted_by_age + out.passes_deleted_by_size;
                self.stats
                    .passes_deleted
                    .fetch_add(deleted, Ordering::Relaxed);
                if out.deleted_anything() {
                    tracing::info!(
                        by_age = out.passes_deleted_by_age,
                        by_size = out.passes_deleted_by_size,
                        traces = out.traces_deleted,
                        kept_for_uplink = out.kept_waiting_for_uplink,
                        mb_after = out.bytes_after as f64 / 1e6,
                        "retention"
                    );
                    self.events.push(HealthEvent {
                        t_ns: now_ns(),
                        end_ns: None,
                        source: "storage".into(),
                        kind: "retention".into(),
                        level: "info".into(),
                        detail: format!(
                            "deleted {} passes by age, {} by size and {} traces; {} kept waiting for uplink; {:.1} MB live",
                            out.passes_deleted_by_age,
                            out.passes_deleted_by_size,
                            out.traces_deleted,
                            out.kept_waiting_for_uplink,
                            out.bytes_after as f64 / 1e6
                        ),
                        value: Some(deleted as f64),
                    });
                }
                if out.bytes_after > self.site.storage.max_database_bytes {
                    tracing::warn!(
                        kept_for_uplink = out.kept_waiting_for_uplink,
                        mb = out.bytes_after as f64 / 1e6,
                        "the database is over its size limit with passes that still wait for uplink"
                    );
                    self.events.push(HealthEvent {
                        t_ns: now_ns(),
                        end_ns: None,
                        source: "storage".into(),
                        kind: "over_size_limit".into(),
                        level: "warning".into(),
                        detail: format!(
                            "{:.1} MB live, above the {:.1} MB limit: {} passes still wait for uplink",
                            out.bytes_after as f64 / 1e6,
                            self.site.storage.max_database_bytes as f64 / 1e6,
                            out.kept_waiting_for_uplink
                        ),
                        value: Some(out.bytes_after as f64),
                    });
                }
            }
            Err(e) => {
                tracing::warn!(error = %Chain(&e), "retention failed; retried at the next interval");
                if e.is_disk_full() {
                    self.refused(&e);
                }
            }
        }
    }

    /// Publishes the health report when `now`, when the state changed, or
    /// at least every few seconds.
    pub(super) fn publish_health(&mut self, now: bool) {
        let state = match &self.refusal {
            None => storage_state::OK,
            Some(r) if r.disk_full => storage_state::DISK_FULL,
            Some(_) => storage_state::WRITE_ERROR,
        };
        if !now && state == self.last_state && self.last_health.elapsed() < HEALTH_EVERY {
            return;
        }
        self.last_state = state;
        self.last_health = Instant::now();
        if self.refusal.is_none()
            && let Some(Ok(b)) = self.store.as_ref().map(Store::database_bytes)
        {
            self.db_bytes = b;
        }
        let h = StorageHealth {
            t_ns: now_ns(),
            state,
            _reserved: [0; 3],
            sqlite_code: self.refusal.as_ref().map(|r| r.code).unwrap_or(0),
            refused_since_ns: self.refusal.as_ref().map(|r| r.since_wall_ns).unwrap_or(0),
            queued_results: self.queue.len() as u64,
            queued_bytes: self.queued_bytes,
            outbox_len: self.outbox_len,
            database_bytes: self.db_bytes,
            write_errors: self.stats.write_errors.load(Ordering::Relaxed),
            disk_free_bytes: free_bytes(&self.site.storage.data_dir).unwrap_or(u64::MAX),
        };
        if let Some(p) = &self.health_pub
            && let Ok(s) = p.loan_uninit()
        {
            let _ = s.write_payload(h).send();
        }
    }
}
