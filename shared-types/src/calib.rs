//! RADIATE's default calibration (the SDK's `config/default-calib.yaml`,
//! docs/design.md §8) as constants and pure functions.
//!
//! # Frames and conventions
//!
//! * **Radar frame** (also the frame the SDK treats lidar points in): origin at
//!   the radar, metres, `x` to the right, `y` forward, `z` up. The SDK's
//!   sensor-to-camera matrix maps a zero-rotation point `(x, y, z)` to camera
//!   `(x, -z, y)`, which is what fixes these axes.
//! * **Radar pixels**: the Navtech cartesian image, 1152x1152, radar at
//!   pixel (576, 576), image-up is forward: `px = x / res + 576`,
//!   `py = 576 - y / res`, `res` = [`RADAR_M_PER_PX`]. Pixel coordinates are
//!   continuous (pixel `i` covers `[i, i + 1)`), as the SDK uses them.
//! * **Camera frame**: OpenCV's, `x` right, `y` down, `z` along the optical
//!   axis. **Camera pixels** are continuous too, origin at the top-left corner.
//! * **BEV boxes** (RADIATE annotations): `position = [x, y, w, h]` in radar
//!   pixels, `(x, y)` the top-left corner of the unrotated box, `w` along image
//!   x, `h` along image y; `rotation` in degrees, the box turned about its centre
//!   by the matrix `R(θ)`, `θ = -rotation` in radians, applied to pixel
//!   coordinates, exactly as the SDK's `draw_boundingbox_rot`.
//!
//! ```
//! use ecofusion_types::calib::{self, Camera};
//! // A car 20 m ahead, 1.8 m wide, 4.5 m long, axis-aligned.
//! let res = calib::RADAR_M_PER_PX;
//! let [cx, cy] = calib::radar_m_to_px([0.0, 20.0]);
//! let (w, h) = (1.8 / res, 4.5 / res);
//! let b = calib::bev_box_to_camera([cx - w / 2.0, cy - h / 2.0, w, h], 0.0, 1.5, Camera::Right).unwrap();
//! assert!(b[0] < 330.0 && b[2] > 330.0, "straddles the principal point: {b:?}");
//! // The same car behind the ego vehicle is not in view.
//! let [_, by] = calib::radar_m_to_px([0.0, -20.0]);
//! assert!(calib::bev_box_to_camera([cx - w / 2.0, by - h / 2.0, w, h], 0.0, 1.5, Camera::Right).is_none());
//! ```

use crate::Sensor;
use crate::manifest::{Calibration, Extrinsics, Intrinsics, RadarGrid};

/// Metres per radar pixel (Navtech cartesian image; the SDK's `range_res`).
pub const RADAR_M_PER_PX: f64 = 0.173611;
/// The radar's position in its cartesian image, pixels (x and y).
pub const RADAR_CENTRE_PX: f64 = 576.0;
/// Radar cartesian image width and height, pixels.
pub const RADAR_SIZE_PX: u32 = 1152;
/// Lidar BEV cell as the SDK draws it: 100 m over 576 cells.
pub const LIDAR_BEV_CELL_M: f64 = 100.0 / 576.0;
/// The ground plane's height in the radar frame, metres. The SDK's
/// `__get_projected_bbox` puts every BEV footprint at this height before
/// extruding it by the class height; the simulator's road surface is here too.
pub const GROUND_Z_M: f64 = -1.7;
/// Camera image width, pixels (ZED, both eyes).
pub const CAMERA_WIDTH: u32 = 672;
/// Camera image height, pixels.
pub const CAMERA_HEIGHT: u32 = 376;
/// Points nearer than this to the camera plane (camera `z`, metres) are
/// clipped away before projection: the pinhole model is meaningless behind it.
pub const NEAR_PLANE_M: f64 = 0.1;
/// Each of a cuboid's 12 edges is sampled at this many segments (+1 points)
/// when its image is bounded, so the radial distortion's curving of straight
/// edges is inside the box (the box bounds the rendered object within a pixel).
pub const EDGE_SAMPLES: usize = 8;
/// Stereo baseline term TX as the SDK gives it (px x fx units).
pub const STEREO_TX: f64 = -120.7469;

/// Radar pose: the origin.
pub const RADAR_EXTRINSICS: Extrinsics = Extrinsics { translation: [0.0, 0.0, 0.0], rotation_deg: [0.0, 0.0, 0.0] };
/// Lidar pose relative to the radar.
pub const LIDAR_EXTRINSICS: Extrinsics =
    Extrinsics { translation: [0.6003, -0.120102, 0.250012], rotation_deg: [0.0001655, 0.000213, 0.000934] };
