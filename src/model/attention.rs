//! Mutual attention between the two branches (§3.2–3.3): Mutual Epipolar Attention (MEA, matching
//! restricted to the same row of a rectified pair, M ∈ h×w×w) or Mutual Non-Local (MNL, global,
//! M ∈ hw×hw), with Embedded-Gaussian (Eq. 2) or optimal-transport (Eq. 4–5) matching.
//!
//! Eq. 1: `Y¹→² = Ψ(X¹) ⊗ Φ(X¹, X²)`, i.e. `Y[c, k] = Σ_j Ψ(X¹)[c, j] · M[j, k]`: for each
//! position k of view 2, a combination of view 1's values. So
//! - EG normalises M over j (softmax along the view-1 axis): each column is a weighted average;
//! - OT's plan has column sums Θ(X²)_k (Eq. 5); we multiply it by the number of positions so
//!   uniform masses give columns summing to 1, and low-mass (e.g. occluded) positions receive less.
//!
//! `Y¹→²` lives on view 2's grid, so it is added to branch 2 through a 1×1 output projection that
//! starts at zero (a fresh block is the identity and cannot disturb a pretrained backbone):
//! `X² ← X² + W(Y¹→²)`, and symmetrically `X¹ ← X¹ + W(Y²→¹)`, with shared weights (Siamese).
use super::config::{Matching, ModelConfig, Scope};
use super::layers::{conv1x1, conv1x1_const, fused_1x1, swap_views, Conv2d};
use super::plan::band::{band_pixels, mask_outside, outside_band};
use super::plan::readout::plan_disparity;
use super::sinkhorn::{sinkhorn_log, sinkhorn_with_bin};
use tch::{nn, nn::Module, Kind, Tensor};

#[derive(Clone, Copy, Debug)]
pub struct AttentionConfig {
    pub matching: Matching,
    pub scope: Scope,
    pub reduction: i64,
    pub sinkhorn_iters: i64,
    pub sinkhorn_eps: f64,
    /// Band-limited matching: the largest disparity as a fraction of the width (0 = whole row).
    pub disparity_band: f64,
    /// Columns of side padding on each side of this block's grid: the band is a fraction of the
    /// width without them.
    pub side_cells: i64,
    /// OT only: an occlusion bin that positions without a match send their mass to.
    pub occlusion_bin: bool,
    /// The output projection starts at zero (the block starts as the identity).
    pub zero_start: bool,
    /// MEA only: the matching's read-out disparity is added to both branches too
    /// (`model.attention_disparity`).
    pub disparity: bool,
}

impl AttentionConfig {
    /// The network's attention settings for a block whose grid has `side_cells` padded columns
    /// on each side.
    pub fn for_model(cfg: &ModelConfig, side_cells: i64) -> Self {
        AttentionConfig {
            matching: cfg.matching,
            scope: cfg.scope,
            reduction: cfg.attention_reduction,
            sinkhorn_iters: cfg.sinkhorn_iters,
            sinkhorn_eps: cfg.sinkhorn_eps,
            disparity_band: cfg.disparity_band,
            side_cells,
            occlusion_bin: cfg.occlusion_bin,
            zero_start: cfg.zero_start_attention,
            disparity: cfg.attention_disparity,
        }
    }
}

/// Initial similarity that a match must beat to be preferred to the occlusion bin (cost e^{1−s}).
pub const BIN_SIMILARITY_INIT: f64 = 0.5;

/// The 1×1 projections of one batch of feature maps.
struct Projections {
    query: Tensor,
    key: Tensor,
    value: Tensor,
    /// Θ's pre-activation (OT only).
    mass: Option<Tensor>,
}

/// One mutual attention block applied to both directions l→r and r→l.
#[derive(Debug)]
pub struct MutualAttention {
    cfg: AttentionConfig,
    /// C₁, C₂ of Eq. 2 (for OT, followed by channel-wise L2 normalisation: C′ of Eq. 4).
    query: Conv2d,
    key: Conv2d,
    /// Ψ of Eq. 3.
    value: Conv2d,
    /// Θ of Eq. 4 (OT only): conv → ReLU → pixel-wise L1 normalisation; starts uniform.
    mass: Option<Conv2d>,
    /// Zero-initialised output projection back to the branch's channels.
    out: Conv2d,
    /// The projection of the read-out disparity to the branch's channels (`disparity` only).
    disparity_out: Option<Conv2d>,
    /// The occlusion bin's similarity s (its cost is e^{1−s}), learned.
    bin_similarity: Option<Tensor>,
}

