//! `hnet diagnose`: what a restored network does with the second view (the cross-view probe),
//! whether its plans find the true match, what the post-processing does to the true disparity,
//! and where one training step's gradient goes.
pub mod cross_view;
pub mod gradients;
pub mod matching;
pub mod post_floor;
