use super::*;

fn raw(can_id: u32, data: &[u8], fd: bool) -> Vec<u8> {
    let mut b = vec![0u8; if fd { CANFD_MTU } else { CAN_MTU }];
    b[..4].copy_from_slice(&can_id.to_ne_bytes());
    b[4] = data.len() as u8;
    if fd {
        b[5] = libc::CANFD_BRS as u8 | libc::CANFD_FDF as u8;
    }
    b[8..8 + data.len()].copy_from_slice(data);
    b
}

#[test]
fn classic_fd_extended_remote_and_error_frames_are_told_apart() {
    let b = raw(0x101, &[1, 2, 3], false);
    assert_eq!(
        parse_raw_frame(&b),
        Ok(RawFrame::Data {
            id: CanId::standard(0x101).expect("id"),
            fd: false,
            brs: false,
            data: &[1, 2, 3]
        })
    );
    let payload: Vec<u8> = (0..48).collect();
    let b = raw(0x1ABC_DEF0 | libc::CAN_EFF_FLAG, &payload, true);
    match parse_raw_frame(&b) {
        Ok(RawFrame::Data { id, fd, brs, data }) => {
            assert_eq!(id, CanId::extended(0x1ABC_DEF0).expect("id"));
            assert!(fd && brs);
            assert_eq!(data, payload.as_slice());
        }
        other => panic!("{other:?}"),
    }
    let b = raw(0x123 | libc::CAN_RTR_FLAG, &[], false);
    assert_eq!(parse_raw_frame(&b), Ok(RawFrame::Remote));
    let b = raw(libc::CAN_ERR_FLAG | libc::CAN_ERR_BUSOFF, &[0; 8], false);
    assert!(matches!(parse_raw_frame(&b), Ok(RawFrame::Error(e)) if e.bus_off()));
    assert_eq!(parse_raw_frame(&[0; 20]), Err(RawFrameError::Size(20)));
    let mut b = raw(0x101, &[], false);
    b[4] = 9;
    assert!(matches!(
        parse_raw_frame(&b),
        Err(RawFrameError::Length { len: 9, max: 8 })
    ));
}

#[test]
fn error_frames_decode_as_linux_can_error_h_defines_them() {
    // What `cansend can0 20000004#0010000000000000` sends: a controller
    // problem, RX error-passive.
    let e = ErrorFrame::from_parts(
        libc::CAN_ERR_FLAG | libc::CAN_ERR_CRTL,
        &[0, 0x10, 0, 0, 0, 0, 0, 0],
    );
    assert!(e.error_passive() && !e.bus_off() && !e.error_warning());
    assert_eq!(e.describe(), "controller(rx-passive)");
    let e = ErrorFrame::from_parts(
        libc::CAN_ERR_FLAG | libc::CAN_ERR_CRTL | libc::CAN_ERR_CNT,
        &[0, 0x08, 0, 0, 0, 0, 97, 3],
    );
    assert!(e.error_warning());
    assert_eq!(e.counters, Some((97, 3)));
    assert_eq!(e.describe(), "controller(tx-warning) tec=97,rec=3");
    let e = ErrorFrame::from_parts(
        libc::CAN_ERR_FLAG | libc::CAN_ERR_PROT | libc::CAN_ERR_BUSERROR,
        &[0, 0, 0x04, 0x0A, 0, 0, 0, 0],
    );
    assert!(e.protocol_error());
    assert_eq!((e.protocol, e.location), (0x04, 0x0A));
    // Data bytes of classes that are not set mean nothing.
    let e = ErrorFrame::from_parts(
        libc::CAN_ERR_FLAG | libc::CAN_ERR_BUSOFF,
        &[0, 0x30, 0, 0, 0, 0, 0, 0],
    );
    assert!(e.bus_off() && !e.error_passive());
    assert_eq!(e.describe(), "bus-off");
}

fn frame() -> BusEvent {
    BusEvent::Frame {
        fd: false,
        drops: None,
    }
}

#[test]
fn silence_on_a_talking_bus_is_a_fault_until_frames_come_back() {
    let t0 = Instant::now();
    let ms = Duration::from_millis;
    let mut m = BusMonitor::new(true, ms(500), t0);
    assert_eq!(m.on_event(frame(), t0, 1), None);
    assert_eq!(m.tick(t0 + ms(400)), None);
    assert_eq!(
        m.tick(t0 + ms(501)),
        Some(FaultChange {
            raised: bus_faults::SILENT,
            cleared: 0
        })
    );
    assert_eq!(m.tick(t0 + ms(2000)), None, "raised once");
    assert_eq!(m.counters.silences, 1);
    assert_eq!(
        m.on_event(frame(), t0 + ms(2001), 2),
        Some(FaultChange {
            raised: 0,
            cleared: bus_faults::SILENT
        })
    );
    // A bus that only carries event telegrams (a beacon) may be quiet.
    let mut quiet = BusMonitor::new(false, ms(500), t0);
    assert_eq!(quiet.tick(t0 + ms(10_000)), None);
}

