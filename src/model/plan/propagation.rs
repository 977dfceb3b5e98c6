//! Propagation on learned features ([`super::refine::propagate_on_features`]) as one CPU pass per
//! round. Through libtorch each candidate of each round is a bilinear resampling of the whole
//! feature map and a channel sum (fifty per view for two sweeps of five jumps); here each pixel's
//! five candidates are scored where its feature vector sits in cache (features stored
//! channels-last), libtorch averages the score planes over the window and picks the best, and the
//! rounds only move disparities.
//!
//! Propagation only copies disparities between pixels, so the result is the input disparity at a
//! source pixel that the rounds track; gathering it from the input keeps the gradient the
//! libtorch path gives (to the chosen pixel's disparity, none through the choice).
use super::refine::{box_mean, unit_vectors};
use crate::cpu_kernel::{parallel_map, with_avx2, Scratch};
use tch::{Kind, Tensor};

/// A map's geometry: `n` images (left views, then right views) of `h`×`w` pixels, `c` channels.
#[derive(Clone, Copy)]
struct Grid {
    n: usize,
    c: usize,
    h: usize,
    w: usize,
}

/// Where candidate disparities come from: the pixel itself, then `jump` pixels to its left,
/// right, top and bottom (clamped at the borders, as replicate padding does).
fn candidate_offsets(jump: i64) -> [(i64, i64); 5] {
    [(0, 0), (0, -jump), (0, jump), (-jump, 0), (jump, 0)]
}

/// [`super::refine::propagate_on_features`] for CPU tensors: `feats [2B, C, H, W]` (left views
/// first), `disp_px [2B, 1, H, W]` in pixels, cosines averaged over `window`×`window` pixels.
pub fn propagate_cosine_cpu(feats: &Tensor, disp_px: &Tensor, window: i64, jumps: &[i64], sweeps: i64) -> Tensor {
    let s = feats.size();
    let g = Grid { n: s[0] as usize, c: s[1] as usize, h: s[2] as usize, w: s[3] as usize };
    let hwc = values(&unit_vectors(&feats.detach()).permute([0, 2, 3, 1]));
    let mut disp = values(&disp_px.detach());
    let plane = g.h * g.w;
    let mut source: Vec<u32> = (0..g.n).flat_map(|_| 0..plane as u32).collect();
    let rows: Vec<(usize, usize)> = (0..g.n).flat_map(|i| (0..g.h).map(move |y| (i, y))).collect();
    for jump in (0..sweeps).flat_map(|_| jumps.iter().copied()) {
        // Each candidate's cosine at every pixel `[n, 5, h, w]`, averaged over the window, and
        // the first best candidate of each pixel.
        let scores = parallel_map(rows.clone(), |(i, y)| {
            let mut row = vec![0f32; CANDIDATES * g.w];
            score_row(&hwc, &disp, g, (i, y), jump, &mut row);
            row
        });
        let scores: Vec<f32> = scores.concat();
        let (n, h, w) = (g.n as i64, g.h as i64, g.w as i64);
        // Rows were scored as [n, h, 5, w].
        let scores = Tensor::from_slice(&scores).view([n, h, CANDIDATES as i64, w]).permute([0, 2, 1, 3]);
        let best = Vec::<i64>::try_from(box_mean(scores, window).argmax(1, false).reshape([-1]))
            .expect("an int64 index tensor");
        let offsets = candidate_offsets(jump);
        let (prev_disp, prev_source) = (disp.to_vec(), source.clone());
        for (p, &k) in best.iter().enumerate() {
            let (i, y, x) = (p / plane, (p % plane) / g.w, p % g.w);
            let q = i * plane + neighbour(g, y, x, offsets[k as usize]);
            (disp[p], source[p]) = (prev_disp[q], prev_source[q]);
        }
    }
    let index: Vec<i64> = source.iter().map(|&s| s as i64).collect();
    let index = Tensor::from_slice(&index).view([g.n as i64, 1, plane as i64]).to_device(disp_px.device());
    disp_px.reshape([g.n as i64, 1, plane as i64]).gather(2, &index, false).view_as(disp_px)
}

/// Candidates per pixel and round.
const CANDIDATES: usize = 5;