/// Left ZED eye pose relative to the radar.
pub const CAMERA_LEFT_EXTRINSICS: Extrinsics =
    Extrinsics { translation: [0.34001, -0.06988923, 0.287893], rotation_deg: [1.278946, -0.530201, 0.000132] };
/// Right ZED eye pose relative to the radar.
pub const CAMERA_RIGHT_EXTRINSICS: Extrinsics = Extrinsics {
    translation: [0.4593822, -0.0600343, 0.287433309324],
    rotation_deg: [0.8493049332, 0.37113944, 0.000076230],
};
/// Left eye intrinsics.
pub const CAMERA_LEFT_INTRINSICS: Intrinsics = Intrinsics {
    fx: 337.9191448899105,
    fy: 338.6957068549526,
    cx: 341.7366010946575,
    cy: 200.7359735313929,
    k1: -0.183879883467351,
    k2: 0.0308609205858947,
};
/// Right eye intrinsics.
pub const CAMERA_RIGHT_INTRINSICS: Intrinsics = Intrinsics {
    fx: 337.873451599077,
    fy: 338.530902554779,
    cx: 329.137695760749,
    cy: 186.166590759716,
    k1: -0.181771143569008,
    k2: 0.0295682692890613,
};

/// A 4x4 homogeneous transform, row-major: `p' = M · [p, 1]`.
pub type Mat4 = [[f64; 4]; 4];

/// One eye of the ZED stereo camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Camera {
    /// Left eye (`zed_left`).
    Left,
    /// Right eye (`zed_right`), the frame camera-frame detections are in.
    Right,
}

impl Camera {
    /// Both eyes, left first.
    pub const ALL: [Camera; 2] = [Camera::Left, Camera::Right];

    /// The camera of a sensor, `None` for radar and lidar.
    pub const fn from_sensor(s: Sensor) -> Option<Camera> {
        match s {
            Sensor::CameraLeft => Some(Camera::Left),
            Sensor::CameraRight => Some(Camera::Right),
            _ => None,
        }
    }

    /// The sensor this eye is.
    pub const fn sensor(self) -> Sensor {
        match self {
            Camera::Left => Sensor::CameraLeft,
            Camera::Right => Sensor::CameraRight,
        }
    }

    /// Pose relative to the radar.
    pub const fn extrinsics(self) -> Extrinsics {
        match self {
            Camera::Left => CAMERA_LEFT_EXTRINSICS,
            Camera::Right => CAMERA_RIGHT_EXTRINSICS,
        }
    }

    /// Pinhole intrinsics and distortion.
    pub const fn intrinsics(self) -> Intrinsics {
        match self {
            Camera::Left => CAMERA_LEFT_INTRINSICS,
            Camera::Right => CAMERA_RIGHT_INTRINSICS,
        }
    }
}

/// Radar pixel (continuous) to radar-frame metres `(x right, y forward)`.
///
/// ```
/// let m = ecofusion_types::calib::radar_px_to_m([576.0, 476.0]);
/// assert!((m[0]).abs() < 1e-12 && (m[1] - 100.0 * 0.173611).abs() < 1e-9);
/// ```
pub fn radar_px_to_m(px: [f64; 2]) -> [f64; 2] {
    [(px[0] - RADAR_CENTRE_PX) * RADAR_M_PER_PX, (RADAR_CENTRE_PX - px[1]) * RADAR_M_PER_PX]
}

/// Radar-frame metres `(x right, y forward)` to radar pixel (continuous).
pub fn radar_m_to_px(m: [f64; 2]) -> [f64; 2] {
    [m[0] / RADAR_M_PER_PX + RADAR_CENTRE_PX, RADAR_CENTRE_PX - m[1] / RADAR_M_PER_PX]
}

