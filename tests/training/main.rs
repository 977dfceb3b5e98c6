//! End-to-end training behaviour on the synthetic world at a tiny size: the loop (learning on a
//! fixed batch, exact save/load and resume, a clear stop on a non-finite loss; `run.rs`), the loss
//! terms beyond Eq. 9 and the proxy's teachers (`terms.rs`), and the learned fill
//! (`learned_fill.rs`).
use anyhow::Result;
use hnet::checkpoint::CheckpointMeta;
use hnet::config::{RunConfig, Variant};
use hnet::data::synthetic::{render_pair, SyntheticConfig};
use hnet::data::{StereoDataset, StereoPair};
use hnet::inference::load_model;
use hnet::loss::candidates::candidate_choice;
use hnet::loss::census::census_loss;
use hnet::loss::consistency::lr_consistency;
use hnet::loss::proxy::{Proxy, ProxyTeacher};
use hnet::loss::repeated::repeated_in_pairs;
use hnet::loss::{stereo_loss_by, PhotometricPath};
use hnet::model::config::{FillPick, FillTeacher};
use hnet::model::depth::disp_to_pixels;
use hnet::model::plan::row_attention::signed_offsets;
use hnet::model::precision::{self, Precision};
use hnet::model::HNet;
use hnet::train::adam::Adam;
use hnet::train::checkpoint::resume_point;
use hnet::train::matcher::Matcher;
use hnet::train::source;
use hnet::train::trainer::{loss_config, train_step};
use hnet::train::{train, Batch, StepLoss, TrainOptions, Trainer};
use tch::{nn, Device, Tensor};

fn tiny(variant: Variant) -> RunConfig {
    let mut cfg = RunConfig::for_variant(variant);
    cfg.model.sinkhorn_iters = 3;
    let t = &mut cfg.train;
    t.height = 64;
    t.width = 96;
    t.batch_size = 2;
    t.epochs = 2;
    t.steps_per_epoch = 2;
    t.synthetic_train = 6;
    t.synthetic_val = 2;
    t.lr = 1e-3;
    cfg
}

/// `cfg`'s network initialised from seed 0: the same start on every call.
fn seeded(cfg: &RunConfig) -> (nn::VarStore, HNet) {
    tch::manual_seed(0);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = HNet::new(&vs.root(), &cfg.model);
    (vs, net)
}

/// The first training step of `cfg`'s network from seed 0 on the pair `l`, `r`.
fn first_step(cfg: &RunConfig, matcher: Option<&Matcher>, l: &Tensor, r: &Tensor) -> StepLoss {
    let (vs, net) = seeded(cfg);
    let mut opt = Adam::new(&vs, 1e-4);
    train_step(&net, matcher, &mut opt, &loss_config(cfg), &Batch::plain(l, r)).unwrap()
}

/// Every variable of `vs` by name, copied.
fn weights_of(vs: &nn::VarStore) -> std::collections::HashMap<String, Tensor> {
    vs.variables().into_iter().map(|(name, t)| (name, t.copy())).collect()
}

mod learned_fill;
mod run;
mod terms;
