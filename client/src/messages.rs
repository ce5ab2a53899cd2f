//! Fixed-size message services: detections, advisory, context, status.
//!
//! A [`MessagePublisher`] sends a copy of a small `#[repr(C)]` message and
//! notifies the paired event service; a [`Subscription`] receives with a
//! timeout by waiting on that event through a WaitSet (no busy polling).

use crate::channels::{self, MessageKind};
use crate::transport::{Ipc, waitset};
use crate::{ClientError, iox};
use ecofusion_types::trace::TraceFrame;
use ecofusion_types::{ClockGatingAdvisory, DetectionFrame, DrivingContext, Sensor, SensorStatus, ServiceNames};
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::CallbackProgression;
use std::time::{Duration, Instant};

/// Subscribes to `{ns}/detections`.
pub type DetectionSubscriber = Subscription<DetectionFrame>;
/// Subscribes to `{ns}/advisory`.
pub type AdvisorySubscriber = Subscription<ClockGatingAdvisory>;
/// Subscribes to `{ns}/context`.
pub type ContextSubscriber = Subscription<DrivingContext>;
/// Subscribes to one sensor's `{ns}/sensor/{sensor}/status`.
pub type StatusSubscriber = Subscription<SensorStatus>;
/// Publishes `{ns}/detections`.
pub type DetectionPublisher = MessagePublisher<DetectionFrame>;
/// Publishes `{ns}/advisory`.
pub type AdvisoryPublisher = MessagePublisher<ClockGatingAdvisory>;
/// Publishes `{ns}/context`.
pub type ContextPublisher = MessagePublisher<DrivingContext>;
/// Publishes one sensor's status.
pub type StatusPublisher = MessagePublisher<SensorStatus>;
/// Subscribes to `{ns}/trace`: the service's per-cycle [`TraceFrame`].
pub type TraceSubscriber = Subscription<TraceFrame>;
/// Publishes `{ns}/trace`.
pub type TracePublisher = MessagePublisher<TraceFrame>;

/// Which service of a system a message type travels on.
pub trait Topic: MessageKind {
    /// The `(service, event service)` names, for the sensor when the topic
    /// is per sensor (status); `None` picks nothing for system-wide topics.
    fn service_names(names: &ServiceNames, sensor: Option<Sensor>) -> Result<(String, String), ClientError>;
}

impl Topic for DetectionFrame {
    fn service_names(n: &ServiceNames, _: Option<Sensor>) -> Result<(String, String), ClientError> {
        Ok((n.detections(), n.detection_events()))
    }
}
impl Topic for ClockGatingAdvisory {
    fn service_names(n: &ServiceNames, _: Option<Sensor>) -> Result<(String, String), ClientError> {
        Ok((n.advisory(), n.advisory_events()))
    }
}
impl Topic for DrivingContext {
    fn service_names(n: &ServiceNames, _: Option<Sensor>) -> Result<(String, String), ClientError> {
        Ok((n.context(), n.context_events()))
    }
}
impl Topic for TraceFrame {
    fn service_names(n: &ServiceNames, _: Option<Sensor>) -> Result<(String, String), ClientError> {
        Ok((n.trace(), n.trace_events()))
    }
}
impl Topic for SensorStatus {
    fn service_names(n: &ServiceNames, s: Option<Sensor>) -> Result<(String, String), ClientError> {
        let s = s.ok_or(ClientError::SensorRequired { what: "status" })?;
        let svc = n.status(s);
        let ev = format!("{svc}/event");
        Ok((svc, ev))
    }
}

/// Publishes one message type and notifies its event service after each send.
///
/// ```no_run
/// use ecofusion_client::{AdvisoryPublisher, Transport};
/// use ecofusion_types::ClockGatingAdvisory;
/// let t = Transport::from_env(None);
/// let node = t.node("advisor")?;
/// let p = AdvisoryPublisher::new(&node, &t.names(), None)?;
/// p.publish(&ClockGatingAdvisory::default())?;
/// # Ok::<(), ecofusion_client::ClientError>(())
/// ```
pub struct MessagePublisher<T: Topic> {
    publisher: Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    _service: channels::MessageService<T>,
    _events: channels::EventService,
}

impl<T: Topic> std::fmt::Debug for MessagePublisher<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MessagePublisher").field("topic", &T::WHAT).finish()
    }
}

