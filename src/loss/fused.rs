//! Eq. 7's photometric error of a view synthesised by the re-projection sampler (§3.4), and its
//! gradient with respect to the disparity, in one pass over the pixels on the CPU.
//!
//! Why hand-written: through libtorch the same maths is about thirty memory-bound tensor ops per
//! output (sampling, three 3×3 poolings, SSIM's products and quotients, L1, means) and as many
//! again in backward; at 640×192 they took 0.42 s of a 3.3 s fp32 hnet training step, and weigh more
//! in a bf16 one, where the convolutions are fast and the loss stays fp32. Here each image plane is
//! swept row by row, twice (forward, then back through the poolings), with three-row windows
//! that stay in cache.
//!
//! The maths is that of [`super::photometric::photometric_error`] after
//! [`crate::warp::reconstruct`]: bilinear sampling along the row with border padding, SSIM over
//! 3×3 means of a reflection-padded image (C1 = 0.01², C2 = 0.03²),
//! `γ·clamp((1 − SSIM)/2, 0, 1) + (1 − γ)·|I − I*|` averaged over channels and pixels; tests check value and gradient against
//! libtorch's autograd. The images are data: no gradient reaches them.
use super::box3::{mean_of, reflected_neighbours, sum3, sum3_adjoint};
use super::photometric::{C1, C2};
use crate::cpu_kernel::{parallel_map, with_avx2, Scratch};
use tch::{Kind, Tensor};

/// A float tensor's values, row-major, in a scratch buffer.
fn values(t: &Tensor) -> Scratch {
    let mut out = Scratch::new(t.numel());
    t.to_kind(Kind::Float).copy_data(&mut out, t.numel());
    out
}

fn dims(t: &Tensor) -> [usize; 4] {
    let s = t.size();
    assert!(s.len() == 4 && s[2] >= 2 && s[3] >= 2, "images [B, C, H, W] with H, W ≥ 2, got {s:?}");
    [s[0] as usize, s[1] as usize, s[2] as usize, s[3] as usize]
}

/// A target view and the view it is synthesised from, with the target's side of SSIM (3×3
/// means μ and variances σ²), computed once per view and step.
pub struct FusedView {
    x: Scratch,
    mu: Scratch,
    sigma: Scratch,
    source: Scratch,
    dims: [usize; 4],
}

impl FusedView {
    /// `target` and `source` `[B, C, H, W]` on the CPU, H and W at least 2.
    pub fn new(target: &Tensor, source: &Tensor) -> Self {
        let dims = dims(target);
        assert_eq!(dims, self::dims(source), "source and target sizes differ");
        let [_, _, h, w] = dims;
        let x = values(target);
        let (mut mu, mut sigma) = (Scratch::new(x.len()), Scratch::new(x.len()));
        let (mut sx, mut sxx, mut sq) = (Scratch::new(h * w), Scratch::new(h * w), vec![0f32; w]);
        for ((xp, mp), vp) in x.chunks_exact(h * w).zip(mu.chunks_exact_mut(h * w)).zip(sigma.chunks_exact_mut(h * w)) {
            for ((row, s), ss) in xp.chunks_exact(w).zip(sx.chunks_exact_mut(w)).zip(sxx.chunks_exact_mut(w)) {
                sum3(row, s);
                sq.iter_mut().zip(row).for_each(|(q, v)| *q = v * v);
                sum3(&sq, ss);
            }
            for i in 0..h {
                let (up, down) = reflected_neighbours(i, h);
                for j in 0..w {
                    let m = mean_of(sx[up * w + j], sx[i * w + j], sx[down * w + j]);
                    mp[i * w + j] = m;
                    vp[i * w + j] = mean_of(sxx[up * w + j], sxx[i * w + j], sxx[down * w + j]) - m * m;
                }
            }
        }
        FusedView { x, mu, sigma, source: values(source), dims }
    }
}

