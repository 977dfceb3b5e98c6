//! Propagation ([`super::refine::propagate_on_images`], [`super::refine::propagate_on_features`])
//! as one CPU pass per round. Through libtorch each candidate of each round is a bilinear
//! resampling of the whole map and a dozen whole-map ops (fifty candidates per view for two sweeps
//! of five jumps). Here one pass over each row samples the other view at all five candidates where
//! the row sits in cache (channels-last), writing the planes the similarity needs; libtorch then
//! averages all planes over the window in one pooling, scores them and picks the best; and the
//! rounds only move disparities.
//!
//! Propagation only copies disparities between pixels, so the result is the input disparity at a
//! source pixel that the rounds track; gathering it from the input keeps the gradient the
//! libtorch path gives (to the chosen pixel's disparity, none through the choice).
use super::refine::{box_mean, unit_vectors};
use crate::cpu_kernel::{parallel_map, with_avx2, Scratch};
use tch::{Kind, Tensor};

/// What a candidate's match is scored by.
#[derive(Clone, Copy, Debug)]
pub enum Similarity {
    /// The cosine of learned feature vectors, averaged over `window`×`window` pixels.
    Cosine { window: i64 },
    /// The ZNCC of `patch`×`patch` image windows (`refine.rs`, `window_zncc`).
    Zncc { patch: i64 },
}

/// A map's geometry: `n` images (left views, then right views) of `h`×`w` pixels, `c` channels.
#[derive(Clone, Copy)]
struct Grid {
    n: usize,
    c: usize,
    h: usize,
    w: usize,
}

/// Candidates per pixel and round.
const CANDIDATES: usize = 5;

/// Where candidate disparities come from: the pixel itself, then `jump` pixels to its left,
/// right, top and bottom (clamped at the borders, as replicate padding does).
fn candidate_offsets(jump: i64) -> [(i64, i64); CANDIDATES] {
    [(0, 0), (0, -jump), (0, jump), (-jump, 0), (jump, 0)]
}

/// Propagation of `disp_px [2B, 1, H, W]` (pixels, left views first) on CPU tensors `maps [2B,
/// C, H, W]`: learned features for [`Similarity::Cosine`], images for [`Similarity::Zncc`].
pub fn propagate_cpu(maps: &Tensor, disp_px: &Tensor, similarity: Similarity, jumps: &[i64], sweeps: i64) -> Tensor {
    let s = maps.size();
    let g = Grid { n: s[0] as usize, c: s[1] as usize, h: s[2] as usize, w: s[3] as usize };
    let (n, c, h, w) = (s[0], s[1], s[2], s[3]);
    let maps = maps.detach().to_kind(Kind::Float);
    let (maps, window, stats) = match similarity {
        Similarity::Cosine { window } => (unit_vectors(&maps), window, false),
        Similarity::Zncc { patch } => (maps, patch, true),
    };
    // Per pixel and candidate: the cosine (unit vectors' dot), or for ZNCC the sampled channels,
    // the sum of their squares and their dot with the pixel's own.
    let planes_per = if stats { g.c + 2 } else { 1 };
    let hwc = values(&maps.permute([0, 2, 3, 1]));
    // ZNCC's own-window statistics are the same in every round.
    let own = stats.then(|| {
        let mean = box_mean(maps.shallow_clone(), window);
        let var = (box_mean(maps.square(), window) - mean.square()).sum_dim_intlist(1i64, true, Kind::Float);
        (mean.unsqueeze(1), var.clamp_min(0.0))
    });
    let mut disp = values(&disp_px.detach());
    let plane = g.h * g.w;
    let mut source: Vec<u32> = (0..g.n).flat_map(|_| 0..plane as u32).collect();
    let rows: Vec<(usize, usize)> = (0..g.n).flat_map(|i| (0..g.h).map(move |y| (i, y))).collect();
    for jump in (0..sweeps).flat_map(|_| jumps.iter().copied()) {
        let sampled = parallel_map(rows.clone(), |(i, y)| {
            let mut row = vec![0f32; CANDIDATES * planes_per * g.w];
            sample_row(&hwc, &disp, g, (i, y), jump, stats, &mut row);
            row
        });
        // Each row's [5 · planes, w] into its place in [n, 5 · planes, h, w], which is averaged
        // over the window in one pooling.
        let k = CANDIDATES * planes_per;
        let mut all = Scratch::new(g.n * k * plane);
        for ((i, y), row) in rows.iter().zip(&sampled) {
            for (j, part) in row.chunks_exact(g.w).enumerate() {
                let at = (i * k + j) * plane + y * g.w;
                all[at..at + g.w].copy_from_slice(part);
            }
        }
        let planes = Tensor::from_slice(&all).view([n, k as i64, h, w]);
        let planes = box_mean(planes, window).view([n, CANDIDATES as i64, planes_per as i64, h, w]);
        let score = match &own {
            None => planes.select(2, 0),
            Some((own_mean, own_var)) => {
                let j_mean = planes.narrow(2, 0, c);
                let sum_channels = |t: Tensor| t.sum_dim_intlist(2i64, false, Kind::Float);
                let j_var = (planes.select(2, c) - sum_channels(j_mean.square())).clamp_min(0.0);
                let cov = planes.select(2, c + 1) - sum_channels(&j_mean * own_mean);
                cov / (own_var * j_var).clamp_min(1e-6).sqrt()
            }
        };
        let best = Vec::<i64>::try_from(score.argmax(1, false).reshape([-1])).expect("an int64 index tensor");
        let offsets = candidate_offsets(jump);
        let (prev_disp, prev_source) = (disp.to_vec(), source.clone());
        for (p, &k) in best.iter().enumerate() {
            let (i, y, x) = (p / plane, (p % plane) / g.w, p % g.w);
            let q = i * plane + neighbour(g, y, x, offsets[k as usize]);
            (disp[p], source[p]) = (prev_disp[q], prev_source[q]);
        }
    }
    let index: Vec<i64> = source.iter().map(|&s| s as i64).collect();
    let index = Tensor::from_slice(&index).view([n, 1, plane as i64]).to_device(disp_px.device());
    disp_px.reshape([n, 1, plane as i64]).gather(2, &index, false).view_as(disp_px)
}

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

