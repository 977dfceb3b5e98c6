//! The self-supervised loss of §3.4.
