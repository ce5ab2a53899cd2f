//! EcoFusion drivers: simulator, RADIATE reader, replay drivers.
//!
//! * [`radiate`]: reads a sequence in the RADIATE layout (real RADIATE or the
//!   simulator's output): time-ordered frames per sensor, annotations, the
//!   SDK's synchronisation, decoding straight into a caller's buffer.
//! * [`sim`]: the synthetic multimodal driving world that writes such
//!   sequences (`ecofusion-sim`).
//! * [`font`]: the 5x7 bitmap font (with a descender row) that labels the
//!   simulator's contact sheet and the service's `ecofusion snapshot`.

pub mod font;
pub mod radiate;
pub mod replay;
pub mod sim;
