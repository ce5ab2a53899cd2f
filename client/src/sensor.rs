//! The driver side of one sensor: frames out, advisory in, status out.

use crate::ClientError;
use crate::counters::CounterFile;
use crate::frames::{FrameLoan, FramePublisher};
use crate::messages::{AdvisorySubscriber, StatusPublisher};
use crate::transport::{Ipc, Transport};
use ecofusion_types::counters::DriverCounters;
use ecofusion_types::{ClockGatingAdvisory, Sensor, SensorStatus, monotonic_ns};
use iceoryx2::node::Node;

/// Energy and frame accounting of one sensor (docs/design.md §6): each frame
/// period costs `(P_meas + P_motor) / f` when measuring and `P_motor / f`
/// when gated.
///
/// ```
/// use ecofusion_client::EnergyMeter;
/// use ecofusion_types::Sensor;
/// let mut m = EnergyMeter::new(Sensor::Radar);
/// m.period(true);   // 21.6 W + 2.4 W over 0.25 s
/// m.period(false);  // motor only
/// assert!((m.measuring_energy_j() - 5.4).abs() < 1e-9);
/// assert!((m.motor_energy_j() - 1.2).abs() < 1e-9);
/// assert_eq!(m.frames_suppressed(), 1);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct EnergyMeter {
    sensor: Sensor,
    periods_measured: u64,
    frames_suppressed: u64,
    measuring_j: f64,
    motor_j: f64,
}

impl EnergyMeter {
    /// A meter at zero.
    pub fn new(sensor: Sensor) -> Self {
        Self { sensor, periods_measured: 0, frames_suppressed: 0, measuring_j: 0.0, motor_j: 0.0 }
    }

    /// Accounts one frame period, measuring or gated.
    pub fn period(&mut self, measured: bool) {
        let f = self.sensor.rate_hz();
        self.motor_j += self.sensor.motor_power_w() / f;
        if measured {
            self.measuring_j += self.sensor.measuring_power_w() / f;
            self.periods_measured += 1;
        } else {
            self.frames_suppressed += 1;
        }
    }

    /// Energy spent measuring, joules.
    pub fn measuring_energy_j(&self) -> f64 {
        self.measuring_j
    }
    /// Energy spent by the motor, joules.
    pub fn motor_energy_j(&self) -> f64 {
        self.motor_j
    }
    /// Periods the sensor was gated.
    pub fn frames_suppressed(&self) -> u64 {
        self.frames_suppressed
    }
    /// Periods the sensor measured.
    pub fn periods_measured(&self) -> u64 {
        self.periods_measured
    }
}

/// Why a sensor measures or not at some moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeasureDecision {
    /// No advisory seen yet: measure.
    NoAdvisory,
    /// The advisory in force does not gate this sensor (or it cannot be gated).
    NotGated,
    /// The advisory gates it, but its lease has run out: measure.
    LeaseExpired,
    /// Gated by a live advisory: do not measure.
    Gated,
}

impl MeasureDecision {
    /// What a driver of `sensor` does at `now_ns` given the last advisory it
    /// read (`None`: none yet). Any advisory a peer can write is handled: a
    /// camera is never gated, unknown bits name no sensor, a lease that
    /// overflows saturates.
    ///
    /// ```
    /// use ecofusion_client::MeasureDecision;
    /// use ecofusion_types::{ClockGatingAdvisory, Sensor, SensorSet};
    /// let a = ClockGatingAdvisory { issued_ns: 100, lease_ns: 50, gated: SensorSet::ALL.bits(), ..Default::default() };
    /// assert_eq!(MeasureDecision::from_advisory(Sensor::Radar, Some(&a), 120), MeasureDecision::Gated);
    /// assert_eq!(MeasureDecision::from_advisory(Sensor::Radar, Some(&a), 150), MeasureDecision::LeaseExpired);
    /// assert_eq!(MeasureDecision::from_advisory(Sensor::CameraLeft, Some(&a), 120), MeasureDecision::NotGated);
    /// assert_eq!(MeasureDecision::from_advisory(Sensor::Radar, None, 120), MeasureDecision::NoAdvisory);
    /// ```
    pub fn from_advisory(sensor: Sensor, advisory: Option<&ClockGatingAdvisory>, now_ns: u64) -> Self {
        match advisory {
            None => MeasureDecision::NoAdvisory,
            Some(a) if !sensor.gateable() || !a.gated_set().contains(sensor) => MeasureDecision::NotGated,
            Some(a) if now_ns >= a.expires_ns() => MeasureDecision::LeaseExpired,
            Some(_) => MeasureDecision::Gated,
        }
    }

