//! Driving-context scene kinds (RADIATE's sequence types).

vocabulary! {
    /// The eight scene kinds of RADIATE. The discriminant is the wire code.
    ///
    /// ```
    /// use ecofusion_types::SceneKind;
    /// assert_eq!("fog".parse::<SceneKind>().unwrap(), SceneKind::Fog);
    /// assert!(SceneKind::Fog.bad_weather());
    /// assert!(!SceneKind::Motorway.bad_weather());
    /// ```
    pub enum SceneKind (code "scene", name "scene kind") {
        /// Dense urban traffic, parked cars, pedestrians.
        City = 0 => "city",
        /// Fog: cameras and lidar lose range.
        Fog = 1 => "fog",
        /// A junction with crossing traffic.
        Junction = 2 => "junction",
        /// Multi-lane, fast.
        Motorway = 3 => "motorway",
        /// Night: dark images, glare.
        Night = 4 => "night",
        /// Rain: streaks, blur, lidar clutter.
        Rain = 5 => "rain",
        /// Rural roads: sparse traffic, bicycles.
        Rural = 6 => "rural",
        /// Snow: flakes, low contrast, lidar clutter.
        Snow = 7 => "snow",
    }
}

impl SceneKind {
    /// Whether RADIATE files this kind under bad weather (fog, night, rain,
    /// snow): its training sequences go to `train_good_and_bad_weather`.
    pub const fn bad_weather(self) -> bool {
        matches!(self, SceneKind::Fog | SceneKind::Night | SceneKind::Rain | SceneKind::Snow)
    }
}
