//! The H-Net network (§3.1–3.3).
pub mod depth;
