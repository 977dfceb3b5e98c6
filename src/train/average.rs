//! Checkpoint averaging (Polyak averaging of the iterates; Izmailov et al. 2018's SWA over a run's
//! last checkpoints): the mean of several checkpoints' weights and BatchNorm statistics, one
//! network that does not carry the noise of the last few steps.
use super::checkpoint::save;
use crate::checkpoint::{load_meta, resolve, CheckpointMeta, MODEL_FILE};
use crate::model::HNet;
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use tch::{nn, Device, Kind, Tensor};

/// Reads the weights of the checkpoint folder `dir`, by name.
fn read_weights(dir: &Path) -> Result<BTreeMap<String, Tensor>> {
    let file = dir.join(MODEL_FILE);
    let named = Tensor::read_safetensors(&file).with_context(|| format!("cannot read weights {}", file.display()))?;
    Ok(named.into_iter().collect())
}

/// The element-wise mean of `sets` (each a checkpoint's weights by name), in each tensor's own
/// kind (integer counters are rounded). Every set must hold the same names and shapes; an error
/// names the set (by `names`) and the tensor that differ.
pub fn mean_weights(sets: &[BTreeMap<String, Tensor>], names: &[String]) -> Result<BTreeMap<String, Tensor>> {
    let Some(first) = sets.first() else { bail!("no checkpoints to average") };
    for (set, name) in sets.iter().zip(names).skip(1) {
        for (key, t) in first {
            match set.get(key) {
                None => bail!("{name} has no tensor `{key}` (found in {})", names[0]),
                Some(u) if u.size() != t.size() => {
                    bail!("{name}: `{key}` is {:?}, in {} it is {:?}", u.size(), names[0], t.size())
                }
                Some(_) => {}
            }
        }
        if let Some(extra) = set.keys().find(|k| !first.contains_key(*k)) {
            bail!("{name} has a tensor `{extra}` that {} does not", names[0]);
        }
    }
    let n = sets.len() as f64;
    Ok(first
        .iter()
        .map(|(key, t)| {
            let sum =
                sets.iter().fold(t.zeros_like().to_kind(Kind::Double), |acc, set| acc + set[key].to_kind(Kind::Double));
            let mean = sum / n;
            let mean = if t.is_floating_point() { mean } else { mean.round() };
            (key.clone(), mean.to_kind(t.kind()))
        })
        .collect())
}

