//! Deterministic synthetic frames of all four sensors, for benches, smoke
//! runs and tests that need a [`CycleInput`] without shared memory. The
//! bytes are patterns, not scenes: detections on them mean nothing.

use crate::pipeline::{CycleInput, SensorView};
use ecofusion_types::{FrameHeader, LidarPoint, SceneKind, Sensor, SensorGeometry, SensorSet};
use std::time::{Duration, Instant};

/// Owned frames (headers and payloads) of every sensor.
#[derive(Debug, Clone)]
pub struct SyntheticFrames {
    /// Headers by [`Sensor::index`].
    pub headers: [FrameHeader; 4],
    /// Payloads by [`Sensor::index`].
    pub payloads: [Vec<u8>; 4],
}

impl SyntheticFrames {
    /// Frames numbered `seq` with `lidar_points` lidar returns (an HDL-32E
    /// gives about 70 000), captured now.
    ///
    /// ```
    /// use ecofusion_service::ecofusion::synthetic::SyntheticFrames;
    /// use ecofusion_types::{Sensor, SensorSet};
    /// let f = SyntheticFrames::new(1, 1000);
    /// let i = f.input(SensorSet::ALL, SensorSet::EMPTY, None, std::time::Duration::from_millis(100));
    /// assert_eq!(i.available(), SensorSet::ALL);
    /// assert_eq!(i.frame(Sensor::Lidar).unwrap().payload.len(), 20_000);
    /// ```
    pub fn new(seq: u64, lidar_points: usize) -> Self {
        let now = ecofusion_types::monotonic_ns();
        let mut payloads: [Vec<u8>; 4] = Default::default();
        let mut headers = [FrameHeader::default(); 4];
        for s in [Sensor::CameraLeft, Sensor::CameraRight, Sensor::Radar] {
            if let SensorGeometry::Image { width, height, .. } = s.geometry() {
                let h = FrameHeader::image(s, seq, now, width, height);
                let len = h.expected_payload_len().unwrap_or(0);
                payloads[s.index()] = (0..len).map(|i| ((i as u64 * 7 + seq * 13) % 251) as u8).collect();
                headers[s.index()] = h;
            }
        }
        let pts: Vec<LidarPoint> = (0..lidar_points)
            .map(|i| {
                let a = i as f32 * 0.0137;
                let r = 3.0 + (i % 97) as f32 * 0.5;
                LidarPoint {
                    x: r * a.sin(),
                    y: r * a.cos(),
                    z: -1.8 + (i % 32) as f32 * 0.1,
                    intensity: (i % 256) as f32,
                    ring: (i % 32) as u32,
                }
            })
            .collect();
        payloads[Sensor::Lidar.index()] = bytemuck::cast_slice(&pts).to_vec();
        headers[Sensor::Lidar.index()] = FrameHeader::points(Sensor::Lidar, seq, now, pts.len() as u32);
        SyntheticFrames { headers, payloads }
    }

    /// A cycle input starting now with `budget` to the deadline: frames of
    /// the `present` sensors that are not `gated`.
    pub fn input(
        &self,
        present: SensorSet,
        gated: SensorSet,
        scene: Option<SceneKind>,
        budget: Duration,
    ) -> CycleInput<'_> {
        let started = Instant::now();
        let mut frames: [Option<SensorView<'_>>; 4] = [None; 4];
        for s in Sensor::ALL {
            if present.contains(s) && !gated.contains(s) {
                frames[s.index()] =
                    Some(SensorView { header: &self.headers[s.index()], payload: &self.payloads[s.index()] });
            }
        }
        CycleInput { cycle: 1, started, deadline: started + budget, frames, gated, scene }
    }
}
