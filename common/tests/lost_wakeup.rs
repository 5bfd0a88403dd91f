//! The lost wake-up of iceoryx2 0.10's event, and how `iox::wait_for_event` avoids it.
//!
//! The event is a Unix datagram plus a notification state in shared memory; a notifier
//! sends its datagram only when the state is not already "notified". When a notify lands
//! inside a listener's drain, the drain can read the datagram and leave the state
//! "notified": the descriptor is then silent and later notifies are skipped. The test
//! makes that state without a race: it notifies, then reads the datagram off the
//! listener's socket itself, as the racing drain did.

use std::time::{Duration, Instant};

use afsmc_common::iox::{self, ServiceKind, Wake};
use afsmc_common::wire::{PlantState, WIRE_VERSION};
use iceoryx2::prelude::*;

fn names(what: &str) -> (String, String) {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let base = format!(
        "afsmc-test/lost-wakeup-{what}-{}-{nanos}",
        std::process::id()
    );
    (format!("{base}/state"), format!("{base}/event"))
}

/// Reads whatever datagram is on the listener's socket, bypassing iceoryx2.
fn steal_datagram(listener: &iceoryx2::port::listener::Listener<ipc::Service>) -> bool {
    // SAFETY: the descriptor stays owned by `listener`; a non-blocking recv of at most
    // the buffer's length into a valid buffer.
    let fd = unsafe { listener.file_descriptor().native_handle() };
    let mut buf = [0u8; 64];
    let n = unsafe { libc::recv(fd, buf.as_mut_ptr().cast(), buf.len(), libc::MSG_DONTWAIT) };
    n > 0
}

/// Whether the bare descriptor becomes readable within `timeout` (what a wait that
/// polls it without draining first sees).
fn bare_poll(listener: &iceoryx2::port::listener::Listener<ipc::Service>, timeout_ms: i32) -> bool {
    // SAFETY: as above; one valid pollfd.
    let fd = unsafe { listener.file_descriptor().native_handle() };
    let mut pfd = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    unsafe { libc::poll(&mut pfd, 1, timeout_ms) > 0 }
}

#[test]
fn a_notification_whose_datagram_was_read_in_a_drain_does_not_silence_the_wait() {
    let (_, event) = names("silence");
    let node = iox::create_node("lost-wakeup-test").unwrap();
    let (_s1, notifier) = iox::open_notifier(&node, &event).unwrap();
    let (_s2, listener) = iox::open_listener(&node, &event).unwrap();

    // The state a racing drain leaves: "notified", its datagram read.
    iox::notify(&notifier, &event).unwrap();
    assert!(steal_datagram(&listener), "the notify sent a datagram");
    // The trap: the next notify is skipped, and the bare descriptor stays silent.
    iox::notify(&notifier, &event).unwrap();
    assert!(
        !bare_poll(&listener, 20),
        "iceoryx2 sent a datagram while its state said notified: the trap this test \
         guards against is gone (re-read iox::wait_for_event)"
    );
    // wait_for_event takes the pending notifications in first and returns at once.
    let start = Instant::now();
    assert_eq!(
        iox::wait_for_event(&listener, Duration::from_secs(5), || false),
        Wake::Event
    );
    assert!(start.elapsed() < Duration::from_secs(5), "it did not block");
    // The state is clear again: the next notify makes the descriptor readable.
    assert_eq!(
        iox::wait_for_event(&listener, Duration::from_millis(1), || false),
        Wake::Timeout
    );
    iox::notify(&notifier, &event).unwrap();
    assert!(
        bare_poll(&listener, 5_000),
        "a notify after the drain sent its datagram"
    );
    assert_eq!(
        iox::wait_for_event(&listener, Duration::from_secs(5), || false),
        Wake::Event
    );
}

#[test]
fn a_sample_already_there_is_not_waited_for() {
    let (state, event) = names("ready");
    let node = iox::create_node("lost-wakeup-test-ready").unwrap();
    let (_p, publisher) =
        iox::open_publisher::<PlantState>(&node, &state, ServiceKind::Sample).unwrap();
    let (_s, subscriber) =
        iox::open_subscriber::<PlantState>(&node, &state, ServiceKind::Sample).unwrap();
    let (_e, listener) = iox::open_listener(&node, &event).unwrap();
    let sample = PlantState {
        epoch: 1,
        seq: 0,
        period_ns: 1_000_000,
        publish_ns: 0,
        t_s: 0.0,
        x1_rad: 0.0,
        x2_rad_s: 0.0,
        x3_m: f64::NAN,
        x4_m_s: f64::NAN,
        flags: 0,
        wire_version: WIRE_VERSION,
    };
    // A sample whose notification was taken in (here: never sent) is found, not slept on.
    iox::send(&publisher, sample, &state).unwrap();
    let ready = || subscriber.has_samples().unwrap_or(false);
    let start = Instant::now();
    assert_eq!(
        iox::wait_for_event(&listener, Duration::from_secs(5), ready),
        Wake::Event
    );
    assert!(start.elapsed() < Duration::from_secs(5));
    assert!(iox::receive(&subscriber, &state).unwrap().is_some());
    assert_eq!(
        iox::wait_for_event(&listener, Duration::from_millis(1), ready),
        Wake::Timeout
    );
}
