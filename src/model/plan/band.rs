//! Band-limited matching for a rectified pair: a left pixel at x can only match right
//! pixels at x − d with 0 ≤ d ≤ d_max, and a right pixel at x only left pixels at x + d. Matches
//! outside the band get no weight in MEA's softmax (Eq. 2) or OT's plan (Eq. 4–5).
use tch::{Device, Kind, Tensor};

/// Largest disparity in pixels of a `width`-wide row for a band of `band` × width (0 = no band).
pub fn band_pixels(band: f64, width: i64) -> Option<i64> {
    (band > 0.0).then(|| ((band * width as f64).ceil() as i64).min(width - 1).max(1))
}

/// Inadmissible matches of a pair batch laid out as the attention blocks do (`x1` = [left; right],
/// `x2` = [right; left]), as a boolean `[2, 1, P, P]`: index 0 is l→r (rows: left x_j, columns:
/// right x_k, allowed 0 ≤ x_j − x_k ≤ d_max), index 1 is r→l (allowed 0 ≤ x_k − x_j ≤ d_max).
pub fn outside_band(width: i64, d_max: i64, device: Device) -> Tensor {
    let x = Tensor::arange(width, (Kind::Int64, device));
    let shift = x.unsqueeze(1) - x.unsqueeze(0); // x_j − x_k
    let l_to_r = shift.lt(0).logical_or(&shift.gt(d_max));
    let r_to_l = l_to_r.transpose(0, 1);
    Tensor::stack(&[l_to_r, r_to_l], 0).unsqueeze(1)
}

/// `scores [G, P, P]` of a pair batch (first G/2 groups l→r) with the entries outside the band
/// replaced by `fill`.
pub fn mask_outside(scores: &Tensor, outside: &Tensor, fill: f64) -> Tensor {
    let s = scores.size();
    scores.view([2, s[0] / 2, s[1], s[2]]).masked_fill(outside, fill).view([s[0], s[1], s[2]])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn band_allows_exactly_the_admissible_shifts() {
        let out = outside_band(6, 2, Device::Cpu);
        for j in 0..6i64 {
            for k in 0..6i64 {
                let lr_ok = (0..=2).contains(&(j - k));
                let rl_ok = (0..=2).contains(&(k - j));
                assert_eq!(out.int64_value(&[0, 0, j, k]) == 0, lr_ok, "l→r {j} {k}");
                assert_eq!(out.int64_value(&[1, 0, j, k]) == 0, rl_ok, "r→l {j} {k}");
            }
        }
        assert_eq!(band_pixels(0.0, 40), None);
        assert_eq!(band_pixels(0.3, 40), Some(12));
    }
}
