//! Weights from elsewhere: torchvision ResNet18 weights (a `resnet18` state dict saved as
//! safetensors) into the encoder, whose variables live under `encoder.`, and a trained
//! checkpoint's weights into a network whose config may add stages (fine-tuning).
use crate::listing::some_of;
use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::path::Path;
use tch::{nn, Tensor};

/// What [`copy_matching`] did: how many variables it copied, and the names of those the file
/// did not hold (left as they were) and of the file's entries no variable asked for.
#[derive(Debug, Default)]
pub struct Copied {
    pub copied: usize,
    pub missing: Vec<String>,
    pub unused: Vec<String>,
}

fn read(path: &Path, what: &str) -> Result<HashMap<String, Tensor>> {
    Ok(Tensor::read_safetensors(path)
        .with_context(|| format!("cannot read {what} {}", path.display()))?
        .into_iter()
        .collect())
}

/// Copies each variable of `vs` that `key` maps to a name in `file`; a name held with another
/// shape is an error that names it.
fn copy_matching(
    vs: &nn::VarStore,
    file: &HashMap<String, Tensor>,
    path: &Path,
    key: impl Fn(&str) -> Option<&str>,
) -> Result<Copied> {
    let mut out = Copied::default();
    let mut asked = std::collections::HashSet::new();
    for (name, mut var) in vs.variables() {
        let Some(k) = key(&name) else { continue };
        asked.insert(k.to_string());
        match file.get(k) {
            Some(src) if src.size() == var.size() => {
                tch::no_grad(|| var.copy_(&src.to_kind(var.kind())));
                out.copied += 1;
            }
            Some(src) => {
                bail!("{}: `{k}` has shape {:?}, the network expects {:?}", path.display(), src.size(), var.size())
            }
            None => out.missing.push(k.to_string()),
        }
    }
    out.unused = file.keys().filter(|k| !asked.contains(*k)).cloned().collect();
    out.missing.sort();
    out.unused.sort();
    Ok(out)
}

/// Copies every `encoder.<name>` variable of `vs` from `<name>` in the file; extra entries in the
/// file (`fc.*`, `num_batches_tracked`) are ignored, missing or mis-shaped ones are errors.
pub fn load_encoder(vs: &nn::VarStore, path: &Path) -> Result<usize> {
    let file = read(path, "pretrained weights")?;
    let c = copy_matching(vs, &file, path, |name| name.strip_prefix("encoder."))?;
    if !c.missing.is_empty() {
        bail!("{}: {} encoder weights missing, e.g. {}", path.display(), c.missing.len(), some_of(&c.missing));
    }
    Ok(c.copied)
}

/// Starts `vs` from a checkpoint's weights (`model.safetensors`): every variable the file holds
/// under the same name and shape is copied; a stage the checkpoint lacks keeps its fresh start,
/// so a trained network can be extended or fine-tuned on other data. A file that shares no
/// variable with the network is an error.
pub fn load_matching(vs: &nn::VarStore, path: &Path) -> Result<Copied> {
    let file = read(path, "checkpoint weights")?;
    let c = copy_matching(vs, &file, path, |name: &str| Some(name))?;
    if c.copied == 0 {
        bail!("{} shares no weights with this network (is it another variant's?)", path.display());
    }
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::{ModelConfig, Variant};
    use crate::model::hnet::HNet;
    use tch::{Device, Kind};

    fn plan_net(edge: i64) -> (nn::VarStore, HNet) {
        let mut cfg = ModelConfig::preset(Variant::HnetPlan);
        cfg.plan.as_mut().unwrap().edge_refinement = edge;
        let vs = nn::VarStore::new(Device::Cpu);
        let net = HNet::new(&vs.root(), &cfg);
        (vs, net)
    }

    #[test]
    fn a_checkpoint_starts_a_network_that_adds_a_stage() {
        tch::manual_seed(0);
        let (trained, _) = plan_net(0);
        let path = std::env::temp_dir().join(format!("hnet-init-{}.safetensors", std::process::id()));
        trained.save(&path).unwrap();
        tch::manual_seed(1);
        let (extended, _) = plan_net(32);
        let c = load_matching(&extended, &path).unwrap();
        std::fs::remove_file(&path).ok();
        assert_eq!(c.copied, trained.variables().len());
        assert!(c.unused.is_empty(), "{:?}", c.unused);
        assert!(!c.missing.is_empty() && c.missing.iter().all(|n| n.starts_with("edge.")), "{:?}", c.missing);
        let (a, b) = (trained.variables(), extended.variables());
        for (name, t) in &a {
            let gap = (t - &b[name]).abs().max().double_value(&[]);
            assert_eq!(gap, 0.0, "{name} was not copied");
        }
        // The new stage keeps its own start: not zero everywhere, so it was initialised, not copied.
        let edge: f64 = b
            .iter()
            .filter(|(n, _)| n.starts_with("edge."))
            .map(|(_, t)| t.abs().sum(Kind::Float).double_value(&[]))
            .sum();
        assert!(edge > 0.0);
    }

    #[test]
    fn a_weight_of_another_shape_is_named() {
        let (vs, _) = plan_net(0);
        let (name, t) = vs.variables().into_iter().find(|(_, t)| t.dim() == 4).unwrap();
        let mut file: HashMap<String, Tensor> = vs.variables();
        file.insert(name.clone(), Tensor::zeros([1, 1, 1, 1], (t.kind(), Device::Cpu)));
        let err =
            copy_matching(&vs, &file, Path::new("x.safetensors"), |name: &str| Some(name)).unwrap_err().to_string();
        assert!(err.contains(&name) && err.contains("x.safetensors"), "{err}");
    }

    #[test]
    fn weights_of_another_network_are_refused() {
        let path = std::env::temp_dir().join(format!("hnet-init-other-{}.safetensors", std::process::id()));
        Tensor::write_safetensors(&[("something.else", Tensor::zeros([2], (Kind::Float, Device::Cpu)))], &path)
            .unwrap();
        let (vs, _) = plan_net(0);
        let err = load_matching(&vs, &path).unwrap_err().to_string();
        std::fs::remove_file(&path).ok();
        assert!(err.contains("shares no weights"), "{err}");
    }
}
