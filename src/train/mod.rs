//! Training (§3.4, §4.1): the loop, the optimiser with saveable state, checkpoints, validation.
pub mod adam;
pub mod adapt;
pub mod average;
pub mod checkpoint;
pub mod config;
pub mod fit;
pub mod lock;
pub mod matcher;
pub mod source;
pub mod trainer;
pub mod validate;

pub use fit::{default_run_dir, install_interrupt_handler, refuse_existing_run, train, TrainOptions, TrainSummary};
pub use trainer::{Batch, StepLoss, Trainer};
pub use validate::Validation;
