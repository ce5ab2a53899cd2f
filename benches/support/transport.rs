//! The transport bench's two legs, between the same two processes:
//!
//! * iceoryx2: the bench loans a `[u8]` sample of N bytes (static
//!   allocation, 8 MiB max), stamps the send time into its header, sends
//!   and notifies; the peer wakes on the event through a WaitSet, receives
//!   the sample (the bytes stay where the bench wrote them) and stamps the
//!   receive time.
//! * Unix domain socket (the copying baseline): the bench writes a 16-byte
//!   header (length, send time) and the N bytes; the peer reads them all
//!   into its own buffer and stamps the receive time.
//!
//! Either way the peer answers with the one-way latency (receive time minus
//! send time, both `CLOCK_MONOTONIC`, shared by the processes), which is what
//! the bench reports. Writing the frame is the producer's work in both
//! cases and is not timed.

use ecofusion_client::{ClientError, FramePublisher, FrameSubscriber, Ipc, Transport};
use ecofusion_types::monotonic_ns;
use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder};
use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::time::Duration;

/// Payload sizes of the bench.
pub const SIZES: [usize; 5] = [1 << 10, 64 << 10, 1 << 20, 4 << 20, 8 << 20];
/// The largest payload.
pub const MAX_LEN: usize = 8 << 20;

/// Ping service name (frames from the bench).
pub fn ping_service(t: &Transport) -> (String, String) {
    let s = format!("{}/bench/ping", t.namespace());
    (s.clone(), format!("{s}/event"))
}

/// Pong service name (latencies from the peer).
pub fn pong_service(t: &Transport) -> (String, String) {
    let s = format!("{}/bench/pong", t.namespace());
    (s.clone(), format!("{s}/event"))
}

/// Serves the iceoryx2 leg until a zero-length ping arrives.
pub fn peer_iceoryx(t: &Transport) -> Result<(), ClientError> {
    let node = t.node("bench-peer")?;
    let (ping, ping_ev) = ping_service(t);
    let (pong, pong_ev) = pong_service(t);
    let sub = FrameSubscriber::new(&node, &ping, &ping_ev)?;
    let back = FramePublisher::new(&node, &pong, &pong_ev, 8)?;
    let ws = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| ClientError::Iceoryx { op: "waitset".into(), detail: format!("{e:?}") })?;
    let _g = ws
        .attach_notification(sub.listener())
        .map_err(|e| ClientError::Iceoryx { op: "attach".into(), detail: format!("{e:?}") })?;
    loop {
        ws.wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, Duration::from_secs(30))
            .map_err(|e| ClientError::Iceoryx { op: "wait".into(), detail: format!("{e:?}") })?;
        sub.drain_events()?;
        while let Some(s) = sub.receive()? {
            let p = s.payload();
            // Touch the payload's ends: the bytes are there to read.
            let touched = p.first().copied().unwrap_or(0) ^ p.last().copied().unwrap_or(0);
            let latency = monotonic_ns().saturating_sub(s.user_header().capture_time_ns);
            if p.is_empty() {
                return Ok(());
            }
            let mut loan = back.loan(8)?;
            loan.payload_mut().copy_from_slice(&latency.to_le_bytes());
            loan.header_mut().reserved = touched as u32;
            loan.send()?;
        }
    }
}

/// Serves the socket leg on `stream` until it closes.
pub fn peer_socket(mut stream: UnixStream) -> std::io::Result<()> {
    let mut buf = vec![0u8; MAX_LEN];
    let mut head = [0u8; 16];
    loop {
        match stream.read_exact(&mut head) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(()),
            Err(e) => return Err(e),
        }
        let len = u64::from_le_bytes(head[..8].try_into().unwrap()) as usize;
        let sent = u64::from_le_bytes(head[8..].try_into().unwrap());
        if len > MAX_LEN {
            return Err(std::io::Error::other(format!("ping of {len} bytes exceeds {MAX_LEN}")));
        }
        stream.read_exact(&mut buf[..len])?;
        let latency = monotonic_ns().saturating_sub(sent);
        stream.write_all(&latency.to_le_bytes())?;
    }
}

/// The peer process: connects to the bench's socket at `socket` and serves
/// both legs concurrently.
pub fn run_peer(t: &Transport, socket: &Path) -> Result<(), String> {
    let stream = UnixStream::connect(socket).map_err(|e| format!("connect {}: {e}", socket.display()))?;
    let sock = std::thread::spawn(move || peer_socket(stream));
    peer_iceoryx(t).map_err(|e| e.to_string())?;
    sock.join().map_err(|_| "socket thread panicked".to_string())?.map_err(|e| e.to_string())
}

/// The bench side of the iceoryx2 leg.
pub struct IceoryxPing {
    ping: FramePublisher,
    pong: FrameSubscriber,
    _node: iceoryx2::node::Node<Ipc>,
}

impl IceoryxPing {
    /// Opens the ping and pong services.
    pub fn new(t: &Transport) -> Result<Self, ClientError> {
        let node = t.node("bench")?;
        let (ping, ping_ev) = ping_service(t);
        let (pong, pong_ev) = pong_service(t);
        let ping = FramePublisher::new(&node, &ping, &ping_ev, MAX_LEN)?;
        let pong = FrameSubscriber::new(&node, &pong, &pong_ev)?;
        Ok(Self { ping, pong, _node: node })
    }

    /// Sends one `len`-byte frame and returns the peer's one-way latency.
    pub fn once(&self, len: usize) -> Result<Duration, ClientError> {
        let mut loan = self.ping.loan(len)?;
        if len > 0 {
            let p = loan.payload_mut();
            p[0] = 1;
            p[len - 1] = 2;
        }
        loan.header_mut().capture_time_ns = monotonic_ns();
        loan.send()?;
        let reply = self
            .pong
            .receive_timeout(Duration::from_secs(10))?
            .ok_or_else(|| ClientError::Iceoryx { op: "bench pong".into(), detail: "no answer within 10 s".into() })?;
        Ok(Duration::from_nanos(u64::from_le_bytes(reply.payload()[..8].try_into().unwrap())))
    }

    /// Tells the peer to stop.
    pub fn stop(&self) -> Result<(), ClientError> {
        self.ping.loan(0)?.send().map(|_| ())
    }
}

/// Sends one `len`-byte ping over `s` (the frame in `frame` is already
/// written) and returns the peer's one-way latency.
pub fn socket_once(s: &mut UnixStream, frame: &[u8]) -> std::io::Result<Duration> {
    let mut head = [0u8; 16];
    head[..8].copy_from_slice(&(frame.len() as u64).to_le_bytes());
    head[8..].copy_from_slice(&monotonic_ns().to_le_bytes());
    s.write_all(&head)?;
    s.write_all(frame)?;
    let mut reply = [0u8; 8];
    s.read_exact(&mut reply)?;
    Ok(Duration::from_nanos(u64::from_le_bytes(reply)))
}
