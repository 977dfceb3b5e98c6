//! Training loop, checkpoints, resume.
