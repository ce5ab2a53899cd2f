//! Lidar points to the lidar stems' input images: a port of
//! `models/ecofusion_models/raster.py`, bit-exact against
//! `models/testvectors/lidar_raster.json`.
//!
//! Points arrive as the wire's [`LidarPoint`] (float32), are widened to
//! float64, and points with a non-finite x, y, z or intensity are dropped.
//!
//! * **BEV** (`uint8 [H, W]`, the radar grid): keep `z > ground_z_m`;
//!   `px = floor(x / cell + W / 2)`, `py = floor(H / 2 − y / cell)`; value
//!   `128 + floor(clamp(intensity, 0, 255) / 2)`; the maximum wins per pixel.
//! * **Forward** (`uint8 [H, W]`, the right camera): `r = sqrt((x² + y²) + z²)`,
//!   keep `r ≤ forward_max_range_m`; lidar → right camera with
//!   [`calib::lidar_to_camera`], [`calib::project`] with distortion (near plane
//!   0.1 m); `u = floor`, `v = floor`; value `255 − floor(254·r / max)`; the
//!   maximum (nearest) wins.
//!
//! ```
//! use ecofusion_service::raster::Rasterizer;
//! use ecofusion_types::{LidarPoint, manifest::LidarRaster};
//! let params = LidarRaster { bev_size_px: [1152, 1152], bev_cell_m: 100.0 / 576.0, ground_z_m: -1.5,
//!     forward_size_px: [672, 376], forward_max_range_m: 100.0 };
//! let mut r = Rasterizer::new(&params).unwrap();
//! let pts = [LidarPoint { x: 0.5, y: 10.0, z: 0.0, intensity: 200.0, ring: 3 },
//!            LidarPoint { x: 0.5, y: 10.0, z: -2.0, intensity: 90.0, ring: 1 }];
//! let bytes: &[u8] = bytemuck::cast_slice(&pts);
//! r.rasterize(bytes).unwrap();
//! assert_eq!(r.bev()[518 * 1152 + 578], 228);
//! assert_eq!(r.bev().iter().map(|&v| v as u32).sum::<u32>(), 228);
//! ```

use ecofusion_types::LidarPoint;
use ecofusion_types::calib::{self, Camera};
use ecofusion_types::manifest::LidarRaster;

/// Bad raster parameters or a payload that is not whole points.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RasterError {
    /// The manifest's `lidar_raster` is unusable.
    #[error("lidar_raster.{field}: {why}")]
    Params {
        /// The field.
        field: &'static str,
        /// What is wrong.
        why: String,
    },
    /// The payload length is not a multiple of the point size.
    #[error("lidar payload of {len} bytes is not a whole number of {size}-byte points")]
    Payload {
        /// Bytes received.
        len: usize,
        /// Bytes per point.
        size: usize,
    },
}

/// Reusable BEV and forward image buffers and the parameters.
#[derive(Debug, Clone)]
pub struct Rasterizer {
    p: LidarRaster,
    l2c: calib::Mat4,
    bev: Vec<u8>,
    fwd: Vec<u8>,
}

const POINT: usize = std::mem::size_of::<LidarPoint>();

fn f32_at(b: &[u8], i: usize) -> f32 {
    f32::from_ne_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]])
}

impl Rasterizer {
    /// Buffers sized from the manifest's parameters.
    pub fn new(p: &LidarRaster) -> Result<Self, RasterError> {
        let bad = |field, why: &str| Err(RasterError::Params { field, why: why.into() });
        if p.bev_size_px.contains(&0) || p.bev_size_px.iter().any(|&v| v > 16384) {
            return bad("bev_size_px", "each side must be 1..=16384");
        }
        if p.forward_size_px.contains(&0) || p.forward_size_px.iter().any(|&v| v > 16384) {
            return bad("forward_size_px", "each side must be 1..=16384");
        }
        if !(p.bev_cell_m > 0.0 && p.bev_cell_m.is_finite()) {
            return bad("bev_cell_m", "must be positive");
        }
        if !(p.forward_max_range_m > 0.0 && p.forward_max_range_m.is_finite()) {
            return bad("forward_max_range_m", "must be positive");
        }
        if !p.ground_z_m.is_finite() {
            return bad("ground_z_m", "must be finite");
        }
        let [bw, bh] = p.bev_size_px.map(|v| v as usize);
        let [fw, fh] = p.forward_size_px.map(|v| v as usize);
        Ok(Rasterizer {
            p: p.clone(),
            l2c: calib::lidar_to_camera(Camera::Right),
            bev: vec![0; bw * bh],
            fwd: vec![0; fw * fh],
        })
    }

