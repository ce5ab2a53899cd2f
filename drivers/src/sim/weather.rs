//! Every degradation strength of the simulator, in one parameter struct per
//! scene kind ([`Degradation::for_scene`]). Renderers read these fields and
//! nothing else; there are no effect strengths elsewhere.
//!
//! The premise (the paper's): no sensor is best everywhere. Cameras are
//! sharpest in clear daylight and lose contrast with range in fog, go dark
//! with glare at night, get streaks and blur in rain, flakes and low contrast
//! in snow. Lidar loses returns with range and gains near-range clutter in
//! fog, rain and snow. Radar is weather-robust but coarse and speckled, with
//! clutter and multipath among buildings.

use ecofusion_types::SceneKind;

/// Camera effects.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraEffects {
    /// Fog extinction coefficient β, 1/m: a surface at distance d keeps
    /// `exp(-β d)` of its radiance and takes the rest from `airlight`.
    pub extinction_per_m: f32,
    /// Airlight colour (linear 0..1).
    pub airlight: [f32; 3],
    /// Sky colour at the horizon (linear 0..1).
    pub sky: [f32; 3],
    /// Daylight on the scene, multiplier (1 = clear day).
    pub daylight: f32,
    /// Strength of the ego vehicle's headlights (0 = off).
    pub ego_headlights: f32,
    /// Street-lamp light pools (0 = none).
    pub street_lamps: f32,
    /// Whether vehicles show head- and tail-lights.
    pub vehicle_lamps: bool,
    /// Bloom strength around oncoming headlights (0 = none).
    pub glare: f32,
    /// Gaussian sensor noise σ (0..1 scale).
    pub noise_sigma: f32,
    /// Box-blur radius in pixels (0 = sharp).
    pub blur_radius: usize,
    /// Rain streaks per frame.
    pub rain_streaks: u32,
    /// Opacity of a rain streak.
    pub streak_alpha: f32,
    /// Snow flakes per frame.
    pub snow_flakes: u32,
    /// Mix towards mid grey, 0..1 (global contrast loss).
    pub contrast_loss: f32,
    /// How white the ground and roofs are (snow cover), 0..1.
    pub snow_cover: f32,
}

/// Lidar effects.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarEffects {
    /// Extinction coefficient α, 1/m: a return from range r survives with
    /// probability `exp(-2 α r)` (two-way).
    pub extinction_per_m: f32,
    /// Spurious near-range returns per revolution (fog backscatter, drops, flakes).
    pub clutter_points: u32,
    /// Farthest range of the clutter, metres.
    pub clutter_range_m: f32,
    /// Range noise σ, metres.
    pub range_noise_m: f32,
}

/// Radar effects.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadarEffects {
    /// Mean of the Rayleigh noise floor, grey levels.
    pub noise_floor: f32,
    /// Multiplier on every return (rain attenuation).
    pub attenuation: f32,
    /// Random clutter blobs per frame (side lobes, small unannotated reflectors).
    pub clutter_blobs: u32,
    /// Strength of multipath ghosts of vehicles mirrored in building walls (0 = none).
    pub multipath: f32,
    /// Speckle: each return pixel is scaled by `1 + speckle·(u − 0.5)·2`, u uniform.
    pub speckle: f32,
}

/// All degradation strengths of one scene kind.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Degradation {
    /// Cameras.
    pub camera: CameraEffects,
    /// Lidar.
    pub lidar: LidarEffects,
    /// Radar.
    pub radar: RadarEffects,
}

const CLEAR_CAMERA: CameraEffects = CameraEffects {
    extinction_per_m: 0.0015,
    airlight: [0.78, 0.82, 0.88],
    sky: [0.55, 0.70, 0.92],
    daylight: 1.0,
    ego_headlights: 0.0,
    street_lamps: 0.0,
    vehicle_lamps: false,
    glare: 0.0,
    noise_sigma: 0.008,
    blur_radius: 0,
    rain_streaks: 0,
    streak_alpha: 0.0,
    snow_flakes: 0,
    contrast_loss: 0.0,
    snow_cover: 0.0,
};

const CLEAR_LIDAR: LidarEffects =
    LidarEffects { extinction_per_m: 0.0, clutter_points: 0, clutter_range_m: 0.0, range_noise_m: 0.015 };

const CLEAR_RADAR: RadarEffects =
    RadarEffects { noise_floor: 11.0, attenuation: 1.0, clutter_blobs: 40, multipath: 0.0, speckle: 0.8 };

