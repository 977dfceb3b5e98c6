//! hnet: H-Net, unsupervised attention-based stereo depth estimation (Huang et al., ICCV 2021),
//! on libtorch through tch-rs. The module layout follows the paper:
//! - [`model`]: Siamese ResNet18 encoder, fusion, Mutual Epipolar Attention, Sinkhorn OT, decoder (§3.1–3.3)
//! - [`warp`] and [`loss`]: view synthesis and the self-supervised loss (§3.4)
//! - [`data`]: the synthetic stereo world, KITTI, Cityscapes, folders of pairs
//! - [`eval`]: depth and disparity metrics and the community's evaluation protocols
//! - [`checkpoint`] and [`inference`]: checkpoint folders, and the network restored from one
//! - [`train`]: the training loop, writing checkpoints, resume
//! - [`diagnose`]: does a network use the second view, do its plans find the match
//! - [`cli`]: the `hnet` subcommands
pub mod allocator;
pub mod checkpoint;
pub mod cli;
pub mod config;
pub mod cpu_kernel;
pub mod data;
pub mod device;
pub mod diagnose;
pub mod eval;
pub mod image_io;
pub mod inference;
pub mod listing;
pub mod loss;
pub mod model;
pub mod profile;
pub mod progress;
pub mod rng;
pub mod train;
pub mod viz;
pub mod warp;
