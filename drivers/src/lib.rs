//! EcoFusion drivers: simulator and replay drivers, over the RADIATE reader
//! of `ecofusion-radiate`.
//!
//! * [`sim`]: the synthetic multimodal driving world that writes sequences in
//!   the RADIATE layout (`ecofusion-sim`).
//! * [`font`]: the 5x7 bitmap font (with a descender row) that labels the
//!   simulator's contact sheet and the service's `ecofusion snapshot`.

pub mod font;
pub mod replay;
pub mod sim;
