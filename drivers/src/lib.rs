//! EcoFusion drivers: simulator, RADIATE reader, replay drivers.