/// `[N, C, H, W]` → `[G, P, C]`: MEA groups are image rows (G = N·H, P = W), MNL groups are
/// whole images (G = N, P = H·W).
fn to_groups(x: &Tensor, scope: Scope) -> Tensor {
    let (n, c, h, w) = x.size4().expect("4-d feature map");
    match scope {
        Scope::Mea => x.permute([0, 2, 3, 1]).reshape([n * h, w, c]),
        Scope::Mnl => x.reshape([n, c, h * w]).permute([0, 2, 1]),
    }
}

/// Inverse of [`to_groups`] for `[G, P, C]`.
fn from_groups(y: &Tensor, scope: Scope, n: i64, h: i64, w: i64) -> Tensor {
    let c = y.size()[2];
    match scope {
        Scope::Mea => y.reshape([n, h, w, c]).permute([0, 3, 1, 2]),
        Scope::Mnl => y.permute([0, 2, 1]).reshape([n, c, h, w]),
    }
}

impl MutualAttention {
    /// Sets the band, a fraction of the width of the grids this block will see.
    pub fn set_disparity_band(&mut self, band: f64) {
        self.cfg.disparity_band = band;
    }

    pub fn new(vs: nn::Path, channels: i64, cfg: AttentionConfig) -> Self {
        let inner = (channels / cfg.reduction).max(1);
        // Θ starts constant (zero weight, bias 1), so the first plans transport uniform masses and
        // match by similarity alone; the weights then learn which positions carry mass.
        let mass = (cfg.matching == Matching::Ot).then(|| conv1x1_const(&vs / "theta", channels, 1, 1.0));
        let query = conv1x1(&vs / "query", channels, inner);
        let mut key = conv1x1(&vs / "key", channels, inner);
        // C₂ starts equal to C₁, so a fresh block scores a pixel highest against pixels that look
        // the same in the other view (the true match, for textured surfaces); training then
        // separates them as it needs.
        tch::no_grad(|| {
            key.conv.ws.copy_(&query.conv.ws);
            if let (Some(kb), Some(qb)) = (key.conv.bs.as_mut(), query.conv.bs.as_ref()) {
                kb.copy_(qb);
            }
        });
        let projection = |path: nn::Path, c_in: i64| match cfg.zero_start {
            true => conv1x1_const(path, c_in, channels, 0.0),
            false => conv1x1(path, c_in, channels),
        };
        MutualAttention {
            cfg,
            query,
            key,
            value: conv1x1(&vs / "value", channels, inner),
            mass,
            out: projection(&vs / "out", inner),
            disparity_out: cfg.disparity.then(|| projection(&vs / "disparity_out", 1)),
            bin_similarity: (cfg.matching == Matching::Ot && cfg.occlusion_bin)
                .then(|| vs.var("bin_similarity", &[], nn::Init::Const(BIN_SIMILARITY_INIT))),
        }
    }

    /// C₁(x), C₂(x), Ψ(x) and, for OT, Θ's pre-activation, from one fused 1×1 convolution.
    fn project(&self, x: &Tensor) -> Projections {
        let mut convs = vec![&self.query, &self.key, &self.value];
        convs.extend(self.mass.as_ref());
        let mut y = fused_1x1(&convs, x).into_iter();
        let mut next = || y.next().expect("one output per projection");
        Projections { query: next(), key: next(), value: next(), mass: self.mass.as_ref().map(|_| next()) }
    }

    /// Φ(X¹, X²): the matching matrix `[G, P, P]` (rows: view-1 positions j, columns: view-2 k).
    /// `outside` (from [`outside_band`], for a pair batch) removes matches outside the band.
    pub fn matching(&self, x1: &Tensor, x2: &Tensor, outside: Option<&Tensor>) -> Tensor {
        let (p1, p2) = (self.project(x1), self.project(x2));
        self.plan(&p1.query, &p2.key, p1.mass.as_ref(), p2.mass.as_ref(), outside)
    }

