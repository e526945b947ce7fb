//! The I/O-free core of the uplink: which message is in flight under which
//! MQTT packet ID, and which have been acknowledged by the broker.
//!
//! rumqttc assigns packet IDs itself and reports them in order
//! (`Outgoing::Publish(pkid)`, or `Outgoing::AwaitAck(pkid)` when the ID is
//! still held by an unacknowledged message and the new one must wait). The
//! uplink makes a fresh rumqttc event loop for every connection, so the
//! reports of one connection are exactly the publishes handed to that loop,
//! in the order they were handed over; a packet ID can carry at most one
//! message waiting behind another, which is why each ID keeps a queue.

use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};

/// What a publish carries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Item {
    /// A row of the outbox, by message ID.
    Outbox(String),
    /// A health snapshot or status, by message ID (not in the outbox).
    Health(String),
}

impl Item {
    pub(crate) fn id(&self) -> &str {
        match self {
            Item::Outbox(id) | Item::Health(id) => id,
        }
    }
}

/// An acknowledged publish.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Acked {
    pub item: Item,
    /// From handing it to the client to the broker's PUBACK.
    pub latency: Duration,
}

#[derive(Debug)]
pub(crate) struct Tracker {
    window: usize,
    /// Handed to the client, packet ID not yet reported (in order).
    awaiting: VecDeque<(Item, Instant)>,
    by_pkid: HashMap<u16, VecDeque<(Item, Instant)>>,
    /// A packet ID reported by `AwaitAck`: its `Outgoing::Publish` follows
    /// later and must not take another message.
    collided: Option<u16>,
    /// Message IDs in flight on this connection.
    in_flight: HashMap<String, Instant>,
    /// Outbox messages acknowledged by the broker that storage has not yet
    /// removed, with the time their acknowledgement was last passed on.
    acked: HashMap<String, Instant>,
}

impl Tracker {
    pub(crate) fn new(window: usize) -> Tracker {
        Tracker {
            window: window.max(1),
            awaiting: VecDeque::new(),
            by_pkid: HashMap::new(),
            collided: None,
            in_flight: HashMap::new(),
            acked: HashMap::new(),
        }
    }

    /// Room for another publish in the in-flight window.
    pub(crate) fn has_room(&self) -> bool {
        self.in_flight.len() < self.window
    }

    pub(crate) fn in_flight(&self) -> usize {
        self.in_flight.len()
    }

    /// In flight or acknowledged: not to be published again now.
    pub(crate) fn is_busy(&self, id: &str) -> bool {
        self.in_flight.contains_key(id) || self.acked.contains_key(id)
    }

    /// A publish was handed to the client.
    pub(crate) fn sent(&mut self, item: Item, now: Instant) {
        self.in_flight.insert(item.id().to_string(), now);
        self.awaiting.push_back((item, now));
    }

    /// `Outgoing::Publish(pkid)`: the packet went out.
    pub(crate) fn on_publish(&mut self, pkid: u16) {
        if pkid == 0 {
            return;
        }
        if self.collided == Some(pkid) {
            // The message that waited for this ID was already assigned.
            self.collided = None;
            return;
        }
        if let Some(entry) = self.awaiting.pop_front() {
            self.by_pkid.entry(pkid).or_default().push_back(entry);
        }
    }

    /// `Outgoing::AwaitAck(pkid)`: the next message got a packet ID that is
    /// still in use; it is sent once that one is acknowledged.
    pub(crate) fn on_await_ack(&mut self, pkid: u16) {
        if let Some(entry) = self.awaiting.pop_front() {
            self.by_pkid.entry(pkid).or_default().push_back(entry);
            self.collided = Some(pkid);
        }
    }

    /// `Incoming::PubAck(pkid)`: the oldest message under that ID is acknowledged.
    pub(crate) fn on_puback(&mut self, pkid: u16, now: Instant) -> Option<Acked> {
        let queue = self.by_pkid.get_mut(&pkid)?;
        let (item, sent) = queue.pop_front()?;
        if queue.is_empty() {
            self.by_pkid.remove(&pkid);
        }
        self.in_flight.remove(item.id());
        if let Item::Outbox(id) = &item {
            self.acked.insert(id.clone(), now);
        }
        Some(Acked {
            item,
            latency: now.saturating_duration_since(sent),
        })
    }

    /// The connection is gone, and with it the client's in-memory queue:
    /// nothing unacknowledged is in flight any more (it is sent again from
    /// the outbox on the next connection).
    pub(crate) fn connection_lost(&mut self) {
        self.awaiting.clear();
        self.by_pkid.clear();
        self.collided = None;
        self.in_flight.clear();
    }

