//! Training (§3.4, §4.1): the loop, the optimiser with saveable state, checkpoints, validation.
pub mod adam;
pub mod adapt;
pub mod checkpoint;
pub mod trainer;
pub mod validate;

pub use trainer::{install_interrupt_handler, train, TrainOptions, TrainSummary};
