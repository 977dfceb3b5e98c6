//! Synthetic KITTI-like stereo world with ground truth.