/// The SDK's `Calibration.transform`: rotations in degrees, `Rx`, `Ry`, `Rz`
/// right-handed about x, y, z; `M = [[1,0,0],[0,0,1],[0,-1,0]] · Rx · Ry · Rz`;
/// result `[[Mᵀ, T], [0, 1]]`.
pub fn sdk_transform(rotation_deg: [f64; 3], translation: [f64; 3]) -> Mat4 {
    let [ax, ay, az] = rotation_deg.map(f64::to_radians);
    let rx = [[1.0, 0.0, 0.0], [0.0, ax.cos(), -ax.sin()], [0.0, ax.sin(), ax.cos()]];
    let ry = [[ay.cos(), 0.0, ay.sin()], [0.0, 1.0, 0.0], [-ay.sin(), 0.0, ay.cos()]];
    let rz = [[az.cos(), -az.sin(), 0.0], [az.sin(), az.cos(), 0.0], [0.0, 0.0, 1.0]];
    let c = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]];
    let m = mat3_mul(&c, &mat3_mul(&rx, &mat3_mul(&ry, &rz)));
    let mut out = [[0.0; 4]; 4];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = m[j][i];
        }
        out[i][3] = translation[i];
    }
    out[3][3] = 1.0;
    out
}

/// Sensor-to-camera transform built exactly as the SDK builds it: rotation
/// `R_sensor − R_camera`, translation `T_sensor − T_camera`, through
/// [`sdk_transform`]. (The SDK's composition is approximate — it subtracts Euler
/// angles and adds the radar-frame translation difference in the camera frame —
/// but it is the convention RADIATE's annotations were projected with.)
pub fn sensor_to_camera(sensor: &Extrinsics, camera: &Extrinsics) -> Mat4 {
    let r = [0, 1, 2].map(|i| sensor.rotation_deg[i] - camera.rotation_deg[i]);
    let t = [0, 1, 2].map(|i| sensor.translation[i] - camera.translation[i]);
    sdk_transform(r, t)
}

/// Radar-to-camera transform (the SDK's `RadarToLeft` / `RadarToRight`).
pub fn radar_to_camera(camera: Camera) -> Mat4 {
    sensor_to_camera(&RADAR_EXTRINSICS, &camera.extrinsics())
}

/// Lidar-to-camera transform (the SDK's `LidarToLeft` / `LidarToRight`).
pub fn lidar_to_camera(camera: Camera) -> Mat4 {
    sensor_to_camera(&LIDAR_EXTRINSICS, &camera.extrinsics())
}

/// Radar frame to lidar frame: the rigid transform under which the SDK's
/// lidar-to-camera and radar-to-camera matrices agree, i.e.
/// `lidar_to_camera(Right)⁻¹ · radar_to_camera(Right)`. The simulator writes
/// `velo_lidar` points in this frame. (Through the left camera the two paths
/// differ by about 1 cm: the SDK adds translation differences in the camera
/// frame, which differs between the eyes by about a degree.)
pub fn radar_to_lidar() -> Mat4 {
    mat4_mul(&invert_rigid(&lidar_to_camera(Camera::Right)), &radar_to_camera(Camera::Right))
}

/// Matrix product `a · b`.
pub fn mat4_mul(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut out = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            out[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

/// Applies a homogeneous transform to a point (divides by `w`).
pub fn transform_point(m: &Mat4, p: [f64; 3]) -> [f64; 3] {
    let v = [p[0], p[1], p[2], 1.0];
    let r: [f64; 4] = [0, 1, 2, 3].map(|i| (0..4).map(|j| m[i][j] * v[j]).sum());
    [r[0] / r[3], r[1] / r[3], r[2] / r[3]]
}

/// The inverse of a rigid transform `[[R, t], [0, 1]]` (`R` orthonormal).
pub fn invert_rigid(m: &Mat4) -> Mat4 {
    let mut out = [[0.0; 4]; 4];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = m[j][i];
        }
    }
    for row in out.iter_mut().take(3) {
        row[3] = -(0..3).map(|j| row[j] * m[j][3]).sum::<f64>();
    }
    out[3][3] = 1.0;
    out
}

/// Radial distortion factor `1 + k1·r² + k2·r⁴` for a normalised image point
/// with `r² = x² + y²`. For both ZED eyes this is positive and `r·d(r)` is
/// strictly increasing, so distortion is invertible everywhere.
pub fn distortion_factor(intr: &Intrinsics, r2: f64) -> f64 {
    1.0 + intr.k1 * r2 + intr.k2 * r2 * r2
}

/// Projects a camera-frame point to distorted pixel coordinates
/// (`u = fx·x'·d + cx`, `v = fy·y'·d + cy`, `x' = x/z`, `y' = y/z`), `None` when
/// the point is nearer than [`NEAR_PLANE_M`] (behind the camera). The result may
/// lie outside the image.
pub fn project(intr: &Intrinsics, p_cam: [f64; 3]) -> Option<[f64; 2]> {
    if p_cam[2].is_nan() || p_cam[2] < NEAR_PLANE_M {
        return None;
    }
    let (x, y) = (p_cam[0] / p_cam[2], p_cam[1] / p_cam[2]);
    let d = distortion_factor(intr, x * x + y * y);
    Some([intr.fx * x * d + intr.cx, intr.fy * y * d + intr.cy])
}

