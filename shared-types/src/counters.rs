//! What a driver and the service count about frames, as fixed-layout plain
//! data that a process keeps in a memory-mapped file (`--counters FILE`) so
//! the counts survive even `kill -9`: the chaos soak (`cargo xtask soak`)
//! reads them back, typed, to account for every frame.
//!
//! A counter file holds two slots and the index of the last complete one, so
//! a process killed while writing leaves the previous snapshot intact.
//!
//! ```
//! use ecofusion_types::counters::{CounterSlots, DriverCounters};
//! let mut f = CounterSlots::<DriverCounters>::default();
//! f.write(&DriverCounters { delivered: 3, ..Default::default() });
//! assert_eq!(f.read().delivered, 3);
//! let bytes = bytemuck::bytes_of(&f).to_vec();
//! assert_eq!(CounterSlots::<DriverCounters>::from_bytes(&bytes).unwrap().read().delivered, 3);
//! ```

use bytemuck::{Pod, Zeroable};
use serde::{Deserialize, Serialize};

/// Number of [`crate::wire`] frame drop reasons the service counts (the order of
/// `ecofusion_service::ingest::DropReason::ALL`).
pub const DROP_REASONS: usize = 7;

/// A driver's frame counts since it started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Pod, Zeroable, Serialize, Deserialize)]
#[repr(C)]
pub struct DriverCounters {
    /// Process id.
    pub pid: u32,
    /// [`crate::Sensor`] wire code.
    pub sensor: u32,
    /// Frames sent that reached at least one subscriber.
    pub delivered: u64,
    /// Frames sent while nobody subscribed (no service up).
    pub undelivered: u64,
    /// Frame periods passed.
    pub periods: u64,
    /// Periods gated (nothing measured).
    pub suppressed: u64,
    /// Frames read but not sent (did not decode or fit the geometry).
    pub skipped: u64,
}

/// The service's frame and cycle counts since it started, per sensor by
/// [`crate::Sensor::index`].
///
/// For every sensor: `received = accepted + Σ dropped`, and
/// `accepted = used + superseded + expired + held`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Pod, Zeroable, Serialize, Deserialize)]
#[repr(C)]
pub struct ServiceCounters {
    /// Process id.
    pub pid: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Cycles run.
    pub cycles: u64,
    /// Detection frames published.
    pub published: u64,
    /// Cycles whose pipeline failed (nothing published).
    pub pipeline_errors: u64,
    /// Cycles that came more than a period late.
    pub late_cycles: u64,
    /// Frames taken out of shared memory.
    pub received: [u64; 4],
    /// Frames that passed validation.
    pub accepted: [u64; 4],
    /// Accepted frames a cycle used.
    pub used: [u64; 4],
    /// Accepted frames replaced by a newer one before any cycle used them.
    pub superseded: [u64; 4],
    /// Accepted frames released unused when they grew too old (gated or
    /// unwanted sensors, a dead driver's last frame).
    pub expired: [u64; 4],
    /// Accepted frames held now, not yet used.
    pub held: [u64; 4],
    /// Frames a publisher sent that the service never saw, from the gaps in
    /// that publisher's sequence numbers (overwritten in a full queue).
    pub overflowed: [u64; 4],
    /// Frames dropped, per sensor and reason.
    pub dropped: [[u64; DROP_REASONS]; 4],
}

impl ServiceCounters {
    /// Frames of sensor index `i` dropped for any reason.
    pub fn dropped_total(&self, i: usize) -> u64 {
        self.dropped[i].iter().sum()
    }
}

/// Two snapshots of `T` and which one is complete: the layout of a counter file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(C)]
pub struct CounterSlots<T> {
    /// Completed writes; slot `generation % 2` holds the last complete snapshot.
    pub generation: u64,
    /// The two slots.
    pub slots: [T; 2],
}

// SAFETY: repr(C), u64 followed by two `T: Pod` whose size is a multiple of 8
// (both counter types are built from u64 pairs), so no padding.
unsafe impl<T: Pod> Zeroable for CounterSlots<T> {}
// SAFETY: as above.
unsafe impl<T: Pod> Pod for CounterSlots<T> {}

const _: () = assert!(core::mem::size_of::<DriverCounters>().is_multiple_of(8));
const _: () = assert!(core::mem::size_of::<ServiceCounters>().is_multiple_of(8));

impl<T: Pod> CounterSlots<T> {
    /// Writes `v` into the slot not holding the last snapshot, then makes it current.
    pub fn write(&mut self, v: &T) {
        let next = (self.generation.wrapping_add(1) % 2) as usize;
        self.slots[next] = *v;
        std::sync::atomic::fence(std::sync::atomic::Ordering::Release);
        self.generation = self.generation.wrapping_add(1);
    }

    /// The last complete snapshot.
    pub fn read(&self) -> T {
        self.slots[(self.generation % 2) as usize]
    }

    /// Parses a counter file's bytes; `None` when the length is wrong.
    pub fn from_bytes(b: &[u8]) -> Option<Self> {
        (b.len() == core::mem::size_of::<Self>()).then(|| bytemuck::pod_read_unaligned(b))
    }
}
