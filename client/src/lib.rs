//! EcoFusion client API (see the crate docs once written).