    /// When the oldest unacknowledged message was handed to the client.
    pub(crate) fn oldest_in_flight(&self) -> Option<Instant> {
        self.in_flight.values().min().copied()
    }

    /// Acknowledged messages whose removal storage has not yet confirmed.
    pub(crate) fn acked_ids(&self) -> Vec<String> {
        self.acked.keys().cloned().collect()
    }

    /// Storage removed the message (or it is gone for another reason).
    pub(crate) fn removed(&mut self, id: &str) {
        self.acked.remove(id);
    }

    /// Whether the acknowledgement of `id` should be passed on again
    /// (storage may have missed it); marks it as passed on now if so.
    pub(crate) fn ack_due_again(&mut self, id: &str, now: Instant, every: Duration) -> bool {
        match self.acked.get_mut(id) {
            Some(at) if now.saturating_duration_since(*at) >= every => {
                *at = now;
                true
            }
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ob(id: &str) -> Item {
        Item::Outbox(id.to_string())
    }

    #[test]
    fn acknowledgements_follow_packet_ids_in_order() {
        let t0 = Instant::now();
        let mut t = Tracker::new(4);
        for id in ["a", "b", "c"] {
            t.sent(ob(id), t0);
        }
        assert_eq!(t.in_flight(), 3);
        t.on_publish(1);
        t.on_publish(2);
        t.on_publish(3);
        // Out-of-order acknowledgements.
        let later = t0 + Duration::from_millis(5);
        assert_eq!(t.on_puback(2, later).map(|a| a.item), Some(ob("b")));
        assert_eq!(t.on_puback(3, later).map(|a| a.item), Some(ob("c")));
        assert_eq!(
            t.on_puback(1, later).map(|a| a.latency),
            Some(Duration::from_millis(5))
        );
        assert_eq!(t.on_puback(1, later), None, "a second PUBACK is ignored");
        assert_eq!(t.in_flight(), 0);
        assert!(t.is_busy("a"), "acknowledged, waiting for storage");
        t.removed("a");
        assert!(!t.is_busy("a"));
    }

    #[test]
    fn a_collided_packet_id_carries_the_waiting_message_after_the_first() {
        let now = Instant::now();
        let mut t = Tracker::new(8);
        t.sent(ob("x"), now);
        t.on_publish(1);
        t.sent(ob("y"), now);
        // rumqttc wrapped around to ID 1 while "x" holds it.
        t.on_await_ack(1);
        t.sent(ob("z"), now);
        // "x" is acknowledged; rumqttc then sends "y" under ID 1 (its
        // Outgoing::Publish may come before or after the PubAck event).
        t.on_publish(1);
        t.on_publish(2);
        assert_eq!(t.on_puback(1, now).map(|a| a.item), Some(ob("x")));
        assert_eq!(t.on_puback(2, now).map(|a| a.item), Some(ob("z")));
        assert_eq!(t.on_puback(1, now).map(|a| a.item), Some(ob("y")));
        assert_eq!(t.in_flight(), 0);
    }

    #[test]
    fn a_lost_connection_frees_the_window_but_keeps_the_acknowledged() {
        let now = Instant::now();
        let mut t = Tracker::new(2);
        t.sent(ob("a"), now);
        t.sent(Item::Health("h".into()), now);
        assert!(!t.has_room());
        t.on_publish(1);
        t.on_publish(2);
        assert_eq!(
            t.on_puback(2, now).map(|a| a.item),
            Some(Item::Health("h".into()))
        );
        assert!(!t.is_busy("h"), "health is not waited for by storage");
        t.sent(ob("b"), now);
        t.on_publish(3);
        assert_eq!(t.on_puback(1, now).map(|a| a.item), Some(ob("a")));
        t.connection_lost();
        assert!(t.has_room());
        assert!(!t.is_busy("b"), "unacknowledged: to be sent again");
        assert!(t.is_busy("a"));
        // A PUBACK for a packet ID of the old connection matches nothing.
        assert_eq!(t.on_puback(3, now), None);
        assert!(t.ack_due_again("a", now + Duration::from_secs(3), Duration::from_secs(2)));
        assert!(!t.ack_due_again("a", now + Duration::from_secs(4), Duration::from_secs(2)));
    }

    #[test]
    fn the_oldest_in_flight_message_is_known() {
        let t0 = Instant::now();
        let mut t = Tracker::new(4);
        assert_eq!(t.oldest_in_flight(), None);
        t.sent(ob("a"), t0 + Duration::from_secs(1));
        t.sent(ob("b"), t0);
        assert_eq!(t.oldest_in_flight(), Some(t0));
    }
}
