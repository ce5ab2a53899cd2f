//! Branch outputs into the `camera_right` frame (docs/design.md §5 step 6).
//!
//! Camera-frame branches already are in it (scaled if the branch's
//! `frame_size` differs from the camera image). BEV branches' boxes are in
//! the radar grid (scaled to 1152x1152 if their `frame_size` is smaller) and
//! go through the pseudo-3D projection of
//! [`ecofusion_types::calib::bev_box_to_camera`] with the class height;
//! boxes out of view are dropped.
//!
//! ```
//! use ecofusion_service::fuse::{BoxDet, project::to_camera_right};
//! use ecofusion_types::BranchFrame;
//! let cam = [BoxDet { bbox: [10.0, 20.0, 30.0, 40.0], score: 0.5, label: 1 }];
//! assert_eq!(to_camera_right(&cam, BranchFrame::CameraRight, [672, 376]), cam.to_vec());
//! ```

// Index loops mirror the reference implementations line by line.
#![allow(clippy::needless_range_loop)]

use super::BoxDet;
use ecofusion_types::calib::{self, Camera};
use ecofusion_types::{BranchFrame, ObjectClass};

/// Converts `dets` from a branch's `frame` (of `frame_size` w, h pixels)
/// into right-camera pixels.
pub fn to_camera_right(dets: &[BoxDet], frame: BranchFrame, frame_size: [u32; 2]) -> Vec<BoxDet> {
    let (fw, fh) = (frame_size[0].max(1) as f64, frame_size[1].max(1) as f64);
    match frame {
        BranchFrame::CameraRight => {
            let (sx, sy) = (calib::CAMERA_WIDTH as f64 / fw, calib::CAMERA_HEIGHT as f64 / fh);
            dets.iter()
                .map(|d| BoxDet { bbox: [d.bbox[0] * sx, d.bbox[1] * sy, d.bbox[2] * sx, d.bbox[3] * sy], ..*d })
                .collect()
        }
        BranchFrame::Bev => {
            let s = calib::RADAR_SIZE_PX as f64;
            let (sx, sy) = (s / fw, s / fh);
            dets.iter()
                .filter_map(|d| {
                    let height = class_height_m(d.label);
                    let (x1, y1) = (d.bbox[0] * sx, d.bbox[1] * sy);
                    let (w, h) = ((d.bbox[2] - d.bbox[0]) * sx, (d.bbox[3] - d.bbox[1]) * sy);
                    calib::bev_box_to_camera([x1, y1, w, h], 0.0, height, Camera::Right)
                        .map(|bbox| BoxDet { bbox, ..*d })
                })
                .collect()
        }
    }
}

/// The class height (docs/design.md §5) in f64: `ObjectClass::height_m` is f32,
/// and 1.8f32 widened is not 1.8 (a few µpx off the Python reference).
/// Unknown labels take the car's 1.5 m.
pub fn class_height_m(label: u32) -> f64 {
    let h = ObjectClass::try_from(label).map(|c| c.height_m()).unwrap_or(1.5) as f64;
    (h * 1000.0).round() / 1000.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bev_box_ahead_lands_in_view_behind_is_dropped() {
        let res = calib::RADAR_M_PER_PX;
        let [cx, cy] = calib::radar_m_to_px([0.0, 15.0]);
        let (w, h) = (1.8 / res, 4.5 / res);
        let ahead = BoxDet { bbox: [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0], score: 0.7, label: 1 };
        let [_, by] = calib::radar_m_to_px([0.0, -15.0]);
        let behind = BoxDet { bbox: [cx - w / 2.0, by - h / 2.0, cx + w / 2.0, by + h / 2.0], ..ahead };
        let out = to_camera_right(&[ahead, behind], BranchFrame::Bev, [1152, 1152]);
        assert_eq!(out.len(), 1);
        let b = out[0].bbox;
        assert!(b[0] < b[2] && b[1] < b[3] && b[2] <= 672.0 && b[3] <= 376.0, "{b:?}");
        assert_eq!(out[0].score, 0.7);
        // A half-size BEV frame gives the same camera box for the same object.
        let half = BoxDet { bbox: ahead.bbox.map(|v| v / 2.0), ..ahead };
        let out2 = to_camera_right(&[half], BranchFrame::Bev, [576, 576]);
        for k in 0..4 {
            assert!((out2[0].bbox[k] - b[k]).abs() < 1e-9);
        }
    }
}

#[cfg(test)]
mod vector_tests {
    use super::*;

    /// Axis-aligned BEV boxes (the BEV branches' output form) through
    /// [`to_camera_right`] against the Python geometry's projection.
    #[test]
    fn matches_python_projection_vectors() {
        let doc = crate::testvectors::load("projection.json");
        let mut checked = 0;
        for c in doc["cases"].as_array().expect("cases") {
            if c["camera"] != "camera_right" || c["rotation_deg"].as_f64() != Some(0.0) {
                continue;
            }
            let pos: Vec<f64> = c["position"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
            let label = c["label"].as_u64().unwrap() as u32;
            let det = BoxDet { bbox: [pos[0], pos[1], pos[0] + pos[2], pos[1] + pos[3]], score: 0.5, label };
            let out = to_camera_right(&[det], BranchFrame::Bev, [1152, 1152]);
            match c["expected"].as_array() {
                None => assert!(out.is_empty(), "{}: expected out of view, got {out:?}", c["name"]),
                Some(e) => {
                    assert_eq!(out.len(), 1, "{}", c["name"]);
                    for k in 0..4 {
                        let want = e[k].as_f64().unwrap();
                        assert!(
                            (out[0].bbox[k] - want).abs() < 1e-6,
                            "{} coord {k}: {} vs {want}",
                            c["name"],
                            out[0].bbox[k]
                        );
                    }
                }
            }
            checked += 1;
        }
        assert!(checked >= 8, "only {checked} unrotated right-camera cases");
    }

    /// One home per constant: Python's geometry is this crate's (`ecofusion_types::calib`).
    #[test]
    fn python_geometry_constants_are_the_rust_ones() {
        use ecofusion_types::calib;
        let g = &crate::testvectors::load("projection.json")["geometry"];
        let f = |k: &str| g[k].as_f64().unwrap_or_else(|| panic!("projection.json geometry has no {k}"));
        assert_eq!(f("radar_m_per_px"), calib::RADAR_M_PER_PX);
        assert_eq!(f("radar_centre_px"), calib::RADAR_CENTRE_PX);
        assert_eq!(f("radar_size_px"), calib::RADAR_SIZE_PX as f64);
        assert_eq!(f("lidar_bev_cell_m"), calib::LIDAR_BEV_CELL_M);
        assert_eq!(f("ground_z_m"), calib::GROUND_Z_M);
        assert_eq!(f("camera_width"), calib::CAMERA_WIDTH as f64);
        assert_eq!(f("camera_height"), calib::CAMERA_HEIGHT as f64);
        assert_eq!(f("near_plane_m"), calib::NEAR_PLANE_M);
    }
}
