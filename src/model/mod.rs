//! The H-Net network (§3.1–3.3).
pub mod attention;
pub mod config;
pub mod decoder;
pub mod depth;
pub mod encoder;
pub mod fusion;
pub mod hnet;
pub mod layers;
pub mod memory;
pub mod output;
pub mod params;
pub mod plan;
pub mod precision;
pub mod predict;
pub mod pretrained;
pub mod sinkhorn;

pub use hnet::{HNet, HNetOutput, Mode};