impl Degradation {
    /// Clear daylight, open road: the reference every test compares against.
    pub const fn clear() -> Self {
        Degradation { camera: CLEAR_CAMERA, lidar: CLEAR_LIDAR, radar: CLEAR_RADAR }
    }

    /// The degradations of a scene kind.
    ///
    /// ```
    /// use ecofusion_drivers::sim::weather::Degradation;
    /// use ecofusion_types::SceneKind;
    /// let fog = Degradation::for_scene(SceneKind::Fog);
    /// assert!(fog.camera.extinction_per_m > 10.0 * Degradation::clear().camera.extinction_per_m);
    /// assert_eq!(fog.radar.attenuation, 1.0);
    /// ```
    pub const fn for_scene(kind: SceneKind) -> Self {
        let c = CLEAR_CAMERA;
        let l = CLEAR_LIDAR;
        let r = CLEAR_RADAR;
        match kind {
            SceneKind::Rural => Degradation { camera: c, lidar: l, radar: RadarEffects { clutter_blobs: 60, ..r } },
            SceneKind::Motorway => Degradation { camera: c, lidar: l, radar: RadarEffects { multipath: 0.1, ..r } },
            SceneKind::City => Degradation {
                camera: c,
                lidar: l,
                radar: RadarEffects { clutter_blobs: 160, multipath: 0.45, noise_floor: 13.0, ..r },
            },
            SceneKind::Junction => Degradation {
                camera: c,
                lidar: l,
                radar: RadarEffects { clutter_blobs: 220, multipath: 0.55, noise_floor: 14.0, ..r },
            },
            SceneKind::Fog => Degradation {
                camera: CameraEffects {
                    extinction_per_m: 0.055,
                    airlight: [0.74, 0.75, 0.76],
                    sky: [0.74, 0.75, 0.76],
                    daylight: 0.8,
                    noise_sigma: 0.012,
                    contrast_loss: 0.1,
                    ..c
                },
                // Fog droplets are far larger than 905 nm, so the lidar's extinction
                // is the camera's (Kim et al. 2001: q = 0 below 500 m visibility).
                lidar: LidarEffects { extinction_per_m: 0.055, clutter_points: 3500, clutter_range_m: 9.0, ..l },
                // 77 GHz attenuation in fog is negligible: radar as in clear weather.
                radar: RadarEffects { clutter_blobs: 60, ..r },
            },
            SceneKind::Night => Degradation {
                camera: CameraEffects {
                    extinction_per_m: 0.004,
                    airlight: [0.02, 0.02, 0.03],
                    sky: [0.01, 0.012, 0.025],
                    daylight: 0.04,
                    ego_headlights: 1.1,
                    street_lamps: 0.35,
                    vehicle_lamps: true,
                    glare: 1.6,
                    noise_sigma: 0.035,
                    ..c
                },
                lidar: l,
                radar: RadarEffects { clutter_blobs: 160, multipath: 0.45, noise_floor: 13.0, ..r },
            },
            SceneKind::Rain => Degradation {
                camera: CameraEffects {
                    extinction_per_m: 0.012,
                    airlight: [0.55, 0.57, 0.6],
                    sky: [0.5, 0.52, 0.56],
                    daylight: 0.6,
                    vehicle_lamps: true,
                    glare: 0.5,
                    noise_sigma: 0.015,
                    blur_radius: 2,
                    rain_streaks: 700,
                    streak_alpha: 0.35,
                    contrast_loss: 0.25,
                    ..c
                },
                lidar: LidarEffects { extinction_per_m: 0.006, clutter_points: 1200, clutter_range_m: 12.0, ..l },
                radar: RadarEffects { noise_floor: 14.0, attenuation: 0.85, clutter_blobs: 90, multipath: 0.1, ..r },
            },
            SceneKind::Snow => Degradation {
                camera: CameraEffects {
                    extinction_per_m: 0.02,
                    airlight: [0.86, 0.87, 0.9],
                    sky: [0.82, 0.83, 0.86],
                    daylight: 0.9,
                    noise_sigma: 0.012,
                    blur_radius: 1,
                    snow_flakes: 900,
                    contrast_loss: 0.35,
                    snow_cover: 0.8,
                    ..c
                },
                lidar: LidarEffects { extinction_per_m: 0.014, clutter_points: 2800, clutter_range_m: 15.0, ..l },
                radar: RadarEffects { noise_floor: 12.5, attenuation: 0.93, clutter_blobs: 100, ..r },
            },
        }
    }
}