/// What the forward sweep of one image plane (one image, one channel) leaves for the per-pixel
/// combination over channels and for the backward sweep.
struct PlaneForward {
    /// The reconstruction I* and its derivative with respect to the shift.
    y: Scratch,
    dy: Scratch,
    /// This channel's share of the per-pixel error: (γ·dssim + (1 − γ)·|I − I*|) / C.
    error: Scratch,
    /// ∂error/∂(μ_y, E[y²], E[xy]) (zero where the clamp holds dssim at a bound).
    d_mu: Scratch,
    d_yy: Scratch,
    d_xy: Scratch,
}

/// Row `i` of I*(i, j) = s(i, j + shift) (bilinear, border padding) and its derivative.
#[inline(always)]
fn sample_row(s: &[f32], shift: &[f32], y: &mut [f32], dy: &mut [f32]) {
    let w = s.len();
    let last = (w - 1) as f32;
    for (j, ((y, dy), d)) in y.iter_mut().zip(dy.iter_mut()).zip(shift).enumerate() {
        // grid_sample's border padding clips the coordinate; at and beyond the border the
        // gradient is zero (libtorch's clip_coordinates_set_grad).
        let u = j as f32 + d;
        let (u, inside) = if u <= 0.0 {
            (0.0, false)
        } else if u >= last {
            (last, false)
        } else {
            (u, true)
        };
        let x0 = (u as usize).min(w - 1);
        let f = u - x0 as f32;
        let (a, b) = (s[x0], s[(x0 + 1).min(w - 1)]);
        *y = a + f * (b - a);
        *dy = if inside { b - a } else { 0.0 };
    }
}

