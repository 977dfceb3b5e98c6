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
use super::window::{box_mean, unit_vectors};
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
    let n = s[0];
    let maps = maps.detach().to_kind(Kind::Float);
    let (maps, window, stats) = match similarity {
        Similarity::Cosine { window } => (unit_vectors(&maps), window, false),
        Similarity::Zncc { patch } => (maps, patch, true),
    };
    // Per pixel and candidate: the cosine (unit vectors' dot), or for ZNCC the sampled channels,
    // the sum of their squares and their dot with the pixel's own.
    let planes_per = if stats { g.c + 2 } else { 1 };
    let hwc = values(&maps.permute([0, 2, 3, 1]));
    // ZNCC's own-window statistics are the same in every round: means `[n, C, h, w]` and the
    // variance summed over channels `[n, h, w]`.
    let own = stats.then(|| {
        let mean = box_mean(maps.shallow_clone(), window);
        let var = (box_mean(maps.square(), window) - mean.square()).sum_dim_intlist(1i64, false, Kind::Float);
        (values(&mean), values(&var.clamp_min(0.0)))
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
        // Each row's [5 · planes, w] into its place in [n, 5 · planes, h, w], each plane averaged
        // over the window, and each pixel's first best candidate.
        let k = CANDIDATES * planes_per;
        let mut all = Scratch::new(g.n * k * plane);
        for ((i, y), row) in rows.iter().zip(&sampled) {
            for (j, part) in row.chunks_exact(g.w).enumerate() {
                let at = (i * k + j) * plane + y * g.w;
                all[at..at + g.w].copy_from_slice(part);
            }
        }
        let averaged = parallel_map(all.chunks_exact(plane).collect(), |p| window_mean(p, g, window as usize));
        let best = parallel_map(rows.clone(), |(i, y)| {
            let planes = &averaged[i * k..(i + 1) * k];
            let at = |candidate: usize, j: usize, x: usize| planes[candidate * planes_per + j][y * g.w + x];
            (0..g.w)
                .map(|x| {
                    let score = |candidate: usize| match &own {
                        None => at(candidate, 0, x),
                        Some((mean, var)) => {
                            let q = y * g.w + x;
                            let (mut jj, mut cov) = (at(candidate, g.c, x), at(candidate, g.c + 1, x));
                            for ch in 0..g.c {
                                let m = at(candidate, ch, x);
                                jj -= m * m;
                                cov -= m * mean[(i * g.c + ch) * plane + q];
                            }
                            cov / (var[i * plane + q] * jj.max(0.0)).max(1e-6).sqrt()
                        }
                    };
                    let (mut best, mut chosen) = (score(0), 0);
                    for candidate in 1..CANDIDATES {
                        let s = score(candidate);
                        if s > best {
                            (best, chosen) = (s, candidate);
                        }
                    }
                    chosen
                })
                .collect::<Vec<usize>>()
        });
        let best: Vec<usize> = best.concat();
        let offsets = candidate_offsets(jump);
        let (prev_disp, prev_source) = (disp.to_vec(), source.clone());
        for (p, &k) in best.iter().enumerate() {
            let (i, y, x) = (p / plane, (p % plane) / g.w, p % g.w);
            let q = i * plane + neighbour(g, y, x, offsets[k]);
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

with_avx2!(window_mean, window_mean_avx2, window_mean_body, (p: &[f32], g: Grid, window: usize) -> Vec<f32>);

/// The mean of a `g.h`×`g.w` plane over each `window`×`window` neighbourhood, those cut by the
/// border averaging what they hold (libtorch's `avg_pool2d` without counting the padding): a sum
/// along the rows, then down the columns, each over shifted slices that vectorise.
#[inline(always)]
fn window_mean_body(p: &[f32], g: Grid, window: usize) -> Vec<f32> {
    let r = window / 2;
    let span = |i: usize, n: usize| (i.saturating_sub(r), (i + r + 1).min(n));
    let inverse_count =
        |n: usize| -> Vec<f32> { (0..n).map(|i| span(i, n)).map(|(a, b)| 1.0 / (b - a) as f32).collect() };
    let (per_column, per_row) = (inverse_count(g.w), inverse_count(g.h));
    let mut rows = vec![0f32; p.len()];
    for y in 0..g.h {
        let (src, dst) = (&p[y * g.w..(y + 1) * g.w], &mut rows[y * g.w..(y + 1) * g.w]);
        if g.w > 2 * r {
            for t in 0..window {
                for (o, v) in dst[r..g.w - r].iter_mut().zip(&src[t..t + g.w - 2 * r]) {
                    *o += v;
                }
            }
        }
        for x in (0..r.min(g.w)).chain(g.w.saturating_sub(r).max(r)..g.w) {
            let (a, b) = span(x, g.w);
            dst[x] = src[a..b].iter().sum();
        }
        for (o, s) in dst.iter_mut().zip(&per_column) {
            *o *= s;
        }
    }
    let mut out = vec![0f32; p.len()];
    for y in 0..g.h {
        let (a, b) = span(y, g.h);
        let dst = &mut out[y * g.w..(y + 1) * g.w];
        for yy in a..b {
            for (o, v) in dst.iter_mut().zip(&rows[yy * g.w..(yy + 1) * g.w]) {
                *o += v;
            }
        }
        let scale = per_row[y];
        dst.iter_mut().for_each(|o| *o *= scale);
    }
    out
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
        let reference =
            super::super::refine::propagate_with_libtorch(&feats, &disp, Similarity::Cosine { window: 3 }, &[8, 2], 2);
        assert_choices_agree(&fast, &reference);
    }

    /// Scores computed in another order may differ in the last bit and flip a near tie: at most
    /// 0.5 % of the pixels may end with another disparity.
    fn assert_choices_agree(fast: &Tensor, reference: &Tensor) {
        let differ = (fast - reference).abs().gt(1e-6).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
        assert!(differ < 0.005, "{:.2} % of the pixels chose otherwise", 100.0 * differ);
    }

    #[test]
    fn the_kernel_chooses_as_the_libtorch_rounds_do_on_image_windows() {
        tch::manual_seed(8);
        let o = (Kind::Float, Device::Cpu);
        let (images, disp) = (Tensor::rand([4, 3, 12, 40], o), Tensor::rand([4, 1, 12, 40], o) * 12.0);
        let fast = propagate_cpu(&images, &disp, Similarity::Zncc { patch: 5 }, &[8, 2], 2);
        let reference =
            super::super::refine::propagate_with_libtorch(&images, &disp, Similarity::Zncc { patch: 5 }, &[8, 2], 2);
        assert_choices_agree(&fast, &reference);
    }

    #[test]
    fn window_means_equal_libtorchs_pooling_at_every_border() {
        tch::manual_seed(9);
        for (h, w, window) in [(7, 11, 5), (3, 4, 5), (6, 9, 3), (5, 5, 1)] {
            let t = Tensor::rand([1, 1, h, w], (Kind::Float, Device::Cpu));
            let g = Grid { n: 1, c: 1, h: h as usize, w: w as usize };
            let ours = window_mean(&values(&t), g, window as usize);
            let theirs = Vec::<f32>::try_from(box_mean(t, window).reshape([-1])).unwrap();
            let worst = ours.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
            assert!(worst < 1e-5, "{h}x{w} window {window}: off by {worst}");
        }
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
