//! The proxy's teacher for networks without post-processing stages (`train.proxy_teacher =
//! "matcher"`): `hnet-plan` at its initialisation, frozen, with its full inference. At C₂ = C₁ its
//! plan is a self-similarity matcher, and every stage after it (ZNCC on image windows,
//! propagation, medians, the left-right check) has no trained weights, so it is a classical matcher
//! built from the project's own stages; untrained it scores 0.084 abs_rel on the held-out pairs
//! (`docs/hnet-plan.md`), better than SGBM.
use crate::config::{ModelConfig, RunConfig, Variant};
use crate::loss::proxy::ProxyTeacher;
use crate::loss::repeated::repeated_in_pairs;
use crate::model::HNet;
use std::cell::RefCell;
use std::collections::HashMap;
use tch::{nn, Device, Tensor};

/// Memory the cache of taught pairs may hold: the 480 synthetic pairs at 320×96 take 118 MB,
/// 2 GiB holds about 2,000 pairs at 640×192; pairs past it are taught afresh at every draw.
const CACHE_BYTES: i64 = 2 << 30;

pub struct Matcher {
    /// Holds the frozen weights `net` reads.
    vs: nn::VarStore,
    net: HNet,
    cache: RefCell<Taught>,
}

/// The disparities the matcher gave each training pair, by the pair's index and `fill`, and where
/// each pair's images repeat, by its index and the band (its bits).
#[derive(Default)]
struct Taught {
    pairs: HashMap<(usize, bool), Tensor>,
    repeated: HashMap<(usize, u64), Tensor>,
    bytes: i64,
    /// Pairs taught, cached or not (what the cache saves is the rest of the draws).
    runs: usize,
}

impl Taught {
    /// Whether `t` fits in what [`CACHE_BYTES`] leave; if so, it is counted in.
    fn room_for(&mut self, t: &Tensor) -> bool {
        let bytes = (t.numel() * t.kind().elt_size_in_bytes()) as i64;
        let fits = self.bytes + bytes <= CACHE_BYTES;
        if fits {
            self.bytes += bytes;
        }
        fits
    }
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
        Matcher { vs, net, cache: RefCell::default() }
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

    /// [`Self::teach`] for one training pair `left`, `right` `[3, H, W]` as its data source gives
    /// it, before augmentation: `[2, 1, H, W]`. The matcher is frozen and draws nothing, so pair
    /// `index`'s answer never changes; it is kept (while [`CACHE_BYTES`] allow) and every later
    /// draw of the pair reuses it, which removes the matcher from most training steps. What the
    /// augmentation does to it is [`crate::data::augmentation::Applied::disparities`]. Unlike
    /// [`Self::teach`] on a batch, the matcher reads the pair without colour jitter, as offline
    /// proxy labels are made (Aleotti et al. 2020).
    pub fn teach_pair(&self, index: usize, left: &Tensor, right: &Tensor, disparity_width: i64, fill: bool) -> Tensor {
        if let Some(d) = self.cache.borrow().pairs.get(&(index, fill)) {
            return d.shallow_clone();
        }
        let (left, right) =
            (left.unsqueeze(0).to_device(self.vs.device()), right.unsqueeze(0).to_device(self.vs.device()));
        let d = self.teach(&left, &right, disparity_width, fill);
        let mut cache = self.cache.borrow_mut();
        cache.runs += 1;
        if cache.room_for(&d) {
            cache.pairs.insert((index, fill), d.shallow_clone());
        }
        d
    }

    /// Where training pair `index`'s images repeat within `band` (the trained network's
    /// `model.disparity_band`; `loss::repeated::repeated_in_pairs` of `left`, `right` `[3, H, W]`
    /// before augmentation): `[2, 1, H, W]`, left view first. It depends on the pair alone, so it is
    /// found once and kept as [`Self::teach_pair`]'s answers are; the augmentation carries it as
    /// it carries those.
    pub fn repeated_pair(&self, index: usize, left: &Tensor, right: &Tensor, band: f64) -> Tensor {
        let key = (index, band.to_bits());
        if let Some(r) = self.cache.borrow().repeated.get(&key) {
            return r.shallow_clone();
        }
        let r = repeated_in_pairs(&left.unsqueeze(0), &right.unsqueeze(0), band);
        let mut cache = self.cache.borrow_mut();
        if cache.room_for(&r) {
            cache.repeated.insert(key, r.shallow_clone());
        }
        r
    }

    /// Matches within `band` (`model.disparity_band`, a fraction of the input width), as the
    /// network it teaches does: on crops narrower than the pair, the same band in the pair's pixels.
    pub fn set_disparity_band(&mut self, band: f64) {
        self.net.set_disparity_band(band);
        let mut cache = self.cache.borrow_mut();
        (cache.pairs, cache.repeated, cache.bytes) = (HashMap::new(), HashMap::new(), 0);
    }

    /// The band it matches within (`model.disparity_band`).
    pub fn disparity_band(&self) -> f64 {
        self.net.cfg.disparity_band
    }

    /// How many times [`Self::teach_pair`] ran the matcher.
    pub fn pairs_taught(&self) -> usize {
        self.cache.borrow().runs
    }
}
