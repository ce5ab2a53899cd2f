//! Object classes (RADIATE's eight), labels 1..=8 (0 is background).

vocabulary! {
    /// An object class. The discriminant is the detector label.
    ///
    /// ```
    /// use ecofusion_types::ObjectClass;
    /// assert_eq!(ObjectClass::try_from(1).unwrap(), ObjectClass::Car);
    /// assert_eq!("group_of_pedestrians".parse::<ObjectClass>().unwrap().label(), 8);
    /// assert_eq!(ObjectClass::Bus.height_m(), 3.0);
    /// ```
    pub enum ObjectClass (code "class label", name "class") {
        /// Passenger car.
        Car = 1 => "car",
        /// Van.
        Van = 2 => "van",
        /// Truck.
        Truck = 3 => "truck",
        /// Bus.
        Bus = 4 => "bus",
        /// Motorbike with rider.
        Motorbike = 5 => "motorbike",
        /// Bicycle with rider.
        Bicycle = 6 => "bicycle",
        /// A single pedestrian.
        Pedestrian = 7 => "pedestrian",
        /// A group of pedestrians annotated as one object.
        GroupOfPedestrians = 8 => "group_of_pedestrians",
    }
}

impl ObjectClass {
    /// Detector label (1..=8).
    pub const fn label(self) -> u32 {
        self as u32
    }

    /// Assumed object height in metres for the pseudo-3D BEV-to-camera
    /// projection (HydraFusion's values, docs/design.md §5).
    pub const fn height_m(self) -> f32 {
        match self {
            ObjectClass::Car => 1.5,
            ObjectClass::Van => 2.0,
            ObjectClass::Truck => 2.5,
            ObjectClass::Bus => 3.0,
            ObjectClass::Motorbike => 1.5,
            ObjectClass::Bicycle => 1.5,
            ObjectClass::Pedestrian => 1.8,
            ObjectClass::GroupOfPedestrians => 1.8,
        }
    }
}
