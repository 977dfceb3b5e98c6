use hnet::config::{RunConfig, Variant};
use hnet::data::synthetic::{SyntheticConfig, SyntheticWorld};
use hnet::data::StereoDataset;
use hnet::model::HNet;
use hnet::model::depth::disp_to_pixels;
use hnet::loss::proxy::Proxy;
use tch::{nn, Kind, Tensor};
fn main() {
    tch::set_num_threads(1);
    let cfg = RunConfig::for_variant(Variant::HnetPlan);
    tch::manual_seed(0);
    let vs = nn::VarStore::new(tch::Device::Cpu);
    let net = HNet::new(&vs.root(), &cfg.model);
    let world = SyntheticWorld::new(SyntheticConfig { width: 320, height: 96, seed: 5, count: 2 });
    let p = world.get(0).unwrap();
    let (l, r) = (p.left.unsqueeze(0), p.right.unsqueeze(0));
    let t = tch::no_grad(|| net.forward_teacher(&l, &r, 320));
    let s = tch::no_grad(|| net.forward_network_only(&l, &r, true, 320));
    let prox = Proxy::new(&t, 320, 1.0);
    let tp = disp_to_pixels(&t, 320);
    println!("coverage {:.3}", prox.coverage());
    for (i, (a, b)) in s.loss_disps(4).iter().enumerate() {
        let d = Tensor::cat(&[a, b], 0).upsample_bilinear2d([96, 320], false, None, None);
        let dp = disp_to_pixels(&d, 320);
        let rel = ((&dp - &tp).abs() / tp.clamp_min(1.0)).masked_select(&prox.mask.gt(0.5));
        let q = Vec::<f32>::try_from(&rel.quantile_scalar(0.5, None, false, "linear")).unwrap_or_default();
        println!("out {i}: proxy term {:.3}, median rel {:?}, mean |px| {:.2}, student median px {:.2}, teacher median {:.2}",
            prox.loss(&[(a.shallow_clone(), b.shallow_clone())]).double_value(&[]), rel.median().double_value(&[]),
            (&dp - &tp).abs().masked_select(&prox.mask.gt(0.5)).mean(Kind::Float).double_value(&[]), dp.median().double_value(&[]), tp.median().double_value(&[]));
        let _ = q;
    }
}
