//! `[u8]` frame channels: a publisher that loans a sample for the producer to
//! write into, and a subscriber that hands out the samples themselves (the
//! bytes stay in shared memory until the sample is dropped).

use crate::channels::{self, FrameService};
use crate::transport::Ipc;
use crate::{ClientError, iox};
use ecofusion_types::{FrameHeader, monotonic_ns};
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::AllocationStrategy;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use std::cell::Cell;
use std::mem::MaybeUninit;

/// A received frame: header and payload inside the shared-memory sample.
/// `sample.user_header()` is the [`FrameHeader`], `sample.payload()` the bytes.
pub type FrameSample = Sample<Ipc, [u8], FrameHeader>;

/// Publishes frames of at most `max_len` bytes on one `[u8]` service, with a
/// static allocation (a loan above `max_len` is refused, never reallocated)
/// and a notification after each send.
///
/// ```no_run
/// use ecofusion_client::{FramePublisher, Transport};
/// use ecofusion_types::{FrameHeader, Sensor};
/// let t = Transport::from_env(None);
/// let node = t.node("raw")?;
/// let names = t.names();
/// let p = FramePublisher::new(&node, &names.frames(Sensor::Radar), &names.frame_events(Sensor::Radar), 1152 * 1152)?;
/// let mut loan = p.loan(1152 * 1152)?;
/// loan.payload_mut().fill(7);
/// *loan.header_mut() = FrameHeader::image(Sensor::Radar, loan.header().sequence, loan.header().capture_time_ns, 1152, 1152);
/// loan.send()?;
/// # Ok::<(), ecofusion_client::ClientError>(())
/// ```
pub struct FramePublisher {
    publisher: Publisher<Ipc, [u8], FrameHeader>,
    notifier: Notifier<Ipc>,
    max_len: usize,
    next_sequence: Cell<u64>,
    service_name: String,
    _service: FrameService,
    _events: channels::EventService,
}

impl std::fmt::Debug for FramePublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FramePublisher").field("service", &self.service_name).field("max_len", &self.max_len).finish()
    }
}

impl FramePublisher {
    /// Opens `service` (and its event service `events`) for frames of at most `max_len` bytes.
    pub fn new(node: &Node<Ipc>, service: &str, events: &str, max_len: usize) -> Result<Self, ClientError> {
        let svc = channels::open_frames(node, service)?;
        let ev = channels::open_event(node, events)?;
        let publisher = svc
            .publisher_builder()
            .initial_max_slice_len(max_len)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(iox(format!("create frame publisher on `{service}`")))?;
        let notifier = channels::notifier(&ev, service)?;
        Ok(Self {
            publisher,
            notifier,
            max_len,
            next_sequence: Cell::new(1),
            service_name: service.to_owned(),
            _service: svc,
            _events: ev,
        })
    }

    /// The largest payload a loan may have.
    pub fn max_len(&self) -> usize {
        self.max_len
    }

    /// The sequence number the next loan's header starts with.
    pub fn next_sequence(&self) -> u64 {
        self.next_sequence.get()
    }

    /// Loans a sample of exactly `len` payload bytes. Its header starts as
    /// the default with `sequence` (the next number) and `capture_time_ns`
    /// (now) filled in; the producer sets the rest.
    pub fn loan(&self, len: usize) -> Result<FrameLoan<'_>, ClientError> {
        if len > self.max_len {
            return Err(ClientError::FrameTooLarge { service: self.service_name.clone(), len, max: self.max_len });
        }
        let mut sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(iox(format!("loan {len} bytes on `{}`", self.service_name)))?;
        let h = sample.user_header_mut();
        *h = FrameHeader { sequence: self.next_sequence.get(), capture_time_ns: monotonic_ns(), ..Default::default() };
        Ok(FrameLoan { sample, owner: self })
    }
}

/// A loaned, not yet sent frame sample. Write the payload in place with
/// [`FrameLoan::payload_mut`], set the header, then [`FrameLoan::send`].
/// Dropping it without sending returns the sample.
pub struct FrameLoan<'p> {
    sample: SampleMutUninit<Ipc, [MaybeUninit<u8>], FrameHeader>,
    owner: &'p FramePublisher,
}

impl std::fmt::Debug for FrameLoan<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameLoan").field("header", self.sample.user_header()).finish()
    }
}