/// The normalised, undistorted ray direction `(x', y')` (camera frame, `z = 1`)
/// of a distorted pixel: the inverse of [`project`]'s distortion, by Newton's
/// method on the radius (converges to 1e-12 in a few steps for ZED values).
pub fn unproject(intr: &Intrinsics, pixel: [f64; 2]) -> [f64; 2] {
    let xd = (pixel[0] - intr.cx) / intr.fx;
    let yd = (pixel[1] - intr.cy) / intr.fy;
    let rd = (xd * xd + yd * yd).sqrt();
    if rd < 1e-15 {
        return [xd, yd];
    }
    let mut r = rd;
    for _ in 0..30 {
        let r2 = r * r;
        let f = r * distortion_factor(intr, r2) - rd;
        let df = 1.0 + 3.0 * intr.k1 * r2 + 5.0 * intr.k2 * r2 * r2;
        let step = f / df;
        r -= step;
        if step.abs() < 1e-13 {
            break;
        }
    }
    let s = r / rd;
    [xd * s, yd * s]
}

/// The four footprint corners of a RADIATE BEV box in radar pixels, in the
/// SDK's order: `(x, y)`, `(x + w, y)`, `(x + w, y + h)`, `(x, y + h)`, each
/// turned about the centre by `R(-rotation_deg)` (see the module docs).
pub fn bev_box_corners(position: [f64; 4], rotation_deg: f64) -> [[f64; 2]; 4] {
    let [x, y, w, h] = position;
    let (cx, cy) = (x + w / 2.0, y + h / 2.0);
    let t = (-rotation_deg).to_radians();
    let (s, c) = t.sin_cos();
    [[x, y], [x + w, y], [x + w, y + h], [x, y + h]].map(|[px, py]| {
        let (dx, dy) = (px - cx, py - cy);
        [c * dx - s * dy + cx, s * dx + c * dy + cy]
    })
}

/// The eight corners of the pseudo-3D cuboid of a BEV box in the radar frame
/// (metres): the footprint at [`GROUND_Z_M`] (corners 0..4, in
/// [`bev_box_corners`] order), then the same at `GROUND_Z_M + height_m`.
pub fn bev_box_cuboid(position: [f64; 4], rotation_deg: f64, height_m: f64) -> [[f64; 3]; 8] {
    let foot = bev_box_corners(position, rotation_deg).map(radar_px_to_m);
    let mut out = [[0.0; 3]; 8];
    for (i, m) in foot.iter().enumerate() {
        out[i] = [m[0], m[1], GROUND_Z_M];
        out[i + 4] = [m[0], m[1], GROUND_Z_M + height_m];
    }
    out
}

/// The 12 edges of a cuboid from [`bev_box_cuboid`], as corner index pairs.
pub const CUBOID_EDGES: [(usize, usize); 12] =
    [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)];

