//! Entropic optimal transport (Eq. 4–5) solved by unrolled Sinkhorn iterations, differentiable end
//! to end (autograd flows through every iteration to the cost and to the masses). The iterations run
//! as matrix–vector scalings of the kernel K = exp(−C/ε) when it fits in floating point (the case for
//! H-Net's costs e^{1−sim} ∈ [1, e²] at ε = 0.1): two batched mat-vecs per iteration, and backward
//! keeps only vectors. Otherwise (tiny ε) they run in the log domain, which cannot overflow.
use tch::Tensor;

/// Transport plan `M [G, P, Q]` minimising ⟨M, C⟩ − ε H(M) subject to `Σ_k M[g,j,k] = mu[g,j]`
/// and `Σ_j M[g,j,k] = nu[g,k]` (Eq. 5), after `iters` alternating updates of the duals.
///
/// `cost [G, P, Q]`, `mu [G, P]`, `nu [G, Q]` (each summing to the same total per group).
/// After the last update the column sums equal `nu` exactly and the row sums approach `mu`.
pub fn sinkhorn_log(cost: &Tensor, mu: &Tensor, nu: &Tensor, eps: f64, iters: i64) -> Tensor {
    let log_k = cost / (-eps);
    // Shifting a row or a column of log K changes only that dual, not the plan. After the row
    // maxima and then the column maxima are subtracted, every row and column of K peaks at 1, so
    // the scalings stay within a few orders of the masses; a group-wide shift leaves a row that
    // matches nothing well at e^{−64} (ε = 0.1), and backward squares its 1e27 scaling to inf.
    let log_k = &log_k - log_k.amax([2], true);
    let log_k = &log_k - log_k.amax([1], true);
    match sinkhorn_scaling(&log_k.exp(), mu, nu, iters) {
        Some(plan) => plan,
        None => sinkhorn_log_domain(&log_k, mu, nu, iters),
    }
}

/// [`sinkhorn_log`] with an occlusion bin (SuperGlue, Sarlin et al. 2020; STTR): one extra row and
/// column that any position may send its mass to at `bin_cost` (a scalar tensor, learnable), with
/// mass ½ on each bin against ½ on the real positions, so every position can go unmatched. A left
/// pixel whose match lies outside the right image (or is hidden) no longer has to push its mass
/// onto its neighbours' matches. Returns the `[G, P, Q]` plan between real positions, ×2 so that
/// a fully matched group keeps the total mass 1 that the plan without bins has.
pub fn sinkhorn_with_bin(cost: &Tensor, mu: &Tensor, nu: &Tensor, bin_cost: &Tensor, eps: f64, iters: i64) -> Tensor {
    let (g, p, q) = cost.size3().expect("[G, P, Q] cost");
    let opts = (cost.kind(), cost.device());
    let bin = bin_cost.to_kind(cost.kind());
    let column = Tensor::ones([g, p, 1], opts) * &bin;
    let row = Tensor::ones([g, 1, q + 1], opts) * &bin;
    let augmented = Tensor::cat(&[Tensor::cat(&[cost.shallow_clone(), column], 2), row], 1);
    let half = Tensor::full([g, 1], 1.0, opts);
    let mu = Tensor::cat(&[mu.shallow_clone(), half.shallow_clone()], 1) * 0.5;
    let nu = Tensor::cat(&[nu.shallow_clone(), half], 1) * 0.5;
    sinkhorn_log(&augmented, &mu, &nu, eps, iters).narrow(1, 0, p).narrow(2, 0, q) * 2.0
}

/// Largest scaling u or v the fast path accepts. With K's rows and columns peaking at 1, a
/// feasible problem keeps u ≲ 1 and v ≲ P; masses a band cannot carry (a column reachable only
/// from rows with almost no mass) make them grow geometrically, and backward, which divides by
/// K v and Kᵀ u, overflows long before the plan itself does.
const MAX_SCALING: f64 = 1e6;