/// The in-image index of the pixel `(dy, dx)` from `(y, x)`, clamped at the borders.
#[inline(always)]
fn neighbour(g: Grid, y: usize, x: usize, (dy, dx): (i64, i64)) -> usize {
    let yy = (y as i64 + dy).clamp(0, g.h as i64 - 1) as usize;
    let xx = (x as i64 + dx).clamp(0, g.w as i64 - 1) as usize;
    yy * g.w + xx
}

/// A float tensor's values, row-major (contiguous copy), in a scratch buffer.
fn values(t: &Tensor) -> Scratch {
    let mut out = Scratch::new(t.numel());
    t.to_kind(Kind::Float).contiguous().copy_data(&mut out, t.numel());
    out
}

with_avx2!(score_row, score_row_avx2, score_row_body,
    (hwc: &[f32], disp: &[f32], g: Grid, at: (usize, usize), jump: i64, out: &mut [f32]) -> ());

/// The cosines `out [5, w]` of row `y` of image `i` with the other view at each of the five
/// candidate disparities of its pixels.
#[inline(always)]
fn score_row_body(hwc: &[f32], disp: &[f32], g: Grid, (i, y): (usize, usize), jump: i64, out: &mut [f32]) {
    let b = g.n / 2;
    // Left pixels match right ones at x − d; right pixels match left ones at x + d.
    let (other, sign) = if i < b { (i + b, -1.0f32) } else { (i - b, 1.0f32) };
    let plane = g.h * g.w;
    let own_row = &hwc[(i * plane + y * g.w) * g.c..(i * plane + (y + 1) * g.w) * g.c];
    let other_row = &hwc[(other * plane + y * g.w) * g.c..(other * plane + (y + 1) * g.w) * g.c];
    let last = (g.w - 1) as f32;
    for (k, &offset) in candidate_offsets(jump).iter().enumerate() {
        for x in 0..g.w {
            let own = &own_row[x * g.c..(x + 1) * g.c];
            let d = disp[i * plane + neighbour(g, y, x, offset)];
            // Bilinear sampling with border padding, as `warp::reconstruct`: the cosine with the
            // interpolated vector is the interpolation of the two cosines.
            let xs = (x as f32 + sign * d).clamp(0.0, last);
            let x0 = xs.floor() as usize;
            let (frac, x1) = (xs - x0 as f32, (x0 + 1).min(g.w - 1));
            let at = |xo: usize| &other_row[xo * g.c..(xo + 1) * g.c];
            out[k * g.w + x] = (1.0 - frac) * dot(own, at(x0)) + frac * dot(own, at(x1));
        }
    }
}

/// The dot product of two equal-length vectors, in eight lanes.
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (u, v) in ca.zip(cb) {
        for k in 0..8 {
            lanes[k] += u[k] * v[k];
        }
    }
    lanes.iter().sum::<f32>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    /// Random unit-ish features and disparities on a pair of 2 images per view.
    fn inputs() -> (Tensor, Tensor) {
        tch::manual_seed(7);
        let o = (Kind::Float, Device::Cpu);
        (Tensor::randn([4, 8, 12, 40], o), Tensor::rand([4, 1, 12, 40], o) * 12.0)
    }

    #[test]
    fn the_kernel_chooses_as_the_libtorch_rounds_do() {
        let (feats, disp) = inputs();
        let fast = propagate_cosine_cpu(&feats, &disp, 3, &[8, 2], 2);
        let reference = super::super::refine::propagate_with_libtorch(&feats, &disp, 3, &[8, 2], 2);
        // Scores computed in another order may differ in the last bit and flip a near tie.
        let differ = (fast - reference).abs().gt(1e-6).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
        assert!(differ < 0.005, "{:.2} % of the pixels chose otherwise", 100.0 * differ);
    }

    #[test]
    fn the_gradient_reaches_the_chosen_source_pixels() {
        let (feats, disp) = inputs();
        let disp = disp.set_requires_grad(true);
        let out = propagate_cosine_cpu(&feats, &disp, 3, &[4], 1);
        out.sum(Kind::Float).backward();
        // Each output pixel adds one to its source's gradient: the gradient counts how often a
        // pixel was chosen, and sums to the number of pixels.
        let grad = disp.grad();
        assert_eq!(grad.sum(Kind::Float).double_value(&[]), disp.numel() as f64);
        let copied = grad.gt(1.0).any().int64_value(&[]);
        assert_eq!(copied, 1, "no pixel's disparity was propagated to another");
    }
}