    /// Φ from view 1's C₁ and view 2's C₂ (and, for OT, both views' Θ pre-activations).
    fn plan(
        &self,
        query1: &Tensor,
        key2: &Tensor,
        mass1: Option<&Tensor>,
        mass2: Option<&Tensor>,
        outside: Option<&Tensor>,
    ) -> Tensor {
        let scope = self.cfg.scope;
        match self.cfg.matching {
            Matching::Eg => {
                let q = to_groups(query1, scope);
                let k = to_groups(key2, scope);
                // Scaled by 1/√d (Vaswani et al.): with C₂ = C₁ at init, raw dot products of d-wide
                // embeddings put all of a column's weight on one position.
                let scores = q.matmul(&k.transpose(1, 2)) / (q.size()[2] as f64).sqrt();
                let scores = match outside {
                    Some(o) => mask_outside(&scores, o, -1e9),
                    None => scores,
                };
                scores.softmax(1, Kind::Float)
            }
            Matching::Ot => {
                let unit = |t: &Tensor| {
                    let norm = t.square().sum_dim_intlist(1i64, true, Kind::Float).clamp_min(1e-12).sqrt();
                    t / norm
                };
                let q = to_groups(&unit(query1), scope);
                let k = to_groups(&unit(key2), scope);
                let cost = q.matmul(&k.transpose(1, 2)).rsub_scalar(1.0).exp();
                // Outside the band the cost is so high that exp(−C/ε) is exactly zero.
                let cost = match outside {
                    Some(o) => mask_outside(&cost, o, 1e4),
                    None => cost,
                };
                let theta = |m: Option<&Tensor>| self.masses(m.expect("OT projections have Θ"));
                let (mu, nu) = (theta(mass1), theta(mass2));
                match &self.bin_similarity {
                    Some(s) => sinkhorn_with_bin(
                        &cost,
                        &mu,
                        &nu,
                        &(s.neg() + 1.0).exp(),
                        self.cfg.sinkhorn_eps,
                        self.cfg.sinkhorn_iters,
                    ),
                    None => sinkhorn_log(&cost, &mu, &nu, self.cfg.sinkhorn_eps, self.cfg.sinkhorn_iters),
                }
            }
            Matching::None => unreachable!("no attention block is built for matching = none"),
        }
    }

    /// Θ(X) from its pre-activation: transported mass per position `[G, P]`, summing to 1 over
    /// each group.
    fn masses(&self, theta: &Tensor) -> Tensor {
        let m = to_groups(&theta.relu(), self.cfg.scope).squeeze_dim(2) + 1e-6;
        &m / m.sum_dim_intlist(1i64, true, Kind::Float)
    }

    /// Both directions on a `[2B, C, H, W]` batch holding (left, right): returns the updated
    /// (left + W(Y^{r→l}), right + W(Y^{l→r})).
    pub fn forward_pair(&self, x: &Tensor) -> Tensor {
        self.forward_pair_with_matching(x).0
    }

    /// [`Self::forward_pair`] and the matching matrices `[G, P, P]`; the groups of the first B
    /// images hold M^{l→r} (rows: left positions, columns: right positions).
    ///
    /// Rows 0..B of (x1, x2) = (left, right) give Y^{l→r}; rows B..2B give Y^{r→l}. Every
    /// projection is per image, so view 2's are view 1's with the halves swapped: one fused
    /// convolution of `x` serves both directions.
    pub fn forward_pair_with_matching(&self, x: &Tensor) -> (Tensor, Tensor) {
        let (n, _, h, w) = x.size4().expect("4-d feature map");
        let outside = match self.cfg.scope {
            Scope::Mea => band_pixels(self.cfg.disparity_band, w - 2 * self.cfg.side_cells)
                .map(|d| outside_band(w, d, x.device())),
            Scope::Mnl => None,
        };
        let p = self.project(x);
        let (key2, mass2) = (swap_views(&p.key), p.mass.as_ref().map(swap_views));
        let m = self.plan(&p.query, &key2, p.mass.as_ref(), mass2.as_ref(), outside.as_ref());
        // Y¹→² of Eq. 1 on view 2's grid: Y[k] = Σ_j M[j,k] Ψ(X¹)[j]. OT's plan is scaled by the
        // number of positions so that uniform masses give columns summing to 1.
        let weights = if self.cfg.matching == Matching::Ot { &m * (m.size()[1] as f64) } else { m.shallow_clone() };
        let v = to_groups(&p.value, self.cfg.scope); // [G, P, C']
        let y = from_groups(&weights.transpose(1, 2).matmul(&v), self.cfg.scope, n, h, w);
        // X² ← X² + W(Y¹→²) on every image: W(Y) is on view 2's grid, so its halves are swapped back.
        let mut updated = x + swap_views(&self.out.forward(&y));
        if let Some(proj) = &self.disparity_out {
            // Each view's disparity on its own grid, as a fraction of the width ×10 (of order one).
            let d = plan_disparity(&m, n, h) * (10.0 / w as f64);
            updated += proj.forward(&d);
        }
        (updated, m)
    }

    pub fn scope(&self) -> Scope {
        self.cfg.scope
    }
}

#[cfg(test)]
#[path = "attention_tests.rs"]
mod tests;
