//! Depth pictures: matplotlib's magma colour map on inverse depth, as monodepth2 draws them.
use super::images::to_vec_f32;
use anyhow::Result;
use tch::Tensor;

/// matplotlib's magma colour map (its 256-entry table, via `colorous`), x in [0, 1]; NaN → 0.
pub fn magma(x: f32) -> [u8; 3] {
    let x = if x.is_finite() { x.clamp(0.0, 1.0) } else { 0.0 };
    colorous::MAGMA.eval_continuous(x as f64).as_array()
}

/// Colour-maps an inverse-depth-like map `[H, W]` (near = large = bright), normalised by its
/// 95th percentile as monodepth2's pictures are, into an RGB tensor `[3, H, W]` in [0, 1].
pub fn colorize_inverse(inv: &Tensor) -> Result<Tensor> {
    let (h, w) = inv.size2()?;
    let v = to_vec_f32(inv)?;
    let mut sorted: Vec<f32> = v.iter().copied().filter(|x| x.is_finite()).collect();
    sorted.sort_by(f32::total_cmp);
    let lo = sorted.first().copied().unwrap_or(0.0);
    let hi =
        sorted.get(((sorted.len() as f32 * 0.95) as usize).min(sorted.len().saturating_sub(1))).copied().unwrap_or(1.0);
    let span = (hi - lo).max(1e-12);
    let mut rgb = Vec::with_capacity(v.len() * 3);
    for x in &v {
        let c = magma((x - lo) / span);
        rgb.extend(c.iter().map(|&b| b as f32 / 255.0));
    }
    Ok(Tensor::from_slice(&rgb).view([h, w, 3]).permute([2, 0, 1]).contiguous())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn magma_is_matplotlibs_table() {
        // matplotlib 3.11's _magma_data rows 0, 64, 128, 191 and 255, × 255 and rounded (the old
        // 6-anchor approximation was 18 units off at some of them).
        for (k, rgb) in
            [(0, [0, 0, 4]), (64, [81, 18, 124]), (128, [183, 55, 121]), (191, [251, 135, 97]), (255, [252, 253, 191])]
        {
            let got = magma(k as f32 / 255.0);
            let off = got.iter().zip(rgb).map(|(&a, b)| (a as i32 - b).abs()).max().unwrap();
            assert!(off <= 1, "row {k}: {got:?}, matplotlib {rgb:?}");
        }
        assert_eq!(magma(f32::NAN), magma(0.0));
    }
}