/// Axis-aligned image box `[x1, y1, x2, y2]` (camera pixels) bounding the image
/// of a radar-frame cuboid (corners as [`bev_box_cuboid`] orders them), clipped
/// to the image; `None` if nothing of it is in front of the camera or in view.
///
/// Each edge is clipped to the near plane ([`NEAR_PLANE_M`]) and sampled at
/// [`EDGE_SAMPLES`] + 1 points, which are projected with distortion.
pub fn cuboid_to_camera(corners: &[[f64; 3]; 8], camera: Camera) -> Option<[f64; 4]> {
    let m = radar_to_camera(camera);
    let intr = camera.intrinsics();
    let cam = corners.map(|p| transform_point(&m, p));
    let (mut x1, mut y1, mut x2, mut y2) = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
    let mut any = false;
    for (a, b) in CUBOID_EDGES {
        let (mut pa, mut pb) = (cam[a], cam[b]);
        if pa[2] < NEAR_PLANE_M && pb[2] < NEAR_PLANE_M {
            continue;
        }
        // Clip the segment to z >= near.
        if pa[2] < NEAR_PLANE_M || pb[2] < NEAR_PLANE_M {
            let (inside, outside) = if pa[2] >= NEAR_PLANE_M { (pa, pb) } else { (pb, pa) };
            let t = (NEAR_PLANE_M - inside[2]) / (outside[2] - inside[2]);
            let cut = [0, 1, 2].map(|i| inside[i] + t * (outside[i] - inside[i]));
            let cut = [cut[0], cut[1], NEAR_PLANE_M];
            (pa, pb) = (inside, cut);
        }
        for k in 0..=EDGE_SAMPLES {
            let t = k as f64 / EDGE_SAMPLES as f64;
            let p = [0, 1, 2].map(|i| pa[i] + t * (pb[i] - pa[i]));
            if let Some([u, v]) = project(&intr, [p[0], p[1], p[2].max(NEAR_PLANE_M)]) {
                any = true;
                x1 = x1.min(u);
                y1 = y1.min(v);
                x2 = x2.max(u);
                y2 = y2.max(v);
            }
        }
    }
    if !any {
        return None;
    }
    let (w, h) = (CAMERA_WIDTH as f64, CAMERA_HEIGHT as f64);
    let b = [x1.clamp(0.0, w), y1.clamp(0.0, h), x2.clamp(0.0, w), y2.clamp(0.0, h)];
    if b[2] - b[0] <= 0.0 || b[3] - b[1] <= 0.0 { None } else { Some(b) }
}

/// A RADIATE BEV box (radar pixels, rotation in degrees, see the module docs)
/// and an object height (metres) to the axis-aligned box `[x1, y1, x2, y2]` in
/// a camera image (pixels), pseudo-3D as HydraFusion and the SDK do it: the
/// footprint at [`GROUND_Z_M`] and at `GROUND_Z_M + height_m`, projected with
/// distortion, bounding rectangle, clipped to the image. `None` when the box is
/// entirely behind the camera or out of view.
///
/// Unlike the SDK (which shrinks the footprint by an asymmetric 20% for drawing
/// and rounds to integers), the full footprint is used and the result is
/// continuous.
pub fn bev_box_to_camera(position: [f64; 4], rotation_deg: f64, height_m: f64, camera: Camera) -> Option<[f64; 4]> {
    cuboid_to_camera(&bev_box_cuboid(position, rotation_deg, height_m), camera)
}

fn mat3_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

