//! The API EcoFusion processes link (docs/design.md §3).
//!
//! * Driver processes use [`SensorPublisher`]: it loans a shared-memory
//!   sample sized to the sensor's largest frame, lets the driver decode into
//!   it, sends and notifies, follows the clock-gating advisory and its lease,
//!   and publishes [`ecofusion_types::SensorStatus`] with energy accounting.
//! * Consumers use [`DetectionSubscriber`] and [`AdvisorySubscriber`] (and
//!   [`ContextSubscriber`], [`StatusSubscriber`]): blocking receive with a
//!   timeout through a WaitSet and the paired event service.
//! * The service uses [`FrameSubscriber`] and the publishers.
//! * `record` (feature `mcap`) records a running system to an MCAP file
//!   for Foxglove; `ecofusion record` is its command line.
//!
//! Every process of one system uses the same [`Transport`] (namespace plus
//! iceoryx2 prefix and root); [`Transport::from_env`] reads them from the
//! environment so tests can isolate systems. All nodes and WaitSets disable
//! iceoryx2's signal handling: shutdown is the caller's business.
//!
//! ```no_run
//! use ecofusion_client::{AdvisorySubscriber, Transport};
//! use std::time::Duration;
//! let t = Transport::from_env(Some("ecofusion"));
//! let node = t.node("watcher")?;
//! let adv = AdvisorySubscriber::new(&node, &t.names(), None)?;
//! if let Some(a) = adv.receive(Duration::from_secs(1))? {
//!     println!("gated: {:#b}", a.gated);
//! }
//! # Ok::<(), ecofusion_client::ClientError>(())
//! ```

pub mod channels;
pub mod counters;
pub mod frames;
pub mod messages;
#[cfg(feature = "mcap")]
pub mod record;
pub mod sensor;
pub mod transport;

pub use counters::{CounterFile, read_counters};
pub use frames::{FrameLoan, FramePublisher, FrameSample, FrameSubscriber};
pub use messages::{
    AdvisoryPublisher, AdvisorySubscriber, ContextPublisher, ContextSubscriber, DetectionPublisher,
    DetectionSubscriber, MessagePublisher, StatusPublisher, StatusSubscriber, Subscription, Topic, TracePublisher,
    TraceSubscriber,
};
pub use sensor::{EnergyMeter, MeasureDecision, SensorPublisher};
pub use transport::{ACCESS_ENV, Ipc, NAMESPACE_ENV, PREFIX_ENV, ROOT_ENV, SegmentAccess, Transport};

/// What can go wrong talking to the shared-memory bus.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// A name (prefix, root path, node or service name) iceoryx2 rejects.
    #[error("invalid {what} `{value}`: {reason}")]
    InvalidName {
        /// Which name.
        what: &'static str,
        /// The value given.
        value: String,
        /// iceoryx2's reason.
        reason: String,
    },
    /// An iceoryx2 operation failed.
    #[error("iceoryx2: {op} failed: {detail}")]
    Iceoryx {
        /// What was attempted, naming the service.
        op: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// A loan larger than the service's static allocation.
    #[error("frame of {len} bytes exceeds the {max}-byte allocation of `{service}`")]
    FrameTooLarge {
        /// The service.
        service: String,
        /// Requested length.
        len: usize,
        /// Largest allowed.
        max: usize,
    },
    /// A shared-memory file of this system that another user owns or that
    /// could not be made owner-only (see [`SegmentAccess`]).
    #[error("{}: {why}", path.display())]
    Segment {
        /// The file under `/dev/shm`.
        path: std::path::PathBuf,
        /// What is wrong with it.
        why: String,
    },
    /// A counter file that could not be created, mapped or read.
    #[error("counter file {}: {why}", path.display())]
    Counters {
        /// The file.
        path: std::path::PathBuf,
        /// What failed.
        why: String,
    },
    /// A per-sensor topic opened without naming the sensor.
    #[error("the {what} topic is per sensor: name the sensor")]
    SensorRequired {
        /// The topic.
        what: &'static str,
    },
}

/// Maps an iceoryx2 error into [`ClientError::Iceoryx`] naming the operation.
pub(crate) fn iox<E: std::fmt::Debug>(op: impl Into<String>) -> impl FnOnce(E) -> ClientError {
    let op = op.into();
    move |e| ClientError::Iceoryx { op, detail: format!("{e:?}") }
}
