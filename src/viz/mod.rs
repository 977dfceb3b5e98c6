//! Pictures people would rather look at than read: attention along the epipolar line, training curves.
pub mod attention;
pub mod draw;
pub mod plot;