impl<T: Topic> MessagePublisher<T> {
    /// Opens the topic's services on `node` (`sensor` for per-sensor topics).
    pub fn new(node: &Node<Ipc>, names: &ServiceNames, sensor: Option<Sensor>) -> Result<Self, ClientError> {
        let (svc, ev) = T::service_names(names, sensor)?;
        let service = channels::open_messages::<T>(node, &svc, T::HISTORY)?;
        let events = channels::open_event(node, &ev)?;
        let publisher = service
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(iox(format!("create {} publisher on `{svc}`", T::WHAT)))?;
        let notifier = channels::notifier(&events, T::WHAT)?;
        Ok(Self { publisher, notifier, _service: service, _events: events })
    }

    /// Sends a copy of `msg` and wakes the subscribers.
    pub fn publish(&self, msg: &T) -> Result<(), ClientError> {
        self.publisher.send_copy(*msg).map_err(iox(format!("send {}", T::WHAT)))?;
        self.notifier.notify().map_err(iox(format!("notify {}", T::WHAT)))?;
        Ok(())
    }

    /// Connects subscribers that appeared since the last send, delivering the
    /// history sample to them (iceoryx2 has no background thread doing it).
    pub fn update_connections(&self) -> Result<(), ClientError> {
        self.publisher.update_connections().map_err(iox(format!("update {} connections", T::WHAT)))
    }
}

/// Receives one message type, blocking with a timeout on its event service.
///
/// ```no_run
/// use ecofusion_client::{DetectionSubscriber, Transport};
/// use std::time::Duration;
/// let t = Transport::from_env(None);
/// let node = t.node("viewer")?;
/// let sub = DetectionSubscriber::new(&node, &t.names(), None)?;
/// if let Some(frame) = sub.receive(Duration::from_millis(500))? {
///     println!("cycle {}: {} boxes", frame.cycle, frame.detections().len());
/// }
/// # Ok::<(), ecofusion_client::ClientError>(())
/// ```
pub struct Subscription<T: Topic> {
    subscriber: Subscriber<Ipc, T, ()>,
    listener: Listener<Ipc>,
    _service: channels::MessageService<T>,
    _events: channels::EventService,
}

impl<T: Topic> std::fmt::Debug for Subscription<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Subscription").field("topic", &T::WHAT).finish()
    }
}

impl<T: Topic> Subscription<T> {
    /// Opens the topic's services on `node` (`sensor` for per-sensor topics).
    pub fn new(node: &Node<Ipc>, names: &ServiceNames, sensor: Option<Sensor>) -> Result<Self, ClientError> {
        let (svc, ev) = T::service_names(names, sensor)?;
        let service = channels::open_messages::<T>(node, &svc, T::HISTORY)?;
        let events = channels::open_event(node, &ev)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(channels::MESSAGE_BUFFER)
            .create()
            .map_err(iox(format!("create {} subscriber on `{svc}`", T::WHAT)))?;
        let listener = channels::listener(&events, T::WHAT)?;
        Ok(Self { subscriber, listener, _service: service, _events: events })
    }

    /// The next queued message, without waiting.
    pub fn try_receive(&self) -> Result<Option<T>, ClientError> {
        Ok(self.subscriber.receive().map_err(iox(format!("receive {}", T::WHAT)))?.map(|s| *s.payload()))
    }

    /// Drains the queue and returns the newest message, without waiting.
    pub fn try_latest(&self) -> Result<Option<T>, ClientError> {
        let mut last = None;
        while let Some(m) = self.try_receive()? {
            last = Some(m);
        }
        Ok(last)
    }

    /// The next message, waiting at most `timeout`; `None` when none came.
    pub fn receive(&self, timeout: Duration) -> Result<Option<T>, ClientError> {
        let end = Instant::now() + timeout;
        loop {
            self.drain_events()?;
            if let Some(m) = self.try_receive()? {
                return Ok(Some(m));
            }
            let left = end.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            self.wait_event(left)?;
        }
    }

    /// Waits at most `timeout` for a message, then returns the newest queued one.
    pub fn latest(&self, timeout: Duration) -> Result<Option<T>, ClientError> {
        match self.receive(timeout)? {
            None => Ok(None),
            Some(first) => Ok(Some(self.try_latest()?.unwrap_or(first))),
        }
    }

    /// The listener of the paired event service, to attach to a caller's WaitSet.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// Consumes pending event notifications (after a WaitSet wake-up).
    pub fn drain_events(&self) -> Result<(), ClientError> {
        self.listener.try_wait(|_| {}).map_err(iox(format!("drain {} events", T::WHAT)))?;
        Ok(())
    }

    fn wait_event(&self, timeout: Duration) -> Result<(), ClientError> {
        let ws = waitset()?;
        let _guard = ws.attach_notification(&self.listener).map_err(iox("attach listener"))?;
        ws.wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, timeout)
            .map_err(iox(format!("wait for {}", T::WHAT)))?;
        Ok(())
    }
}
