//! Which gate predicts the losses: the vocabulary of `DetectionFrame::gate`.

vocabulary! {
    /// The gate of a cycle. The discriminant is the code in
    /// [`crate::DetectionFrame::gate`]; the name is the `--gate` flag's.
    ///
    /// ```
    /// use ecofusion_types::GateKind;
    /// assert_eq!("attention".parse::<GateKind>().unwrap(), GateKind::Attention);
    /// assert_eq!(GateKind::try_from(3).unwrap().name(), "loss");
    /// assert!(GateKind::Deep.needs_features());
    /// ```
    pub enum GateKind (code "gate", name "gate") {
        /// Table by scene kind.
        Knowledge = 0 => "knowledge",
        /// Deep gate (ONNX).
        Deep = 1 => "deep",
        /// Attention gate (ONNX).
        Attention = 2 => "attention",
        /// True losses (evaluation only).
        #[serde(rename = "loss")]
        LossBased = 3 => "loss",
        /// A fixed configuration.
        Fixed = 4 => "fixed",
    }
}

impl Default for GateKind {
    /// The knowledge gate (docs/design.md §5).
    fn default() -> Self {
        GateKind::Knowledge
    }
}

impl GateKind {
    /// Whether the gate needs every available stem's features first.
    pub const fn needs_features(self) -> bool {
        matches!(self, GateKind::Deep | GateKind::Attention)
    }
}