#[test]
fn an_interface_going_down_and_up_raises_and_clears_down_and_silent() {
    let t0 = Instant::now();
    let ms = Duration::from_millis;
    let mut m = BusMonitor::new(true, ms(500), t0);
    m.on_event(BusEvent::Opened, t0, 0);
    m.on_event(frame(), t0, 1);
    let c = m
        .on_event(BusEvent::ReadError, t0 + ms(10), 0)
        .expect("change");
    assert_eq!(c.raised, bus_faults::DOWN);
    m.on_event(BusEvent::Opened, t0 + ms(110), 0);
    m.on_event(BusEvent::ReadError, t0 + ms(120), 0);
    m.tick(t0 + ms(700));
    assert_eq!(m.faults(), bus_faults::DOWN | bus_faults::SILENT);
    m.on_event(BusEvent::Opened, t0 + ms(2000), 0);
    let c = m.on_event(frame(), t0 + ms(2100), 5).expect("change");
    assert_eq!(c.cleared, bus_faults::DOWN | bus_faults::SILENT);
    assert_eq!(m.faults(), 0);
    assert_eq!(m.counters.read_errors, 2);
    assert_eq!(m.counters.reopens, 2);
}

#[test]
fn controller_states_follow_the_error_frames() {
    let t0 = Instant::now();
    let mut m = BusMonitor::new(true, Duration::from_secs(1), t0);
    let err = |class: u32, ctrl: u8| {
        BusEvent::Error(ErrorFrame::from_parts(
            libc::CAN_ERR_FLAG | class,
            &[0, ctrl, 0, 0, 0, 0, 0, 0],
        ))
    };
    m.on_event(err(libc::CAN_ERR_CRTL, 0x04), t0, 0);
    assert_eq!(m.state(), bus_state::WARNING);
    assert_eq!(m.faults(), 0, "a warning is counted, not a fault");
    m.on_event(err(libc::CAN_ERR_CRTL, 0x20), t0, 0);
    assert_eq!(m.faults(), bus_faults::ERROR_PASSIVE);
    m.on_event(err(libc::CAN_ERR_BUSOFF, 0), t0, 0);
    assert_eq!(m.faults(), bus_faults::BUS_OFF);
    m.on_event(err(libc::CAN_ERR_RESTARTED, 0), t0, 0);
    assert_eq!(m.state(), bus_state::ACTIVE);
    m.on_event(err(libc::CAN_ERR_BUSOFF, 0), t0, 0);
    // Frames flowing again mean the controller is back on the bus.
    m.on_event(frame(), t0, 1);
    assert_eq!(m.faults(), 0);
    m.on_event(err(libc::CAN_ERR_CRTL, 0x01), t0, 0);
    m.on_event(err(libc::CAN_ERR_PROT | libc::CAN_ERR_ACK, 0), t0, 0);
    let c = &m.counters;
    assert_eq!(
        (
            c.error_frames,
            c.error_warning,
            c.error_passive,
            c.bus_off,
            c.restarts
        ),
        (7, 1, 1, 2, 1)
    );
    assert_eq!((c.controller_overflows, c.protocol_errors), (1, 1));
    assert_eq!(m.faults(), bus_faults::OVERFLOW);
    assert_eq!(
        m.snapshot_taken(t0).map(|c| c.cleared),
        Some(bus_faults::OVERFLOW)
    );
}

#[test]
fn kernel_drops_accumulate_across_reopened_sockets() {
    let t0 = Instant::now();
    let mut m = BusMonitor::new(true, Duration::from_secs(1), t0);
    let f = |d| BusEvent::Frame {
        fd: true,
        drops: Some(d),
    };
    m.on_event(BusEvent::Opened, t0, 0);
    m.on_event(f(0), t0, 1);
    m.on_event(f(0), t0, 2);
    assert_eq!(m.faults(), 0);
    m.on_event(f(7), t0, 3);
    assert_eq!(m.counters.kernel_drops, 7);
    assert_eq!(m.faults(), bus_faults::OVERFLOW);
    m.on_event(BusEvent::ReadError, t0, 0);
    m.on_event(BusEvent::Opened, t0, 0);
    m.on_event(f(2), t0, 4);
    assert_eq!(m.counters.kernel_drops, 9);
    assert_eq!(m.counters.fd_frames, 4);
}

#[test]
fn back_off_doubles_to_its_limit_and_resets() {
    let ms = Duration::from_millis;
    let mut b = Backoff::new(ms(100), ms(1000));
    let waits: Vec<Duration> = (0..6).map(|_| b.next_wait()).collect();
    assert_eq!(
        waits,
        vec![ms(100), ms(200), ms(400), ms(800), ms(1000), ms(1000)]
    );
    b.reset();
    assert_eq!(b.next_wait(), ms(100));
}