    /// Whether the sensor should measure.
    pub fn measure(self) -> bool {
        !matches!(self, MeasureDecision::Gated)
    }
}

/// Everything a driver process needs for one sensor: loans frame samples
/// sized to the sensor's largest frame (static allocation), sends and
/// notifies, follows the clock-gating advisory and its lease, and publishes
/// [`SensorStatus`] with the energy accounting.
///
/// ```no_run
/// use ecofusion_client::{SensorPublisher, Transport};
/// use ecofusion_types::{FrameHeader, Sensor};
/// let t = Transport::from_env(None);
/// let mut p = SensorPublisher::new(&t, Sensor::Radar)?;
/// let measure = p.poll_advisory()?.measure();
/// if measure {
///     let mut loan = p.loan(1152 * 1152)?;
///     loan.payload_mut().fill(0); // decode the frame here, straight into shared memory
///     let (seq, t_ns) = (loan.header().sequence, loan.header().capture_time_ns);
///     *loan.header_mut() = FrameHeader::image(Sensor::Radar, seq, t_ns, 1152, 1152);
///     loan.send()?;
/// }
/// p.finish_period(measure)?;
/// # Ok::<(), ecofusion_client::ClientError>(())
/// ```
pub struct SensorPublisher {
    sensor: Sensor,
    frames: FramePublisher,
    advisory_sub: AdvisorySubscriber,
    status: StatusPublisher,
    advisory: Option<ClockGatingAdvisory>,
    meter: EnergyMeter,
    frames_sent: u64,
    last_sequence: u64,
    measuring: bool,
    counts: DriverCounters,
    counter_file: Option<CounterFile<DriverCounters>>,
    _node: Node<Ipc>,
}

impl std::fmt::Debug for SensorPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SensorPublisher")
            .field("sensor", &self.sensor)
            .field("frames_sent", &self.frames_sent)
            .field("advisory", &self.advisory)
            .finish()
    }
}

impl SensorPublisher {
    /// Creates a node `driver-{sensor}` and opens the sensor's frame, event
    /// and status services and the advisory.
    pub fn new(transport: &Transport, sensor: Sensor) -> Result<Self, ClientError> {
        let node = transport.node(&format!("driver-{}", sensor.name()))?;
        let names = transport.names();
        let max = sensor.geometry().max_payload_bytes();
        let frames = FramePublisher::new(&node, &names.frames(sensor), &names.frame_events(sensor), max)?;
        let advisory_sub = AdvisorySubscriber::new(&node, &names, None)?;
        let status = StatusPublisher::new(&node, &names, Some(sensor))?;
        tracing::info!(sensor = sensor.name(), max_payload = max, ns = transport.namespace(), "sensor publisher up");
        Ok(Self {
            sensor,
            frames,
            advisory_sub,
            status,
            advisory: None,
            meter: EnergyMeter::new(sensor),
            frames_sent: 0,
            last_sequence: 0,
            measuring: true,
            counts: DriverCounters { pid: std::process::id(), sensor: sensor as u32, ..Default::default() },
            counter_file: None,
            _node: node,
        })
    }

    /// Keeps this driver's [`DriverCounters`] in the counter file `path`
    /// (created owner-only), updated every frame period and every frame, so
    /// they survive even `kill -9`.
    pub fn with_counters(mut self, path: &std::path::Path) -> Result<Self, ClientError> {
        let mut f = CounterFile::create(path)?;
        f.write(&self.counts);
        self.counter_file = Some(f);
        Ok(self)
    }

    /// The frame counts so far.
    pub fn counters(&self) -> &DriverCounters {
        &self.counts
    }

    /// Records a frame sent with [`crate::FrameLoan::send_counted`]: its
    /// sequence and how many subscribers it reached.
    pub fn record_delivery(&mut self, sequence: u64, reached: usize) {
        self.record_sent(sequence);
        if reached > 0 {
            self.counts.delivered += 1;
        } else {
            self.counts.undelivered += 1;
        }
        self.store_counters();
    }

    /// Records a frame read but not sent.
    pub fn record_skipped(&mut self) {
        self.counts.skipped += 1;
    }

    fn store_counters(&mut self) {
        if let Some(f) = self.counter_file.as_mut() {
            f.write(&self.counts);
        }
    }

    /// The sensor.
    pub fn sensor(&self) -> Sensor {
        self.sensor
    }