with_avx2!(sample_row, sample_row_avx2, sample_row_body,
    (hwc: &[f32], disp: &[f32], g: Grid, at: (usize, usize), jump: i64, stats: bool, out: &mut [f32]) -> ());

/// Row `y` of image `i` against the other view at each of its pixels' five candidate disparities:
/// `out [5, planes, w]`, the planes being the dot of the pixel's vector with the sampled one, or
/// with `stats` the sampled channels, the sum of their squares and that dot.
#[inline(always)]
fn sample_row_body(
    hwc: &[f32],
    disp: &[f32],
    g: Grid,
    (i, y): (usize, usize),
    jump: i64,
    stats: bool,
    out: &mut [f32],
) {
    let b = g.n / 2;
    // Left pixels match right ones at x − d; right pixels match left ones at x + d.
    let (other, sign) = if i < b { (i + b, -1.0f32) } else { (i - b, 1.0f32) };
    let plane = g.h * g.w;
    let own_row = &hwc[(i * plane + y * g.w) * g.c..(i * plane + (y + 1) * g.w) * g.c];
    let other_row = &hwc[(other * plane + y * g.w) * g.c..(other * plane + (y + 1) * g.w) * g.c];
    let last = (g.w - 1) as f32;
    let planes = if stats { g.c + 2 } else { 1 };
    let mut sampled = [0f32; 64];
    for (k, &offset) in candidate_offsets(jump).iter().enumerate() {
        let base = k * planes * g.w;
        for x in 0..g.w {
            let own = &own_row[x * g.c..(x + 1) * g.c];
            let d = disp[i * plane + neighbour(g, y, x, offset)];
            // Bilinear sampling with border padding, as `warp::reconstruct`.
            let xs = (x as f32 + sign * d).clamp(0.0, last);
            let x0 = xs.floor() as usize;
            let (frac, x1) = (xs - x0 as f32, (x0 + 1).min(g.w - 1));
            let (v0, v1) = (&other_row[x0 * g.c..(x0 + 1) * g.c], &other_row[x1 * g.c..(x1 + 1) * g.c]);
            if !stats {
                // The dot with the interpolated vector is the interpolation of the two dots.
                out[base + x] = (1.0 - frac) * dot(own, v0) + frac * dot(own, v1);
                continue;
            }
            let j = &mut sampled[..g.c];
            for ((s, a), b) in j.iter_mut().zip(v0).zip(v1) {
                *s = a + frac * (b - a);
            }
            for (ch, &v) in j.iter().enumerate() {
                out[base + ch * g.w + x] = v;
            }
            out[base + g.c * g.w + x] = dot(j, j);
            out[base + (g.c + 1) * g.w + x] = dot(own, j);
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
        let fast = propagate_cpu(&feats, &disp, Similarity::Cosine { window: 3 }, &[8, 2], 2);
        let reference = super::super::refine::propagate_with_libtorch(&feats, &disp, 3, &[8, 2], 2);
        // Scores computed in another order may differ in the last bit and flip a near tie.
        let differ = (fast - reference).abs().gt(1e-6).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
        assert!(differ < 0.005, "{:.2} % of the pixels chose otherwise", 100.0 * differ);
    }

    #[test]
    fn the_kernel_chooses_as_the_libtorch_rounds_do_on_image_windows() {
        tch::manual_seed(8);
        let o = (Kind::Float, Device::Cpu);
        let (images, disp) = (Tensor::rand([4, 3, 12, 40], o), Tensor::rand([4, 1, 12, 40], o) * 12.0);
        let fast = propagate_cpu(&images, &disp, Similarity::Zncc { patch: 5 }, &[8, 2], 2);
        let reference = super::super::refine::propagate_on_images_with_libtorch(&images, &disp, 5, &[8, 2], 2);
        let differ = (fast - reference).abs().gt(1e-6).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
        assert!(differ < 0.005, "{:.2} % of the pixels chose otherwise", 100.0 * differ);
    }

    #[test]
    fn the_gradient_reaches_the_chosen_source_pixels() {
        let (feats, disp) = inputs();
        let disp = disp.set_requires_grad(true);
        let out = propagate_cpu(&feats, &disp, Similarity::Cosine { window: 3 }, &[4], 1);
        out.sum(Kind::Float).backward();
        // Each output pixel adds one to its source's gradient: the gradient counts how often a
        // pixel was chosen, and sums to the number of pixels.
        let grad = disp.grad();
        assert_eq!(grad.sum(Kind::Float).double_value(&[]), disp.numel() as f64);
        let copied = grad.gt(1.0).any().int64_value(&[]);
        assert_eq!(copied, 1, "no pixel's disparity was propagated to another");
    }
}
