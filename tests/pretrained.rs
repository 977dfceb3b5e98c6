//! A torchvision-named ResNet18 state dict (made here, with torchvision's extra entries) fills the
//! encoder through `VarStore::load`, and through the full model's `load_encoder`.
use hnet::config::{ModelConfig, Variant};
use hnet::model::encoder::ResnetEncoder;
use hnet::model::{pretrained, HNet};
use tch::{nn, Device, Kind, Tensor};

fn torchvision_state_dict(dir: &std::path::Path) -> (std::path::PathBuf, Vec<(String, Tensor)>) {
    let src = nn::VarStore::new(Device::Cpu);
    let _enc = ResnetEncoder::new(src.root());
    let mut named: Vec<(String, Tensor)> =
        src.variables().into_iter().map(|(n, t)| (n, Tensor::randn_like(&t))).collect();
    named.push(("fc.weight".into(), Tensor::zeros([1000, 512], (Kind::Float, Device::Cpu))));
    named.push(("bn1.num_batches_tracked".into(), Tensor::from(7i64)));
    let path = dir.join("resnet18.safetensors");
    Tensor::write_safetensors(&named, &path).unwrap();
    (path, named)
}

#[test]
fn torchvision_names_load_into_the_encoder() {
    let dir = tempfile::tempdir().unwrap();
    let (path, named) = torchvision_state_dict(dir.path());
    for name in ["conv1.weight", "layer1.0.conv1.weight", "layer4.1.bn2.running_var", "layer4.0.downsample.1.bias"] {
        assert!(named.iter().any(|(n, _)| n == name), "encoder lacks torchvision name {name}");
    }
    let mut vs = nn::VarStore::new(Device::Cpu);
    let _enc = ResnetEncoder::new(vs.root());
    vs.load(&path).unwrap();
    let vars = vs.variables();
    for (n, t) in &named {
        if let Some(v) = vars.get(n) {
            assert!(v.equal(t), "{n} not loaded");
        }
    }

    let vs = nn::VarStore::new(Device::Cpu);
    let _net = HNet::new(&vs.root(), &ModelConfig::preset(Variant::Hnet));
    let loaded = pretrained::load_encoder(&vs, &path).unwrap();
    assert_eq!(loaded, vars.len());
    let w = &vs.variables()["encoder.layer2.0.conv1.weight"];
    assert!(w.equal(&named.iter().find(|(n, _)| n == "layer2.0.conv1.weight").unwrap().1));
}

#[test]
fn fresh_batchnorm_is_one_and_zero_and_bad_files_error() {
    let vs = nn::VarStore::new(Device::Cpu);
    let _enc = ResnetEncoder::new(vs.root());
    let v = vs.variables();
    assert!(v["bn1.weight"].equal(&Tensor::ones([64], (Kind::Float, Device::Cpu))));
    assert!(v["layer3.1.bn2.bias"].equal(&Tensor::zeros([256], (Kind::Float, Device::Cpu))));

    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.safetensors");
    std::fs::write(&bad, b"not a safetensors file").unwrap();
    let vs = nn::VarStore::new(Device::Cpu);
    let _net = HNet::new(&vs.root(), &ModelConfig::preset(Variant::SeSd));
    let err = format!("{:#}", pretrained::load_encoder(&vs, &bad).unwrap_err());
    assert!(err.contains("bad.safetensors"), "{err}");
    let partial = dir.path().join("partial.safetensors");
    Tensor::write_safetensors(&[("conv1.weight", Tensor::zeros([64, 3, 7, 7], (Kind::Float, Device::Cpu)))], &partial)
        .unwrap();
    let err = format!("{:#}", pretrained::load_encoder(&vs, &partial).unwrap_err());
    assert!(err.contains("missing"), "{err}");
}