/// `K v` and `Kᵀ u` for `K [G, P, Q]`, as a product and a sum: for one vector per group this is
/// 3× faster on a CPU than the batched matrix product, whose kernels are built for wide right
/// sides.
fn k_times(k: &Tensor, v: &Tensor) -> Tensor {
    (k * v.unsqueeze(1)).sum_dim_intlist(2i64, false, k.kind())
}

fn kt_times(k: &Tensor, u: &Tensor) -> Tensor {
    (k * u.unsqueeze(2)).sum_dim_intlist(1i64, false, k.kind())
}

/// Sinkhorn–Knopp scaling `u = mu / K v`, `v = nu / Kᵀ u` from `v = 1`, the same iterates as the
/// log-domain updates below; None when a scaling is not finite (K's entries under- or overflow)
/// or exceeds [`MAX_SCALING`].
fn sinkhorn_scaling(k: &Tensor, mu: &Tensor, nu: &Tensor, iters: i64) -> Option<Tensor> {
    let mut v = Tensor::ones_like(nu);
    let mut u = Tensor::ones_like(mu);
    for _ in 0..iters {
        u = mu / k_times(k, &v);
        v = nu / kt_times(k, &u);
    }
    // One sync: the largest scaling is NaN or inf when any is, and fails the comparison then; with
    // finite scalings up to the bound and K in [0, 1], the plan is finite too.
    let largest = tch::no_grad(|| u.max().maximum(&v.max()).double_value(&[]));
    (largest <= MAX_SCALING).then(|| u.unsqueeze(2) * k * v.unsqueeze(1))
}

/// The same iterations on the duals f = log u, g = log v (logsumexp instead of mat-vecs).
fn sinkhorn_log_domain(log_k: &Tensor, mu: &Tensor, nu: &Tensor, iters: i64) -> Tensor {
    // Masses may be zero after ReLU; a floor keeps log finite without changing the plan visibly.
    let log_mu = mu.clamp_min(1e-30).log();
    let log_nu = nu.clamp_min(1e-30).log();
    let mut f = Tensor::zeros_like(&log_mu);
    let mut g = Tensor::zeros_like(&log_nu);
    for _ in 0..iters {
        f = &log_mu - (log_k + g.unsqueeze(1)).logsumexp([2], false);
        g = &log_nu - (log_k + f.unsqueeze(2)).logsumexp([1], false);
    }
    (log_k + f.unsqueeze(2) + g.unsqueeze(1)).exp()
}

