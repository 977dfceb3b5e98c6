//! Parameter counts per variant and component, beside the paper's Table 3.
use super::config::{ModelConfig, Variant};
use super::HNet;
use anyhow::Result;
use serde::Serialize;
use tch::{nn, Device};

/// The paper's Table 3 (millions): SE-SD total, and the attention variants' deltas over it.
pub fn paper_millions(variant: Variant) -> Option<(f64, bool)> {
    match variant {
        Variant::SeSd => Some((30.7, false)),
        Variant::SeSdEgMnl | Variant::SeSdOtMnl => Some((0.3, true)),
        Variant::SeSdEgMea | Variant::Hnet => Some((0.6, true)),
        Variant::Backbone | Variant::HnetPlan => None,
    }
}

#[derive(Debug, Serialize)]
pub struct ParamCount {
    pub variant: Variant,
    pub total: i64,
    pub encoder: i64,
    pub fusion: i64,
    pub attention: i64,
    pub decoder: i64,
    /// total − SE-SD's total.
    pub delta_over_se_sd: i64,
    /// The paper's figure in millions (SE-SD: total; others: delta), if it gives one.
    pub paper_millions: Option<f64>,
}

/// Trainable parameters of `cfg`'s network, by top-level component.
pub fn count(variant: Variant, cfg: &ModelConfig) -> (i64, i64, i64, i64, i64) {
    let vs = nn::VarStore::new(Device::Cpu);
    let _net = HNet::new(&vs.root(), cfg);
    let (mut enc, mut fus, mut att, mut dec) = (0, 0, 0, 0);
    for (name, t) in vs.variables() {
        if !t.requires_grad() {
            continue; // BatchNorm running statistics are buffers, not parameters
        }
        let n = t.numel() as i64;
        match name.split('.').next() {
            Some("encoder") => enc += n,
            Some("fusion") => fus += n,
            Some("attention") => att += n,
            Some("decoder") => dec += n,
            _ => panic!("unexpected variable {name} in {variant}"),
        }
    }
    (enc + fus + att + dec, enc, fus, att, dec)
}

/// Counts for every variant of the paper.
pub fn all_variants() -> Result<Vec<ParamCount>> {
    let se_sd = count(Variant::SeSd, &ModelConfig::preset(Variant::SeSd)).0;
    Variant::ALL
        .into_iter()
        .map(|v| {
            let (total, encoder, fusion, attention, decoder) = count(v, &ModelConfig::preset(v));
            Ok(ParamCount {
                variant: v,
                total,
                encoder,
                fusion,
                attention,
                decoder,
                delta_over_se_sd: total - se_sd,
                paper_millions: paper_millions(v).map(|(m, _)| m),
            })
        })
        .collect()
}

/// The human-readable table printed by `hnet params`.
pub fn table(rows: &[ParamCount]) -> String {
    let m = |n: i64| format!("{:.2}M", n as f64 / 1e6);
    let mut s = format!(
        "{:<14} {:>9} {:>9} {:>9} {:>9} {:>9} {:>12} {:>14}\n",
        "variant", "total", "encoder", "fusion", "attention", "decoder", "Δ vs SE-SD", "paper (Tab. 3)"
    );
    for r in rows {
        let delta = if matches!(r.variant, Variant::SeSd | Variant::Backbone) {
            "-".into()
        } else {
            format!("+{}", m(r.delta_over_se_sd))
        };
        let paper = match paper_millions(r.variant) {
            Some((v, true)) => format!("+{v:.1}M"),
            Some((v, false)) => format!("{v:.1}M"),
            None => "-".into(),
        };
        s += &format!(
            "{:<14} {:>9} {:>9} {:>9} {:>9} {:>9} {:>12} {:>14}\n",
            r.variant.name(),
            m(r.total),
            m(r.encoder),
            m(r.fusion),
            m(r.attention),
            m(r.decoder),
            delta,
            paper
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_add_up_and_attention_is_small() {
        let rows = all_variants().unwrap();
        let get = |v: Variant| rows.iter().find(|r| r.variant == v).unwrap();
        // torchvision resnet18 without its fc layer has 11,176,512 parameters.
        assert_eq!(get(Variant::Backbone).encoder, 11_176_512);
        assert_eq!(get(Variant::Backbone).fusion, 0);
        assert_eq!(get(Variant::SeSd).attention, 0);
        assert!(get(Variant::SeSd).fusion > 0);
        // The total against tch's own list of trainable tensors (an independent count: a
        // component the match above missed would panic, one counted twice would show here).
        for v in Variant::ALL {
            let vs = nn::VarStore::new(Device::Cpu);
            let _net = HNet::new(&vs.root(), &ModelConfig::preset(v));
            let trainable: i64 = vs.trainable_variables().iter().map(|t| t.numel() as i64).sum();
            assert_eq!(get(v).total, trainable, "{v}");
        }
        let hnet = get(Variant::Hnet);
        assert!(hnet.delta_over_se_sd > 0 && (hnet.delta_over_se_sd as f64) < 0.05 * get(Variant::SeSd).total as f64);
        assert!(get(Variant::SeSdEgMnl).delta_over_se_sd < get(Variant::SeSdEgMea).delta_over_se_sd);
    }
}
