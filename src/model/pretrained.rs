//! Loading torchvision ResNet18 weights (a `resnet18` state dict saved as safetensors) into the
//! encoder of a full model, whose variables live under `encoder.`.
use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::path::Path;
use tch::{nn, Tensor};

/// Copies every `encoder.<name>` variable of `vs` from `<name>` in the file; extra entries in the
/// file (`fc.*`, `num_batches_tracked`) are ignored, missing or mis-shaped ones are errors.
pub fn load_encoder(vs: &nn::VarStore, path: &Path) -> Result<usize> {
    let file: HashMap<String, Tensor> = Tensor::read_safetensors(path)
        .with_context(|| format!("cannot read pretrained weights {}", path.display()))?
        .into_iter()
        .collect();
    let mut loaded = 0;
    let mut missing = Vec::new();
    for (name, mut var) in vs.variables() {
        let Some(key) = name.strip_prefix("encoder.") else { continue };
        match file.get(key) {
            Some(src) if src.size() == var.size() => {
                tch::no_grad(|| var.copy_(&src.to_kind(var.kind())));
                loaded += 1;
            }
            Some(src) => {
                bail!("{}: `{key}` has shape {:?}, the encoder expects {:?}", path.display(), src.size(), var.size())
            }
            None => missing.push(key.to_string()),
        }
    }
    if !missing.is_empty() {
        missing.sort();
        bail!(
            "{}: {} encoder weights missing, e.g. {}",
            path.display(),
            missing.len(),
            missing[..missing.len().min(5)].join(", ")
        );
    }
    Ok(loaded)
}
