//! A refusal before the out-of-memory killer: the attention blocks' matching matrices grow with
//! the square of a row (MEA, `h·w²` per image) or of the whole feature map (MNL, `(h·w)²`), and
//! Sinkhorn keeps a few of them per iteration for backward. Estimating those bytes before a run
//! lets `train`, `bench` and inference refuse an input size with the number instead of dying.
use super::config::{ModelConfig, Scope};
use anyhow::{bail, Result};

/// Matrices of one block's size kept per image: the cost, kernel and plan, plus two per Sinkhorn
/// iteration when training (what backward needs).
fn matrices_per_block(cfg: &ModelConfig, training: bool) -> f64 {
    3.0 + if training { 2.0 * cfg.sinkhorn_iters as f64 } else { 0.0 }
}

/// Bytes the matching matrices of all attention blocks take for `batch` pairs at `h × w`.
pub fn attention_bytes(cfg: &ModelConfig, batch: i64, h: i64, w: i64, training: bool) -> f64 {
    if !cfg.has_attention() {
        return 0.0;
    }
    let side = |x: i64, stride: i64| ((x + stride - 1) / stride) as f64;
    // Encoder level l has stride 2^(l+1); decoder up-block i has stride 2^i.
    let strides =
        cfg.encoder_attention.iter().map(|&l| 1i64 << (l + 1)).chain(cfg.decoder_attention.iter().map(|&i| 1i64 << i));
    let per_image: f64 = strides
        .map(|s| {
            let (fh, fw) = (side(h, s), side(w, s));
            match cfg.scope {
                Scope::Mea => fh * fw * fw,
                Scope::Mnl => (fh * fw) * (fh * fw),
            }
        })
        .sum();
    per_image * (2 * batch) as f64 * 4.0 * matrices_per_block(cfg, training)
}

/// Memory this process may still take, from /proc/meminfo's MemAvailable (None elsewhere).
pub fn available_bytes() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024.0)
}

/// Refuses `batch` pairs at `h × w` when the attention matrices alone would exceed `available`.
pub fn check_fits(cfg: &ModelConfig, batch: i64, h: i64, w: i64, training: bool, available: Option<f64>) -> Result<()> {
    let need = attention_bytes(cfg, batch, h, w, training);
    let gib = |b: f64| b / (1u64 << 30) as f64;
    if let Some(avail) = available {
        if need > avail {
            let scope = match cfg.scope {
                Scope::Mea => "row-wise (MEA) matching grows with h·w²",
                Scope::Mnl => "global (MNL) matching grows with (h·w)²",
            };
            bail!(
                "{batch} pair(s) at {w}×{h} need about {:.1} GiB for the attention matrices alone ({}), but {:.1} GiB is available; use a smaller size or batch ({scope})",
                gib(need),
                if training { "training" } else { "inference" },
                gib(avail)
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::Variant;

    #[test]
    fn global_matching_on_a_huge_image_is_refused_with_the_number() {
        let mnl = ModelConfig::preset(Variant::SeSdOtMnl);
        let eight_gib = Some(8.0 * (1u64 << 30) as f64);
        // 640×192: level 2 is 80×24 = 1920 positions, 15 MB per matrix: fine.
        check_fits(&mnl, 2, 192, 640, true, eight_gib).unwrap();
        let err = check_fits(&mnl, 1, 2000, 3000, false, eight_gib).unwrap_err().to_string();
        assert!(err.contains("GiB") && err.contains("3000×2000") && err.contains("(h·w)²"), "{err}");
        // The same size with row-wise matching is far smaller: h·w² instead of (h·w)².
        let mea = ModelConfig::preset(Variant::Hnet);
        assert!(attention_bytes(&mea, 1, 2000, 3000, false) * 10.0 < attention_bytes(&mnl, 1, 2000, 3000, false));
        assert_eq!(attention_bytes(&ModelConfig::preset(Variant::SeSd), 8, 192, 640, true), 0.0);
    }
}