/// One row's inputs to SSIM: the target's pixels, μ and σ², the reconstruction, and the 3-tap
/// row sums of y, y² and xy in the rows above, at and below.
struct SsimRow<'a> {
    x: &'a [f32],
    mu: &'a [f32],
    sigma: &'a [f32],
    y: &'a [f32],
    y_sums: [&'a [f32]; 3],
    yy_sums: [&'a [f32]; 3],
    xy_sums: [&'a [f32]; 3],
}

/// One row of the per-channel error and its partials. The outputs are separate `&mut`
/// parameters so the compiler knows they alias nothing it reads, and vectorises the loop.
#[inline(always)]
fn ssim_row(r: &SsimRow, scale: (f32, f32), error: &mut [f32], d_mu: &mut [f32], d_yy: &mut [f32], d_xy: &mut [f32]) {
    let w = error.len();
    let (c1, c2) = (C1 as f32, C2 as f32);
    let (ssim_scale, l1_scale) = scale;
    let (ys, yys, xys) = (r.y_sums.map(|s| &s[..w]), r.yy_sums.map(|s| &s[..w]), r.xy_sums.map(|s| &s[..w]));
    let (x, y, mu, sigma) = (&r.x[..w], &r.y[..w], &r.mu[..w], &r.sigma[..w]);
    let (d_mu, d_yy, d_xy) = (&mut d_mu[..w], &mut d_yy[..w], &mut d_xy[..w]);
    for j in 0..w {
        let (mx, sx) = (mu[j], sigma[j]);
        let my = mean_of(ys[0][j], ys[1][j], ys[2][j]);
        let sy = mean_of(yys[0][j], yys[1][j], yys[2][j]) - my * my;
        let sxy = mean_of(xys[0][j], xys[1][j], xys[2][j]) - mx * my;
        let a = 2.0 * mx * my + c1;
        let b = 2.0 * sxy + c2;
        let c = mx * mx + my * my + c1;
        let d = sx + sy + c2;
        // One division: 1/c = d·inv and 1/d = c·inv.
        let inv = 1.0 / (c * d);
        let ssim = a * b * inv;
        let half = (1.0 - ssim) / 2.0;
        error[j] = ssim_scale * half.clamp(0.0, 1.0) + l1_scale * (x[j] - y[j]).abs();
        // ∂S/∂μ_y, ∂S/∂E[y²], ∂S/∂E[xy] (σ_y² = E[y²] − μ_y², σ_xy = E[xy] − μ_x μ_y), times
        // ∂error/∂S = −γ/(2C) inside the clamp (libtorch's clamp passes the gradient at its bounds).
        let g = if (0.0..=1.0).contains(&half) { -0.5 * ssim_scale } else { 0.0 };
        d_mu[j] = g * (2.0 * mx * (b - a) * inv - 2.0 * my * ssim * (d - c) * inv);
        d_yy[j] = g * (-ssim * c * inv);
        d_xy[j] = g * (2.0 * a * inv);
    }
}

/// Where row `r`'s three rows of sums live in a ring of three slots.
#[inline(always)]
fn ring(r: usize, w: usize) -> std::ops::Range<usize> {
    (r % 3) * 3 * w..(r % 3 + 1) * 3 * w
}

/// The 3-tap row sums of y, y² and xy into `slot` (three rows of `w`), with `prod` as scratch.
#[inline(always)]
fn row_sums(y: &[f32], x: &[f32], prod: &mut [f32], slot: &mut [f32]) {
    let w = y.len();
    let (sy, rest) = slot.split_at_mut(w);
    let (syy, sxy) = rest.split_at_mut(w);
    sum3(y, sy);
    prod.iter_mut().zip(y).for_each(|(p, v)| *p = v * v);
    sum3(prod, syy);
    prod.iter_mut().zip(y.iter().zip(x)).for_each(|(p, (a, b))| *p = a * b);
    sum3(prod, sxy);
}

/// The forward sweep of one plane: `x`, `mu`, `sigma` of the target, `s` of the source, the
/// image's `shift`; `scale` = (γ/C, (1 − γ)/C).
#[inline(always)]
fn plane_forward_body(
    x: &[f32],
    mu: &[f32],
    sigma: &[f32],
    s: &[f32],
    shift: &[f32],
    h: usize,
    w: usize,
    scale: (f32, f32),
) -> PlaneForward {
    let n = h * w;
    let buf = || Scratch::new(n);
    let mut out = PlaneForward { y: buf(), dy: buf(), error: buf(), d_mu: buf(), d_yy: buf(), d_xy: buf() };
    // 3-tap row sums of y, y² and xy for the last three rows, in a ring.
    let mut sums = vec![0f32; 9 * w];
    let mut prod = vec![0f32; w];
    // Row r is sampled and summed at step r, row r − 1 finished (its window is complete). No
    // closures around the loops: they must be compiled inside the AVX2 function.
    for r in 0..=h {
        if r < h {
            let row = r * w..(r + 1) * w;
            sample_row(&s[row.clone()], &shift[row.clone()], &mut out.y[row.clone()], &mut out.dy[row.clone()]);
            row_sums(&out.y[row.clone()], &x[row], &mut prod, &mut sums[ring(r, w)]);
        }
        let Some(i) = r.checked_sub(1) else { continue };
        let (up, down) = reflected_neighbours(i, h);
        let at = |r: usize, k: usize| &sums[ring(r, w)][k * w..(k + 1) * w];
        let window = |k: usize| [at(up, k), at(i, k), at(down, k)];
        let row = i * w..(i + 1) * w;
        let input = SsimRow {
            x: &x[row.clone()],
            mu: &mu[row.clone()],
            sigma: &sigma[row.clone()],
            y: &out.y[row.clone()],
            y_sums: window(0),
            yy_sums: window(1),
            xy_sums: window(2),
        };
        ssim_row(
            &input,
            scale,
            &mut out.error[row.clone()],
            &mut out.d_mu[row.clone()],
            &mut out.d_yy[row.clone()],
            &mut out.d_xy[row],
        );
    }
    out
}

/// One row's inputs to the gradient: the target's pixels, the reconstruction, its derivative, the
/// pixels' weights, and for each of ∂/∂(μ_y, E[y²], E[xy]) the five rows of adjoint 3-tap sums
/// whose total over 9 is what the row's pixels receive through the 3×3 means.
struct GradRow<'a> {
    x: &'a [f32],
    y: &'a [f32],
    dy: &'a [f32],
    weight: &'a [f32],
    pooled: [[&'a [f32]; 5]; 3],
}

/// One row of ∂(mean error)/∂shift; `grad` is a separate `&mut` so the loop vectorises.
#[inline(always)]
fn grad_row(r: &GradRow, l1_scale: f32, grad: &mut [f32]) {
    let w = grad.len();
    let [gm, gyy, gxy] = r.pooled.map(|p| p.map(|s| &s[..w]));
    let (x, y, dy, weight) = (&r.x[..w], &r.y[..w], &r.dy[..w], &r.weight[..w]);
    let m = |p: &[&[f32]; 5], j: usize| (p[0][j] + p[1][j] + p[2][j] + p[3][j] + p[4][j]) * (1.0 / 9.0);
    for j in 0..w {
        let diff = x[j] - y[j];
        // d|x − y|/dy = −sign(x − y).
        let l1 = if diff > 0.0 {
            -1.0
        } else if diff < 0.0 {
            1.0
        } else {
            0.0
        };
        let d_y = m(&gm, j) + 2.0 * y[j] * m(&gyy, j) + x[j] * m(&gxy, j) + weight[j] * l1_scale * l1;
        grad[j] = d_y * dy[j];
    }
}

/// The adjoint 3-tap row sums of the three weighted partials into `slot`, `pre` as scratch.
#[inline(always)]
fn adjoint_row_sums(partials: [&[f32]; 3], weight: &[f32], pre: &mut [f32], slot: &mut [f32]) {
    let w = weight.len();
    for (d, out) in partials.into_iter().zip(slot.chunks_exact_mut(w)) {
        pre.iter_mut().zip(d).zip(weight).for_each(|((p, d), k)| *p = d * k);
        sum3_adjoint(pre, out);
    }
}

/// The backward sweep of one plane: the gradient of the weighted mean error with respect to the
/// shift, given each pixel's `weight` in the mean (zero where the floor won).
#[inline(always)]
fn plane_backward_body(f: &PlaneForward, x: &[f32], weight: &[f32], h: usize, w: usize, l1_scale: f32) -> Scratch {
    // The three partials, weighted, pass back through the 3×3 mean (its adjoint, row by row
    // with a ring of three rows of adjoint 3-tap sums), then through I*'s products, then
    // the sampling.
    let mut sums = vec![0f32; 9 * w];
    let mut pre = vec![0f32; w];
    let mut grad = Scratch::new(h * w);
    let zero = vec![0f32; w];
    for r in 0..=h {
        if r < h {
            let row = r * w..(r + 1) * w;
            let partials = [&f.d_mu[row.clone()], &f.d_yy[row.clone()], &f.d_xy[row.clone()]];
            adjoint_row_sums(partials, &weight[row], &mut pre, &mut sums[ring(r, w)]);
        }
        let Some(i) = r.checked_sub(1) else { continue };
        let at = |r: usize, k: usize| &sums[ring(r, w)][k * w..(k + 1) * w];
        // Row i receives from the windows of rows i − 1, i, i + 1; row 1 also from row 0's
        // window (which reflects it in as row −1), row h − 2 from row h − 1's.
        let part = |k: usize| -> [&[f32]; 5] {
            let up = if i > 0 { at(i - 1, k) } else { &zero };
            let down = if i + 1 < h { at(i + 1, k) } else { &zero };
            let top_fold = if i == 1 { at(0, k) } else { &zero };
            let bottom_fold = if i + 2 == h { at(h - 1, k) } else { &zero };
            [up, at(i, k), down, top_fold, bottom_fold].map(|s| &s[..w])
        };
        let row = i * w..(i + 1) * w;
        let input = GradRow {
            x: &x[row.clone()],
            y: &f.y[row.clone()],
            dy: &f.dy[row.clone()],
            weight: &weight[row.clone()],
            pooled: [part(0), part(1), part(2)],
        };
        grad_row(&input, l1_scale, &mut grad[row]);
    }
    grad
}

with_avx2!(plane_forward, plane_forward_avx2, plane_forward_body, (x: &[f32], mu: &[f32], sigma: &[f32], s: &[f32], shift: &[f32], h: usize, w: usize, scale: (f32, f32)) -> PlaneForward);
with_avx2!(plane_backward, plane_backward_avx2, plane_backward_body, (f: &PlaneForward, x: &[f32], weight: &[f32], h: usize, w: usize, l1_scale: f32) -> Scratch);

/// The mean photometric error (Eq. 7, averaged over channels and pixels) of `view`'s target
/// against its source sampled at `shift [B, 1, H, W]` pixels (I*(x) = source(x + shift)), and its
/// gradient with respect to `shift`. With `floor [B, 1, H, W]` (auto-masking), the per-pixel
/// error is its minimum with `floor`, and pixels where `floor` wins get no gradient.
pub fn photometric_mean_and_grad(
    view: &FusedView,
    shift: &Tensor,
    ssim_weight: f64,
    floor: Option<&Tensor>,
) -> (f64, Tensor) {
    let [b, c, h, w] = view.dims;
    assert_eq!(shift.size(), vec![b as i64, 1, h as i64, w as i64], "shift must be [B, 1, H, W]");
    let plane = h * w;
    let shift = values(shift);
    let floor = floor.map(values);
    let alpha = ssim_weight as f32;
    let scale = (alpha / c as f32, (1.0 - alpha) / c as f32);
    let at = |p: usize| p * plane..(p + 1) * plane;
    let forward = parallel_map((0..b * c).collect(), |p| {
        plane_forward(
            &view.x[at(p)],
            &view.mu[at(p)],
            &view.sigma[at(p)],
            &view.source[at(p)],
            &shift[at(p / c)],
            h,
            w,
            scale,
        )
    });
    // Per pixel: the error summed over channels, its floor, and the pixel's weight in the mean.
    let mut sum = 0f64;
    let mut weight = Scratch::filled(b * plane, 1.0 / (b * plane) as f32);
    let mut error = Scratch::new(plane);
    for bi in 0..b {
        error.iter_mut().for_each(|e| *e = 0.0);
        for f in &forward[bi * c..(bi + 1) * c] {
            error.iter_mut().zip(f.error.iter()).for_each(|(e, v)| *e += v);
        }
        if let Some(fl) = &floor {
            for ((e, f), k) in error.iter_mut().zip(&fl[at(bi)]).zip(&mut weight[at(bi)]) {
                if *f < *e {
                    *e = *f;
                    *k = 0.0;
                }
            }
        }
        sum += error.iter().map(|&e| e as f64).sum::<f64>();
    }
    let mean = sum / (b * plane) as f64;
    let grads = parallel_map(forward.iter().enumerate().collect(), |(p, f)| {
        plane_backward(f, &view.x[at(p)], &weight[at(p / c)], h, w, scale.1)
    });
    let mut grad = Scratch::filled(b * plane, 0.0);
    for (p, g) in grads.iter().enumerate() {
        grad[at(p / c)].iter_mut().zip(g.iter()).for_each(|(a, v)| *a += v);
    }
    (mean, Tensor::from_slice(&grad[..]).view([b as i64, 1, h as i64, w as i64]))
}

/// The mean photometric error as a scalar tensor whose gradient reaches `shift` (and through it
/// the disparity): its value is the fused mean, its gradient the fused gradient.
pub fn photometric_term(view: &FusedView, shift: &Tensor, ssim_weight: f64, floor: Option<&Tensor>) -> Tensor {
    let (mean, grad) = photometric_mean_and_grad(view, shift, ssim_weight, floor);
    ((shift - shift.detach()) * grad).sum(Kind::Float) + mean
}

#[cfg(test)]
#[path = "fused_tests.rs"]
mod tests;