impl Calibration {
    /// RADIATE's `default-calib.yaml` (docs/design.md §8): the rig the simulator
    /// renders and the model pack is trained for.
    ///
    /// ```
    /// let c = ecofusion_types::manifest::Calibration::radiate_default();
    /// assert_eq!(c.radar.size_px, [1152, 1152]);
    /// assert_eq!(c.stereo_tx, -120.7469);
    /// ```
    pub fn radiate_default() -> Self {
        Calibration {
            radar: RadarGrid {
                m_per_px: RADAR_M_PER_PX,
                centre_px: [RADAR_CENTRE_PX, RADAR_CENTRE_PX],
                size_px: [RADAR_SIZE_PX, RADAR_SIZE_PX],
            },
            lidar: LIDAR_EXTRINSICS,
            camera_left: CAMERA_LEFT_EXTRINSICS,
            camera_right: CAMERA_RIGHT_EXTRINSICS,
            camera_left_intrinsics: CAMERA_LEFT_INTRINSICS,
            camera_right_intrinsics: CAMERA_RIGHT_INTRINSICS,
            stereo_tx: STEREO_TX,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn radar_pixels_round_trip() {
        for p in [[0.0, 0.0], [576.0, 576.0], [1151.5, 3.25], [100.0, 900.0]] {
            let back = radar_m_to_px(radar_px_to_m(p));
            assert!((back[0] - p[0]).abs() < 1e-9 && (back[1] - p[1]).abs() < 1e-9);
        }
        // Image-up is forward, image-right is right.
        let m = radar_px_to_m([600.0, 500.0]);
        assert!(m[0] > 0.0 && m[1] > 0.0);
    }

    #[test]
    fn zero_rotation_transform_is_the_sdk_axis_swap() {
        let m = sdk_transform([0.0; 3], [1.0, 2.0, 3.0]);
        // (x, y, z) -> (x, -z, y) + T.
        let p = transform_point(&m, [0.5, 10.0, -1.0]);
        assert_eq!(p, [1.5, 3.0, 13.0]);
    }

    #[test]
    fn rigid_inverse() {
        let m = radar_to_camera(Camera::Left);
        let inv = invert_rigid(&m);
        let p = [3.0, 17.0, -1.2];
        let q = transform_point(&inv, transform_point(&m, p));
        for i in 0..3 {
            assert!((p[i] - q[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn rotation_matches_sdk_composition() {
        // Radar -> right camera: R = -R_right. Check one entry of Mᵀ against a
        // hand computation of C·Rx·Ry·Rz.
        let m = radar_to_camera(Camera::Right);
        let [ax, ay, az] = CAMERA_RIGHT_EXTRINSICS.rotation_deg.map(|d| (-d).to_radians());
        // (C·Rx·Ry·Rz)[0][0] = cos(ay)·cos(az); the 4x4 holds its transpose.
        assert!((m[0][0] - ay.cos() * az.cos()).abs() < 1e-12);
        // (C·Rx·Ry·Rz)[1] is Rx·Ry·Rz's third row: [.., .., cos(ax)·cos(ay)] at [1][2].
        assert!((m[2][1] - ax.cos() * ay.cos()).abs() < 1e-12);
        assert_eq!(m[0][3], -CAMERA_RIGHT_EXTRINSICS.translation[0]);
    }

    #[test]
    fn lidar_frame_agrees_with_both_cameras() {
        let a = radar_to_lidar();
        for cam in Camera::ALL {
            let p = [4.0, 30.0, -1.0];
            let via_lidar = transform_point(&lidar_to_camera(cam), transform_point(&a, p));
            let direct = transform_point(&radar_to_camera(cam), p);
            for i in 0..3 {
                assert!((via_lidar[i] - direct[i]).abs() < 2e-2, "{cam:?} {via_lidar:?} {direct:?}");
            }
        }
    }

    #[test]
    fn distortion_round_trips() {
        for cam in Camera::ALL {
            let intr = cam.intrinsics();
            for px in [[0.0, 0.0], [671.9, 375.9], [300.0, 200.0], [10.0, 370.0], [-200.0, 500.0]] {
                let [x, y] = unproject(&intr, px);
                let back = project(&intr, [x, y, 1.0]).unwrap();
                assert!((back[0] - px[0]).abs() < 1e-6 && (back[1] - px[1]).abs() < 1e-6, "{px:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn corners_follow_sdk_rotation() {
        let c = bev_box_corners([100.0, 100.0, 10.0, 20.0], 90.0);
        // Centre (105, 110); θ = -90°: (dx, dy) -> (dy, -dx).
        // Corner 0: (-5, -10) -> (-10, 5) -> (95, 115).
        assert!((c[0][0] - 95.0).abs() < 1e-9 && (c[0][1] - 115.0).abs() < 1e-9);
        let c0 = bev_box_corners([100.0, 100.0, 10.0, 20.0], 0.0);
        assert_eq!(c0[2], [110.0, 120.0]);
    }

    #[test]
    fn projected_box_is_plausible() {
        let res = RADAR_M_PER_PX;
        let place = |x: f64, y: f64| {
            let [cx, cy] = radar_m_to_px([x, y]);
            let (w, h) = (1.8 / res, 4.5 / res);
            [cx - w / 2.0, cy - h / 2.0, w, h]
        };
        let near = bev_box_to_camera(place(0.0, 10.0), 0.0, 1.5, Camera::Right).unwrap();
        let far = bev_box_to_camera(place(0.0, 40.0), 0.0, 1.5, Camera::Right).unwrap();
        assert!(near[2] - near[0] > 2.0 * (far[2] - far[0]));
        // The ground is below the horizon: the bottom edge of a car lies below cy.
        assert!(far[3] > CAMERA_RIGHT_INTRINSICS.cy && far[1] < CAMERA_RIGHT_INTRINSICS.cy);
        // Far to the side: out of view.
        assert!(bev_box_to_camera(place(60.0, 5.0), 0.0, 1.5, Camera::Right).is_none());
        // Straddling the camera plane: clipped but present, touching an image edge.
        let side = bev_box_to_camera(place(2.5, 1.0), 0.0, 1.5, Camera::Right).unwrap();
        assert!(side[2] >= CAMERA_WIDTH as f64 - 1e-9);
    }

    #[test]
    fn default_calibration_uses_the_constants() {
        let c = Calibration::radiate_default();
        assert_eq!(c.camera_right_intrinsics, CAMERA_RIGHT_INTRINSICS);
        assert_eq!(c.lidar, LIDAR_EXTRINSICS);
        assert_eq!(c.radar.centre_px, [576.0, 576.0]);
    }
}