impl FrameLoan<'_> {
    /// The header as it will be sent.
    pub fn header(&self) -> &FrameHeader {
        self.sample.user_header()
    }

    /// The header, to fill in.
    pub fn header_mut(&mut self) -> &mut FrameHeader {
        self.sample.user_header_mut()
    }

    /// The payload bytes, in shared memory.
    ///
    /// They hold whatever an earlier frame left there (samples are recycled;
    /// fresh pages of the shared-memory segment are zero-filled by the
    /// kernel), so a producer must write every byte; no memset is done here,
    /// which keeps a loan O(1) in the frame size.
    pub fn payload_mut(&mut self) -> &mut [u8] {
        let p = self.sample.payload_mut();
        // SAFETY: the slice lies in a shared-memory segment mapped with mmap:
        // the kernel zero-fills its pages and it is only ever written with
        // plain bytes, so every byte holds a valid `u8`. `MaybeUninit<u8>`
        // and `u8` have the same layout.
        unsafe { std::slice::from_raw_parts_mut(p.as_mut_ptr().cast::<u8>(), p.len()) }
    }

    /// Address range of the payload, for zero-copy checks.
    pub fn payload_range(&self) -> std::ops::Range<usize> {
        let p = self.sample.payload();
        let start = p.as_ptr() as usize;
        start..start + p.len()
    }

    /// Sends the sample, then notifies the frame event service. Returns the
    /// header's sequence number. The publisher's next sequence becomes one
    /// above the sent one.
    pub fn send(self) -> Result<u64, ClientError> {
        self.send_counted().map(|(seq, _)| seq)
    }

    /// As [`FrameLoan::send`], also returning how many subscribers the frame
    /// reached (0: nobody was subscribed, such as no service being up).
    pub fn send_counted(self) -> Result<(u64, usize), ClientError> {
        let seq = self.sample.user_header().sequence;
        // SAFETY: see `payload_mut`: every byte of shared memory is a valid u8.
        let sample = unsafe { self.sample.assume_init() };
        let reached = sample.send().map_err(iox(format!("send frame on `{}`", self.owner.service_name)))?;
        self.owner.next_sequence.set(seq.wrapping_add(1));
        self.owner.notifier.notify().map_err(iox(format!("notify `{}`", self.owner.service_name)))?;
        Ok((seq, reached))
    }
}

/// Receives the frames of one `[u8]` service; the event listener tells when
/// new ones arrived (attach it to a WaitSet).
///
/// ```no_run
/// use ecofusion_client::{FrameSubscriber, Transport};
/// use ecofusion_types::Sensor;
/// use std::time::Duration;
/// let t = Transport::from_env(None);
/// let node = t.node("frames-viewer")?;
/// let names = t.names();
/// let sub = FrameSubscriber::new(&node, &names.frames(Sensor::Radar), &names.frame_events(Sensor::Radar))?;
/// if let Some(frame) = sub.receive_timeout(Duration::from_secs(1))? {
///     println!("{:?} {} bytes", frame.user_header(), frame.payload().len());
/// }
/// # Ok::<(), ecofusion_client::ClientError>(())
/// ```
pub struct FrameSubscriber {
    subscriber: Subscriber<Ipc, [u8], FrameHeader>,
    listener: Listener<Ipc>,
    service_name: String,
    _service: FrameService,
    _events: channels::EventService,
}

impl std::fmt::Debug for FrameSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameSubscriber").field("service", &self.service_name).finish()
    }
}

impl FrameSubscriber {
    /// Opens `service` and its event service `events`.
    pub fn new(node: &Node<Ipc>, service: &str, events: &str) -> Result<Self, ClientError> {
        let svc = channels::open_frames(node, service)?;
        let ev = channels::open_event(node, events)?;
        let subscriber = svc
            .subscriber_builder()
            .buffer_size(channels::FRAME_BUFFER)
            .create()
            .map_err(iox(format!("create frame subscriber on `{service}`")))?;
        let listener = channels::listener(&ev, service)?;
        Ok(Self { subscriber, listener, service_name: service.to_owned(), _service: svc, _events: ev })
    }

    /// The next queued frame, without waiting.
    pub fn receive(&self) -> Result<Option<FrameSample>, ClientError> {
        self.subscriber.receive().map_err(iox(format!("receive on `{}`", self.service_name)))
    }

    /// The next frame, waiting at most `timeout` on the event service.
    pub fn receive_timeout(&self, timeout: std::time::Duration) -> Result<Option<FrameSample>, ClientError> {
        let end = std::time::Instant::now() + timeout;
        loop {
            self.drain_events()?;
            if let Some(s) = self.receive()? {
                return Ok(Some(s));
            }
            let left = end.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            let ws = crate::transport::waitset()?;
            let _g = ws.attach_notification(&self.listener).map_err(iox("attach frame listener"))?;
            ws.wait_and_process_once_with_timeout(|_| iceoryx2::prelude::CallbackProgression::Stop, left)
                .map_err(iox("wait for frame"))?;
        }
    }

    /// The listener of the paired event service.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// Consumes pending notifications.
    pub fn drain_events(&self) -> Result<(), ClientError> {
        self.listener.try_wait(|_| {}).map_err(iox(format!("drain events of `{}`", self.service_name)))?;
        Ok(())
    }

    /// The service name.
    pub fn service_name(&self) -> &str {
        &self.service_name
    }
}
