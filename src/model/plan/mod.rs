//! Beyond the paper: `hnet-plan`'s stages around the network. The band and the read-out turn the
//! 1/8 attention block's transport plan into a disparity; the feature-grid and learned
//! full-resolution steps refine it with trained features, and the iterative refinement and the learned
//! edge refinement correct it (the network); the median, fills,
//! image-window propagation and left-right check post-process its output without weights
//! (docs/hnet-plan.md lists which is which).
pub mod band;
pub mod consistency;
pub mod convex;
pub mod correlation;
pub mod edge;
pub mod fine;
pub mod iterative;
pub mod learned_fill;
pub mod median;
pub mod occlusion;
pub mod padding;
pub mod post;
pub mod propagation;
pub mod readout;
pub mod refine;
pub mod row_attention;
pub mod window;
