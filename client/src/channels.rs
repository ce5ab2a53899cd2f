//! The one place every EcoFusion service is opened, so that all processes
//! agree on its quality of service (iceoryx2 refuses to open a service whose
//! settings differ from what the opener asks for).
//!
//! Memory is reserved for the worst case: a `[u8]` publisher's data segment
//! holds `max_subscribers x (buffer + borrowed) + history + loaned` samples of
//! its largest slice, so the frame services keep every count small.

use crate::transport::{Ipc, service_name};
use crate::{ClientError, iox};
use ecofusion_types::trace::TraceFrame;
use ecofusion_types::{ClockGatingAdvisory, DetectionFrame, DrivingContext, FrameHeader, SensorStatus};
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::{Alignment, ZeroCopySend};
use iceoryx2::service::port_factory::{event, publish_subscribe};
use std::fmt::Debug;

/// Subscribers a frame service admits: the service, one `echo`, one spare
/// (a recorder or a test).
pub const FRAME_MAX_SUBSCRIBERS: usize = 3;
/// Samples each frame subscriber queues (safe overflow drops the oldest).
pub const FRAME_BUFFER: usize = 2;
/// Samples each frame subscriber may hold at once (the service keeps the
/// newest frame of a sensor while receiving the next).
pub const FRAME_MAX_BORROWED: usize = 2;
/// Publishers per frame service: the driver, and a restarted driver before
/// the dead one is cleaned up.
pub const FRAME_MAX_PUBLISHERS: usize = 2;

/// Subscribers of the small message services (detections, advisory, context,
/// status): drivers, consumers, dashboards and tests.
pub const MESSAGE_MAX_SUBSCRIBERS: usize = 16;
/// Publishers of the small message services (one, plus a restarted one).
pub const MESSAGE_MAX_PUBLISHERS: usize = 2;
/// Queue depth of message subscribers.
pub const MESSAGE_BUFFER: usize = 4;

/// Port factory of a `[u8]` frame service.
pub type FrameService = publish_subscribe::PortFactory<Ipc, [u8], FrameHeader>;
/// Port factory of a fixed-size message service.
pub type MessageService<T> = publish_subscribe::PortFactory<Ipc, T, ()>;
/// Port factory of an event service.
pub type EventService = event::PortFactory<Ipc>;

/// Alignment of every frame payload: a consumer may view a lidar payload as
/// `[LidarPoint]` in place, and vector kernels get cache-line-aligned rows.
pub const FRAME_PAYLOAD_ALIGNMENT: Alignment = Alignment::ALIGN_64;

/// Opens (or creates) a `[u8]` frame service with a [`FrameHeader`] user
/// header, 64-byte payload alignment, safe overflow and the trimmed counts above.
pub fn open_frames(node: &Node<Ipc>, name: &str) -> Result<FrameService, ClientError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .payload_alignment(FRAME_PAYLOAD_ALIGNMENT)
        .enable_safe_overflow(true)
        .history_size(0)
        .subscriber_max_buffer_size(FRAME_BUFFER)
        .subscriber_max_borrowed_samples(FRAME_MAX_BORROWED)
        .max_subscribers(FRAME_MAX_SUBSCRIBERS)
        .max_publishers(FRAME_MAX_PUBLISHERS)
        .open_or_create()
        .map_err(iox(format!("open frame service `{name}`")))
}

/// Opens (or creates) an event service.
pub fn open_event(node: &Node<Ipc>, name: &str) -> Result<EventService, ClientError> {
    node.service_builder(&service_name(name)?)
        .event()
        .open_or_create()
        .map_err(iox(format!("open event service `{name}`")))
}

/// Opens (or creates) a message service with history `history` (1 for the
/// advisory, context and status, so a late subscriber gets the current value).
pub fn open_messages<T: Debug + ZeroCopySend + 'static>(
    node: &Node<Ipc>,
    name: &str,
    history: usize,
) -> Result<MessageService<T>, ClientError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .enable_safe_overflow(true)
        .history_size(history)
        .subscriber_max_buffer_size(MESSAGE_BUFFER)
        .subscriber_max_borrowed_samples(2)
        .max_subscribers(MESSAGE_MAX_SUBSCRIBERS)
        .max_publishers(MESSAGE_MAX_PUBLISHERS)
        .open_or_create()
        .map_err(iox(format!("open service `{name}`")))
}

/// The history each message type's service keeps.
pub trait MessageKind: Debug + Copy + ZeroCopySend + 'static {
    /// History depth of the service.
    const HISTORY: usize;
    /// What the message is, for errors and logs.
    const WHAT: &'static str;
}

impl MessageKind for DetectionFrame {
    const HISTORY: usize = 1;
    const WHAT: &'static str = "detections";
}
impl MessageKind for ClockGatingAdvisory {
    const HISTORY: usize = 1;
    const WHAT: &'static str = "advisory";
}
impl MessageKind for DrivingContext {
    const HISTORY: usize = 1;
    const WHAT: &'static str = "context";
}
impl MessageKind for SensorStatus {
    const HISTORY: usize = 1;
    const WHAT: &'static str = "status";
}
impl MessageKind for TraceFrame {
    const HISTORY: usize = 1;
    const WHAT: &'static str = "trace";
}

/// Creates a notifier on `events`.
pub(crate) fn notifier(events: &EventService, what: &str) -> Result<Notifier<Ipc>, ClientError> {
    events.notifier_builder().create().map_err(iox(format!("create notifier for {what}")))
}

/// Creates a listener on `events`.
pub(crate) fn listener(events: &EventService, what: &str) -> Result<Listener<Ipc>, ClientError> {
    events.listener_builder().create().map_err(iox(format!("create listener for {what}")))
}