    /// Takes in every advisory that arrived and decides whether to measure now.
    pub fn poll_advisory(&mut self) -> Result<MeasureDecision, ClientError> {
        if let Some(a) = self.advisory_sub.try_latest()? {
            if self.advisory.is_none_or(|old| old.sequence != a.sequence || old.issued_ns != a.issued_ns) {
                tracing::debug!(sensor = self.sensor.name(), seq = a.sequence, gated = a.gated, "advisory");
            }
            self.advisory = Some(a);
        }
        Ok(self.decide(monotonic_ns()))
    }

    /// Sleeps until an advisory arrives or `timeout` passes (a WaitSet wait
    /// on the advisory's event service, no polling), taking it in. Returns
    /// whether one arrived. A driver calls this between frame times.
    pub fn wait_advisory(&mut self, timeout: std::time::Duration) -> Result<bool, ClientError> {
        match self.advisory_sub.receive(timeout)? {
            Some(first) => {
                let a = self.advisory_sub.try_latest()?.unwrap_or(first);
                if self.advisory.is_none_or(|old| old.sequence != a.sequence || old.issued_ns != a.issued_ns) {
                    tracing::debug!(sensor = self.sensor.name(), seq = a.sequence, gated = a.gated, "advisory");
                }
                self.advisory = Some(a);
                Ok(true)
            }
            None => Ok(false),
        }
    }

    /// The decision at `now_ns` from the last advisory seen.
    pub fn decide(&self, now_ns: u64) -> MeasureDecision {
        MeasureDecision::from_advisory(self.sensor, self.advisory.as_ref(), now_ns)
    }

    /// The last advisory seen.
    pub fn advisory(&self) -> Option<&ClockGatingAdvisory> {
        self.advisory.as_ref()
    }

    /// The advisory's listener, so a driver can sleep until its next frame
    /// time or an advisory, whichever comes first.
    pub fn advisory_subscriber(&self) -> &AdvisorySubscriber {
        &self.advisory_sub
    }

    /// Loans a frame sample of `len` bytes (at most the sensor's largest
    /// frame). The header comes with the sequence, capture time (now) and
    /// sensor code set.
    pub fn loan(&mut self, len: usize) -> Result<FrameLoan<'_>, ClientError> {
        let mut loan = self.frames.loan(len)?;
        let h = loan.header_mut();
        h.sensor = self.sensor as u32;
        h.encoding = self.sensor.geometry().encoding() as u32;
        h.source_index = u32::MAX;
        Ok(loan)
    }

    /// Records a frame sent through [`SensorPublisher::loan`] (counted in the status).
    pub fn record_sent(&mut self, sequence: u64) {
        self.frames_sent += 1;
        self.last_sequence = sequence;
    }

    /// Ends a frame period: accounts its energy (measured or gated) and
    /// publishes the status.
    pub fn finish_period(&mut self, measured: bool) -> Result<(), ClientError> {
        self.meter.period(measured);
        self.counts.periods += 1;
        self.counts.suppressed += u64::from(!measured);
        self.store_counters();
        if measured != self.measuring {
            tracing::info!(sensor = self.sensor.name(), measuring = measured, "measuring state changed");
        }
        self.measuring = measured;
        self.publish_status()
    }

    /// The status as it would be published now.
    pub fn status(&self) -> SensorStatus {
        SensorStatus {
            time_ns: monotonic_ns(),
            frames_sent: self.frames_sent,
            frames_suppressed: self.meter.frames_suppressed(),
            last_sequence: self.last_sequence,
            measuring_energy_j: self.meter.measuring_energy_j(),
            motor_energy_j: self.meter.motor_energy_j(),
            sensor: self.sensor as u32,
            measuring: self.measuring as u32,
            motor_running: self.sensor.motor_power_w().gt(&0.0) as u32,
            reserved: 0,
        }
    }

    /// Publishes the current status.
    pub fn publish_status(&mut self) -> Result<(), ClientError> {
        let s = self.status();
        self.status.publish(&s)
    }

    /// The energy meter.
    pub fn meter(&self) -> &EnergyMeter {
        &self.meter
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn meter_matches_frame_energy() {
        for s in Sensor::ALL {
            let mut m = EnergyMeter::new(s);
            m.period(true);
            assert!((m.measuring_energy_j() + m.motor_energy_j() - s.frame_energy_j(true)).abs() < 1e-12);
            let mut g = EnergyMeter::new(s);
            g.period(false);
            assert!((g.measuring_energy_j() + g.motor_energy_j() - s.frame_energy_j(false)).abs() < 1e-12);
            assert_eq!(g.frames_suppressed(), 1);
            assert_eq!(g.periods_measured(), 0);
        }
    }
}
