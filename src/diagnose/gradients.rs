//! Where the training signal goes: the L2 norm of one step's loss gradient (Eq. 9) per group of
//! parameters (encoder, decoder, fusion convolutions and gates, each attention projection), beside
//! the norm of the parameters themselves. A part whose gradient is orders of magnitude below the
//! rest barely moves in training (`hnet diagnose --gradients`).
use crate::inference::LoadedModel;
use crate::loss::stereo_loss;
use crate::train::trainer::{loss_config, Batch};
use anyhow::Result;
use serde::Serialize;
use std::collections::BTreeMap;

#[derive(Debug, Clone, Serialize)]
pub struct GroupNorm {
    pub group: String,
    pub tensors: usize,
    pub gradient: f64,
    pub weights: f64,
}

/// The group a variable belongs to, from its name in the checkpoint.
fn group_of(name: &str) -> String {
    let parts: Vec<&str> = name.split('.').collect();
    match parts.as_slice() {
        ["fusion", _, last, ..] if last.starts_with("gate") => "fusion gates".into(),
        ["fusion", ..] => "fusion convolutions".into(),
        ["attention", _, part, ..] => format!("attention {part}"),
        [first, ..] => (*first).into(),
        [] => String::new(),
    }
}

/// Gradient and weight norms per group for one loss evaluation of `model` on `batch`.
pub fn gradient_norms(model: &LoadedModel, batch: &Batch) -> Result<Vec<GroupNorm>> {
    let loss_cfg = loss_config(&model.meta.config);
    let out = model.net.forward_t(&batch.left_in, &batch.right_in, crate::model::Mode::Train);
    let terms = stereo_loss(&loss_cfg, &out.loss_disps(loss_cfg.scales), &batch.left, &batch.right);
    let vars: Vec<(String, tch::Tensor)> =
        model.vs.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
    let tensors: Vec<&tch::Tensor> = vars.iter().map(|(_, t)| t).collect();
    let grads = tch::Tensor::run_backward(&[&terms.total], &tensors, false, false);
    let mut groups: BTreeMap<String, (usize, f64, f64)> = BTreeMap::new();
    for ((name, w), g) in vars.iter().zip(&grads) {
        let e = groups.entry(group_of(name)).or_default();
        e.0 += 1;
        if g.defined() {
            e.1 += g.square().sum(tch::Kind::Double).double_value(&[]);
        }
        e.2 += w.square().sum(tch::Kind::Double).double_value(&[]);
    }
    Ok(groups
        .into_iter()
        .map(|(group, (n, g, w))| GroupNorm { group, tensors: n, gradient: g.sqrt(), weights: w.sqrt() })
        .collect())
}

/// The table `hnet diagnose --gradients` prints.
pub fn table(groups: &[GroupNorm]) -> String {
    let mut s =
        format!("{:<28} {:>7} {:>12} {:>12} {:>12}\n", "parameters", "tensors", "|gradient|", "|weights|", "ratio");
    for g in groups {
        s += &format!(
            "{:<28} {:>7} {:>12.3e} {:>12.3e} {:>12.3e}\n",
            g.group,
            g.tensors,
            g.gradient,
            g.weights,
            g.gradient / g.weights.max(1e-30)
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::group_of;

    #[test]
    fn variables_fall_into_the_groups_the_table_names() {
        assert_eq!(group_of("fusion.2.gate_left"), "fusion gates");
        assert_eq!(group_of("fusion.2.left.conv.weight"), "fusion convolutions");
        assert_eq!(group_of("attention.encoder3.out.weight"), "attention out");
        assert_eq!(group_of("encoder.layer1.0.conv1.weight"), "encoder");
    }
}
