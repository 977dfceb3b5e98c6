//! View synthesis (§3.4): bilinear sampling along the epipolar line.