/// Averages the checkpoints `paths` (run or checkpoint folders) of one run config into a new
/// checkpoint under `out` (a run folder, as `--checkpoint` takes it), at the newest one's step.
/// The checkpoints must share the variant and `model` config; the result has no optimiser state,
/// so it is for inference (`predict`, `eval`, `adapt`), not `--resume`.
pub fn average_checkpoints(paths: &[PathBuf], out: &Path) -> Result<PathBuf> {
    if paths.len() < 2 {
        bail!("averaging needs at least two checkpoints, got {}", paths.len());
    }
    if out.join("checkpoints").exists() {
        bail!("{} already holds checkpoints: give another --out", out.display());
    }
    let dirs: Vec<PathBuf> = paths.iter().map(|p| resolve(p)).collect::<Result<_>>()?;
    let metas: Vec<CheckpointMeta> = dirs.iter().map(|d| load_meta(d)).collect::<Result<_>>()?;
    let names: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
    for (meta, name) in metas.iter().zip(&names).skip(1) {
        if meta.config.model != metas[0].config.model || meta.variant != metas[0].variant {
            bail!("{name} is not a checkpoint of the same network as {} (variant or model config differ)", names[0]);
        }
    }
    let sets: Vec<_> = dirs.iter().map(|d| read_weights(d)).collect::<Result<_>>()?;
    let mean = mean_weights(&sets, &names)?;
    let newest = metas.iter().max_by_key(|m| m.step).expect("at least two checkpoints");
    let mut vs = nn::VarStore::new(Device::Cpu);
    let _net = HNet::new(&vs.root(), &newest.config.model);
    // Loading the first checkpoint checks its names and shapes against the network; the others
    // match it (`mean_weights`), so the mean fits too.
    let first = dirs[0].join(MODEL_FILE);
    vs.load(&first).with_context(|| format!("the weights {} do not fit their config's network", first.display()))?;
    let variables = vs.variables();
    tch::no_grad(|| {
        for (key, var) in &variables {
            var.shallow_clone().copy_(&mean[key]);
        }
    });
    let mut steps: Vec<i64> = metas.iter().map(|m| m.step).collect();
    steps.sort();
    let meta = CheckpointMeta { averaged_steps: steps, ..newest.clone() };
    save(out, &vs, None, &meta)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn set(pairs: &[(&str, Tensor)]) -> BTreeMap<String, Tensor> {
        pairs.iter().map(|(k, t)| (k.to_string(), t.shallow_clone())).collect()
    }

    #[test]
    fn the_mean_of_weights_is_taken_per_element_and_counters_stay_integers() {
        let a = set(&[("w", Tensor::from_slice(&[1.0f32, 2.0])), ("n", Tensor::from_slice(&[10i64]))]);
        let b = set(&[("w", Tensor::from_slice(&[3.0f32, 6.0])), ("n", Tensor::from_slice(&[13i64]))]);
        let names = vec!["a".to_string(), "b".to_string()];
        let m = mean_weights(&[a, b], &names).unwrap();
        assert_eq!(Vec::<f32>::try_from(&m["w"]).unwrap(), vec![2.0, 4.0]);
        assert_eq!(m["n"].kind(), Kind::Int64);
        assert_eq!(m["n"].int64_value(&[0]), 12, "11.5 rounds to even");
    }

    /// A checkpoint of a fresh `variant` network drawn with `seed`, at `step`, under `run`.
    fn checkpoint(run: &Path, variant: crate::config::Variant, seed: i64, step: i64) -> PathBuf {
        let cfg = crate::config::RunConfig::for_variant(variant);
        tch::manual_seed(seed);
        let vs = nn::VarStore::new(Device::Cpu);
        let _net = HNet::new(&vs.root(), &cfg.model);
        save(run, &vs, None, &CheckpointMeta::new(&cfg, 0, step)).unwrap()
    }

    #[test]
    fn an_averaged_checkpoint_loads_with_the_mean_weights_and_names_its_steps() {
        use crate::config::Variant;
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (
            checkpoint(&dir.path().join("a"), Variant::Backbone, 1, 50),
            checkpoint(&dir.path().join("b"), Variant::Backbone, 2, 100),
        );
        let out = dir.path().join("mean");
        average_checkpoints(&[a.clone(), b.clone()], &out).unwrap();
        let mean = crate::inference::load_model(&out, Device::Cpu).unwrap();
        assert_eq!((mean.meta.step, mean.meta.averaged_steps.clone()), (100, vec![50, 100]));
        let (wa, wb) = (read_weights(&a).unwrap(), read_weights(&b).unwrap());
        let key = "encoder.conv1.weight";
        let got = &mean.vs.variables()[key];
        let want = (&wa[key] + &wb[key]) / 2.0;
        assert!(wa[key].dist(&wb[key]).double_value(&[]) > 1.0, "two different draws");
        assert!(got.dist(&want).double_value(&[]) < 1e-5);
        let again = format!("{:#}", average_checkpoints(&[a.clone(), b], &out).unwrap_err());
        assert!(again.contains("already holds checkpoints"), "{again}");
        let other = checkpoint(&dir.path().join("c"), Variant::Hnet, 3, 10);
        let mixed = format!("{:#}", average_checkpoints(&[a, other], &dir.path().join("mixed")).unwrap_err());
        assert!(mixed.contains("not a checkpoint of the same network"), "{mixed}");
        assert!(!dir.path().join("mixed").exists(), "nothing written for a refused average");
    }

    #[test]
    fn sets_that_differ_are_refused_with_the_tensor_named() {
        let names = vec!["a".to_string(), "b".to_string()];
        let a = || set(&[("w", Tensor::zeros([2], (Kind::Float, Device::Cpu)))]);
        let wider = set(&[("w", Tensor::zeros([3], (Kind::Float, Device::Cpu)))]);
        let other = set(&[("v", Tensor::zeros([2], (Kind::Float, Device::Cpu)))]);
        let err = |sets: &[BTreeMap<String, Tensor>]| format!("{:#}", mean_weights(sets, &names).unwrap_err());
        assert!(err(&[a(), wider]).contains("`w` is [3]"));
        assert!(err(&[a(), other]).contains("no tensor `w`"));
    }
}
