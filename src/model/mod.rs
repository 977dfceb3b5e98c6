//! The H-Net network (§3.1–3.3).
pub mod attention;
pub mod band;
pub mod config;
pub mod consistency;
pub mod decoder;
pub mod depth;
pub mod encoder;
pub mod fusion;
pub mod hnet;
pub mod layers;
pub mod median;
pub mod memory;
pub mod occlusion;
pub mod padding;
pub mod params;
pub mod precision;
pub mod pretrained;
pub mod readout;
pub mod refine;
pub mod sinkhorn;

pub use hnet::{HNet, HNetOutput, Mode};
