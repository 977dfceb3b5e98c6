//! The proxy's teacher for networks without post-processing stages (`train.proxy_teacher =
//! "matcher"`): `hnet-plan` at its initialisation, frozen, with its full inference. At C₂ = C₁ its
//! plan is a self-similarity matcher, and every stage after it (ZNCC on image windows,
//! propagation, medians, the left-right check) has no trained weights, so it is a classical matcher
//! built from the project's own stages; untrained it scores 0.084 abs_rel on the held-out pairs
//! (`docs/hnet-plan.md`), better than SGBM.
use crate::config::{ModelConfig, RunConfig, Variant};
use crate::loss::proxy::ProxyTeacher;
use crate::model::HNet;
use tch::{nn, Device, Tensor};

pub struct Matcher {
    /// Holds the frozen weights `net` reads.
    _vs: nn::VarStore,
    net: HNet,
}

impl Matcher {
    /// The matcher of `cfg`'s proxy term, when it has one. It is initialised from the run's
    /// seed, so a resumed run rebuilds the same matcher.
    pub fn for_run(cfg: &RunConfig, device: Device) -> Option<Self> {
        (cfg.train.proxy_weight > 0.0 && cfg.train.proxy_teacher == ProxyTeacher::Matcher)
            .then(|| Matcher::new(cfg.train.seed, device))
    }

    /// The frozen matcher initialised from `seed`. It reseeds libtorch's global generator, so it is
    /// built after the network it teaches; nothing in training draws from that generator later.
    pub fn new(seed: u64, device: Device) -> Self {
        let mut vs = nn::VarStore::new(device);
        tch::manual_seed(seed as i64);
        let net = HNet::new(&vs.root(), &ModelConfig::preset(Variant::HnetPlan));
        vs.freeze();
        Matcher { _vs: vs, net }
    }

    /// Full-resolution disparities `[2B, 1, H, W]` (left views first; network units of an image
    /// `disparity_width` wide) of the pairs `left`, `right` `[B, 3, H, W]`, without a graph.
    /// Without `fill` the left-right check is left out (the proxy checks the views itself).
    pub fn teach(&self, left: &Tensor, right: &Tensor, disparity_width: i64, fill: bool) -> Tensor {
        let stages = self.net.cfg.clone().with_plan(|p| {
            if !fill {
                p.lr_check = 0.0
            }
        });
        tch::no_grad(|| self.net.infer_with(&stages, left, right, disparity_width).disps.swap_remove(0))
    }
}