    /// Rasterises a payload of packed [`LidarPoint`]s into both images.
    #[tracing::instrument(name = "raster", level = "debug", skip_all, fields(points = payload.len() / POINT))]
    pub fn rasterize(&mut self, payload: &[u8]) -> Result<(), RasterError> {
        if !payload.len().is_multiple_of(POINT) {
            return Err(RasterError::Payload { len: payload.len(), size: POINT });
        }
        self.bev.fill(0);
        self.fwd.fill(0);
        let [bw, bh] = self.p.bev_size_px.map(|v| v as f64);
        let [fw, fh] = self.p.forward_size_px.map(|v| v as f64);
        let cell = self.p.bev_cell_m;
        let maxr = self.p.forward_max_range_m;
        let intr = Camera::Right.intrinsics();
        let bw_i = self.p.bev_size_px[0] as usize;
        let fw_i = self.p.forward_size_px[0] as usize;
        for c in payload.chunks_exact(POINT) {
            let (x, y, z, i) = (f32_at(c, 0) as f64, f32_at(c, 4) as f64, f32_at(c, 8) as f64, f32_at(c, 12) as f64);
            if !(x.is_finite() && y.is_finite() && z.is_finite() && i.is_finite()) {
                continue;
            }
            if z > self.p.ground_z_m {
                let px = (x / cell + bw / 2.0).floor();
                let py = (bh / 2.0 - y / cell).floor();
                if px >= 0.0 && px < bw && py >= 0.0 && py < bh {
                    let v = (128.0 + (i.clamp(0.0, 255.0) / 2.0).floor()) as u8;
                    let slot = &mut self.bev[py as usize * bw_i + px as usize];
                    *slot = (*slot).max(v);
                }
            }
            let r = (x * x + y * y + z * z).sqrt();
            if r <= maxr {
                let cam = calib::transform_point(&self.l2c, [x, y, z]);
                if let Some([u, v]) = calib::project(&intr, cam) {
                    let (u, v) = (u.floor(), v.floor());
                    if u >= 0.0 && u < fw && v >= 0.0 && v < fh {
                        let val = (255.0 - (254.0 * r / maxr).floor()) as u8;
                        let slot = &mut self.fwd[v as usize * fw_i + u as usize];
                        *slot = (*slot).max(val);
                    }
                }
            }
        }
        Ok(())
    }

    /// The BEV image, row-major `[H, W]`.
    pub fn bev(&self) -> &[u8] {
        &self.bev
    }

    /// The forward image, row-major `[H, W]`.
    pub fn forward(&self) -> &[u8] {
        &self.fwd
    }

    /// The parameters.
    pub fn params(&self) -> &LidarRaster {
        &self.p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_partial_points_and_bad_params() {
        let p = LidarRaster {
            bev_size_px: [1152, 1152],
            bev_cell_m: 100.0 / 576.0,
            ground_z_m: -1.5,
            forward_size_px: [672, 376],
            forward_max_range_m: 100.0,
        };
        let mut r = Rasterizer::new(&p).unwrap();
        assert_eq!(r.rasterize(&[0u8; 21]).unwrap_err(), RasterError::Payload { len: 21, size: 20 });
        let e = Rasterizer::new(&LidarRaster { bev_cell_m: 0.0, ..p.clone() }).unwrap_err();
        assert!(e.to_string().contains("bev_cell_m"));
        // NaN points are dropped, not drawn.
        let pts = [LidarPoint { x: f32::NAN, y: 1.0, z: 0.0, intensity: 1.0, ring: 0 }];
        r.rasterize(bytemuck::cast_slice(&pts)).unwrap();
        assert!(r.bev().iter().all(|&v| v == 0) && r.forward().iter().all(|&v| v == 0));
    }

    /// Rust against the Python reference, pixel for pixel.
    #[test]
    fn matches_python_vectors() {
        let doc = crate::testvectors::load("lidar_raster.json");
        check_vectors(&doc);
    }

    fn check_vectors(doc: &serde_json::Value) {
        let params: LidarRaster = serde_json::from_value(doc["params"].clone()).expect("params");
        let cases = doc["cases"].as_array().expect("cases");
        assert!(!cases.is_empty());
        let mut r = Rasterizer::new(&params).unwrap();
        for c in cases {
            let name = c["name"].as_str().unwrap_or("?");
            let pts: Vec<LidarPoint> = c["points"]
                .as_array()
                .expect("points")
                .iter()
                .map(|p| {
                    let v: Vec<f64> = p.as_array().unwrap().iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect();
                    LidarPoint {
                        x: v[0] as f32,
                        y: v[1] as f32,
                        z: v[2] as f32,
                        intensity: v[3] as f32,
                        ring: v[4] as u32,
                    }
                })
                .collect();
            r.rasterize(bytemuck::cast_slice(&pts)).unwrap();
            for (key, img, width) in
                [("bev", r.bev(), params.bev_size_px[0]), ("forward", r.forward(), params.forward_size_px[0])]
            {
                let expected = c["expected"][key].as_array().unwrap_or_else(|| panic!("{name}: expected.{key}"));
                let mut got = Vec::new();
                for (idx, &v) in img.iter().enumerate() {
                    if v != 0 {
                        got.push([(idx / width as usize) as i64, (idx % width as usize) as i64, v as i64]);
                    }
                }
                let want: Vec<[i64; 3]> = expected
                    .iter()
                    .map(|t| {
                        let t = t.as_array().unwrap();
                        [t[0].as_i64().unwrap(), t[1].as_i64().unwrap(), t[2].as_i64().unwrap()]
                    })
                    .collect();
                assert_eq!(got, want, "case {name}: {key} image");
            }
        }
    }
}