/// Largest absolute deviation of the plan's row and column sums from the masses.
pub fn marginal_error(plan: &Tensor, mu: &Tensor, nu: &Tensor) -> (f64, f64) {
    let rows = (plan.sum_dim_intlist(2i64, false, plan.kind()) - mu).abs().max().double_value(&[]);
    let cols = (plan.sum_dim_intlist(1i64, false, plan.kind()) - nu).abs().max().double_value(&[]);
    (rows, cols)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn masses(g: i64, n: i64, seed: i64) -> Tensor {
        tch::manual_seed(seed);
        let m = Tensor::rand([g, n], (Kind::Double, Device::Cpu)) + 0.1;
        &m / m.sum_dim_intlist(1i64, true, Kind::Double)
    }

    #[test]
    fn marginals_are_met() {
        tch::manual_seed(0);
        let cost = (Tensor::rand([3, 7, 7], (Kind::Double, Device::Cpu)) * -2.0 + 1.0).exp();
        let (mu, nu) = (masses(3, 7, 1), masses(3, 7, 2));
        let plan = sinkhorn_log(&cost, &mu, &nu, 0.1, 200);
        let (r, c) = marginal_error(&plan, &mu, &nu);
        assert!(r < 1e-6 && c < 1e-9, "row err {r}, col err {c}");
        assert!(plan.min().double_value(&[]) >= 0.0);
    }

    #[test]
    fn scaling_and_log_domain_give_the_same_plan() {
        tch::manual_seed(6);
        let cost = (Tensor::rand([4, 9, 9], (Kind::Double, Device::Cpu)) * -2.0 + 1.0).exp();
        let (mu, nu) = (masses(4, 9, 7), masses(4, 9, 8));
        let log_k = &cost / -0.1;
        let fast = sinkhorn_scaling(&log_k.exp(), &mu, &nu, 10).expect("finite at eps 0.1");
        let slow = sinkhorn_log_domain(&log_k, &mu, &nu, 10);
        assert!((fast - slow).abs().max().double_value(&[]) < 1e-12);
    }

    #[test]
    fn finite_for_extreme_similarities() {
        // ε tiny against a cost spread of e²−1: naive exp(−C/ε) underflows to 0 everywhere.
        let sim = Tensor::from_slice(&[1.0f32, -1.0, -1.0, 1.0, -1.0, 1.0, 1.0, 1.0, -1.0]).view([1, 3, 3]);
        let cost = (sim.neg() + 1.0).exp();
        let u = Tensor::full([1, 3], 1.0 / 3.0, (Kind::Float, Device::Cpu));
        for eps in [1e-4, 1e-2, 10.0] {
            let plan = sinkhorn_log(&cost, &u, &u, eps, 50);
            assert!(plan.isfinite().all().int64_value(&[]) == 1, "eps {eps}");
            let (_, c) = marginal_error(&plan, &u, &u);
            assert!(c < 1e-5, "eps {eps}: col err {c}");
        }
        let z = Tensor::from_slice(&[0.0f32, 0.5, 0.5]).view([1, 3]);
        let plan = sinkhorn_log(&cost, &z, &u, 0.1, 20);
        assert!(plan.isfinite().all().int64_value(&[]) == 1, "zero mass");
    }

    #[test]
    fn gradients_stay_finite_when_a_row_matches_nothing_well() {
        // Float32 at ε = 0.1, as in training: row 0 sees only the worst cost e² (similarity −1),
        // the other rows have perfect matches, and a band leaves each row three admissible
        // columns. Shifted by the group's maximum, row 0's kernel is e^{−63.9}: its scaling u
        // reaches 1e27 and backward squares it past float's range.
        let p = 6;
        let sim = Tensor::eye(p, (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        let _ = sim.get(0).fill_(-1.0);
        let cost = (sim.neg() + 1.0).exp();
        let outside = crate::model::plan::band::outside_band(p, 2, Device::Cpu).get(0).get(0);
        let cost = cost.masked_fill(&outside, 1e4).unsqueeze(0).set_requires_grad(true);
        let u = Tensor::full([1, p], 1.0 / p as f64, (Kind::Float, Device::Cpu));
        let plan = sinkhorn_log(&cost, &u, &u, 0.1, 10);
        let weights = Tensor::arange(p * p, (Kind::Float, Device::Cpu)).view([1, p, p]);
        let grad = Tensor::run_backward(&[(plan * weights).sum(Kind::Float)], &[&cost], false, false).remove(0);
        assert!(grad.isfinite().all().int64_value(&[]) == 1, "non-finite gradient: {grad:?}");
    }

    #[test]
    fn gradients_stay_finite_when_the_band_makes_the_masses_infeasible() {
        // Learned masses need not fit a band: the last right column can only be reached from the
        // last left row (d ≥ 0), which carries almost no mass, so Sinkhorn's scalings diverge.
        let p = 10;
        let opts = (Kind::Float, Device::Cpu);
        tch::manual_seed(5);
        let cost = (Tensor::rand([1, p, p], opts) * 2.0 - 1.0).neg().exp() + 0.0;
        let outside = crate::model::plan::band::outside_band(p, 2, Device::Cpu).get(0);
        let cost = cost.masked_fill(&outside, 1e4).set_requires_grad(true);
        let mut mu = vec![1.0f32; p as usize];
        mu[p as usize - 1] = 1e-7;
        let mut nu = vec![1.0f32; p as usize];
        nu[p as usize - 1] = 5.0;
        let norm = |m: Vec<f32>| {
            let t = Tensor::from_slice(&m).view([1, p]);
            &t / t.sum(Kind::Float)
        };
        let (mu, nu) = (norm(mu).set_requires_grad(true), norm(nu));
        let weights = Tensor::arange(p * p, opts).view([1, p, p]);
        // Some iteration counts leave the plan finite while the scalings are already far out of
        // range, which only backward notices.
        for iters in 1..=10 {
            let plan = sinkhorn_log(&cost, &mu, &nu, 0.1, iters);
            let grads = Tensor::run_backward(&[(plan * &weights).sum(Kind::Float)], &[&cost, &mu], false, false);
            for g in grads {
                assert!(g.isfinite().all().int64_value(&[]) == 1, "{iters} iterations: non-finite gradient {g:?}");
            }
        }
    }

    #[test]
    fn the_bin_takes_the_mass_of_positions_without_a_match() {
        // Rows 0..3 of view 1 match columns 0..3 of view 2 perfectly (cost 1); row 4 and column 4
        // have no partner (cost e² against everything). Without a bin, row 4 must send its mass
        // to column 4; with one, both go to the bin and the real matches keep theirs.
        let p = 5;
        let opts = (Kind::Float, Device::Cpu);
        let sim = Tensor::eye(p, opts) * 2.0 - 1.0;
        let _ = sim.get(p - 1).get(p - 1).fill_(-1.0);
        let cost = (sim.neg() + 1.0).exp().unsqueeze(0);
        let u = Tensor::full([1, p], 1.0 / p as f64, opts);
        let bin = Tensor::from((1.0f64 - 0.0).exp() as f32);
        let plain = sinkhorn_log(&cost, &u, &u, 0.1, 50);
        let binned = sinkhorn_with_bin(&cost, &u, &u, &bin, 0.1, 50);
        let last = |m: &Tensor| m.get(0).get(p - 1).sum(Kind::Float).double_value(&[]);
        assert!(last(&plain) > 0.19, "without a bin the unmatched row keeps its mass: {}", last(&plain));
        assert!(last(&binned) < 0.01, "the unmatched row should go to the bin: {}", last(&binned));
        for j in 0..p - 1 {
            let m = binned.double_value(&[0, j, j]);
            assert!((m - 0.2).abs() < 0.01, "match {j} lost mass: {m}");
        }
    }

    #[test]
    fn gradient_matches_finite_differences() {
        tch::manual_seed(3);
        let opts = (Kind::Double, Device::Cpu);
        let cost = (Tensor::rand([1, 3, 4], opts) * 2.0).set_requires_grad(true);
        let mu = masses(1, 3, 4).set_requires_grad(true);
        let nu = masses(1, 4, 5);
        let weights = Tensor::rand([1, 3, 4], opts);
        let objective = |c: &Tensor, m: &Tensor| (sinkhorn_log(c, m, &nu, 0.5, 30) * &weights).sum(Kind::Double);
        let loss = objective(&cost, &mu);
        let grads = Tensor::run_backward(&[loss], &[&cost, &mu], false, false);
        let h = 1e-6;
        for (which, (param, grad)) in [(&cost, &grads[0]), (&mu, &grads[1])].into_iter().enumerate() {
            let n = param.numel() as i64;
            for i in 0..n {
                let bump = |d: f64| {
                    let p = tch::no_grad(|| {
                        let flat = param.detach().copy().view([-1]);
                        let _ = flat.get(i).g_add_scalar_(d);
                        flat.view_as(param)
                    });
                    if which == 0 { objective(&p, &mu.detach()) } else { objective(&cost.detach(), &p) }
                        .double_value(&[])
                };
                let numeric = (bump(h) - bump(-h)) / (2.0 * h);
                let analytic = grad.view([-1]).double_value(&[i]);
                assert!(
                    (numeric - analytic).abs() < 1e-6 + 1e-4 * analytic.abs(),
                    "param {which} [{i}]: {numeric} vs {analytic}"
                );
            }
        }
    }
}
