//! The 3×3 means of SSIM (Eq. 7) over a reflection-padded plane, as the fused photometric kernel
//! (`fused.rs`) sweeps them: 3-tap row sums, their adjoint for the backward pass, and the
//! vertical step that combines three rows.

/// Row `i`'s vertical neighbours in a reflection-padded plane of `h` rows (row −1 is row 1, row h
/// is row h − 2).
#[inline(always)]
pub(super) fn reflected_neighbours(i: usize, h: usize) -> (usize, usize) {
    (if i == 0 { 1 } else { i - 1 }, if i == h - 1 { h - 2 } else { i + 1 })
}

/// The 3-tap sum of a row with reflected ends (`s[−1] = s[1]`, `s[w] = s[w−2]`); `w ≥ 2`.
#[inline(always)]
pub(super) fn sum3(s: &[f32], r: &mut [f32]) {
    let w = s.len();
    r[0] = s[0] + 2.0 * s[1];
    for ((o, a), (b, c)) in r[1..w - 1].iter_mut().zip(&s[..w - 2]).zip(s[1..w - 1].iter().zip(&s[2..])) {
        *o = a + b + c;
    }
    r[w - 1] = s[w - 1] + 2.0 * s[w - 2];
}

/// The adjoint of [`sum3`]: what each input receives from the sums it is in (next to an end,
/// the reflected neighbour's sum counts it twice).
#[inline(always)]
pub(super) fn sum3_adjoint(g: &[f32], r: &mut [f32]) {
    let w = g.len();
    r[0] = g[0] + g[1];
    for ((o, a), (b, c)) in r[1..w - 1].iter_mut().zip(&g[..w - 2]).zip(g[1..w - 1].iter().zip(&g[2..])) {
        *o = a + b + c;
    }
    r[w - 1] = g[w - 2] + g[w - 1];
    r[1] += g[0];
    r[w - 2] += g[w - 1];
}

/// `(a + b + c) / 9`: the vertical step of a 3×3 mean from three rows of 3-tap sums.
#[inline(always)]
pub(super) fn mean_of(a: f32, b: f32, c: f32) -> f32 {
    (a + b + c) * (1.0 / 9.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reflected 3-tap sum of a row, written out by index.
    fn sum3_by_hand(s: &[f32]) -> Vec<f32> {
        let w = s.len() as i64;
        let reflect = |i: i64| i.abs().min(2 * w - 2 - i) as usize;
        (0..w).map(|i| s[reflect(i - 1)] + s[reflect(i)] + s[reflect(i + 1)]).collect()
    }

    #[test]
    fn sum3_matches_the_reflected_sum_and_its_adjoint_is_its_transpose() {
        for w in [2usize, 3, 7] {
            let s: Vec<f32> = (0..w).map(|i| (i * i) as f32 + 0.5).collect();
            let g: Vec<f32> = (0..w).map(|i| 1.0 - 0.3 * i as f32).collect();
            let (mut r, mut a) = (vec![0.0; w], vec![0.0; w]);
            sum3(&s, &mut r);
            assert_eq!(r, sum3_by_hand(&s), "w = {w}");
            // <sum3(s), g> = <s, sum3_adjoint(g)> for every s and g.
            sum3_adjoint(&g, &mut a);
            let lhs: f32 = r.iter().zip(&g).map(|(x, y)| x * y).sum();
            let rhs: f32 = s.iter().zip(&a).map(|(x, y)| x * y).sum();
            assert!((lhs - rhs).abs() < 1e-4 * lhs.abs().max(1.0), "w = {w}: {lhs} against {rhs}");
        }
        assert_eq!(reflected_neighbours(0, 4), (1, 1));
        assert_eq!(reflected_neighbours(3, 4), (2, 2));
        assert!((mean_of(1.0, 2.0, 6.0) - 1.0).abs() < 1e-6);
    }
}
