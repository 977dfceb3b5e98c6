//! Run configuration: a JSON file under `configs/` with a `variant` (one of the paper's ablation
//! rows), and optional `model`, `train` and `data` sections whose keys override the variant's preset
//! and the training defaults. Unknown keys are errors that name the key and the file.
use crate::data::spec::DataSource;
use crate::loss::proxy::ProxyTeacher;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::path::Path;

pub use crate::model::config::{Fusion, Matching, ModelConfig, Scope, Stages, Variant};
pub use crate::train::config::TrainConfig;

/// A whole run: variant, model, training settings and the data source.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    pub variant: Variant,
    pub model: ModelConfig,
    pub train: TrainConfig,
    pub data: DataSource,
}

impl RunConfig {
    /// A run of `variant` with default training settings.
    pub fn for_variant(variant: Variant) -> Self {
        RunConfig {
            variant,
            model: ModelConfig::preset(variant),
            train: TrainConfig::default(),
            data: DataSource::Synthetic,
        }
    }

    /// Parses a config from JSON text; `origin` names it in errors.
    pub fn from_json(text: &str, origin: &str) -> Result<Self> {
        let value: Value = serde_json::from_str(text).with_context(|| format!("{origin} is not valid JSON"))?;
        let obj = value.as_object().with_context(|| format!("{origin}: expected a JSON object"))?;
        for key in obj.keys() {
            if !["variant", "model", "train", "data"].contains(&key.as_str()) {
                bail!("{origin}: unknown key `{key}` (expected variant, model, train, data)");
            }
        }
        let variant: Variant = match obj.get("variant") {
            Some(Value::String(s)) => s.parse().with_context(|| format!("{origin}: key `variant`"))?,
            Some(_) => bail!("{origin}: key `variant` must be a string"),
            None => bail!("{origin}: missing key `variant` (one of {})", Variant::names()),
        };
        let mut run = RunConfig::for_variant(variant);
        if let Some(m) = obj.get("model") {
            run.model = merged(&run.model, m).with_context(|| format!("{origin}: section `model`"))?;
        }
        if let Some(t) = obj.get("train") {
            run.train = merged(&run.train, t).with_context(|| format!("{origin}: section `train`"))?;
        }
        if let Some(d) = obj.get("data") {
            run.data = d
                .as_str()
                .with_context(|| format!("{origin}: key `data` must be a string"))?
                .parse()
                .with_context(|| format!("{origin}: key `data`"))?;
        }
        run.validate().with_context(|| format!("invalid config {origin}"))?;
        Ok(run)
    }

    /// Reads a config file. A path that does not exist but names one of the presets built into
    /// the binary (`demo`, `configs/cpu-small.json`, …, see [`BUILTIN_CONFIGS`]) gives that
    /// preset, so commands work from any folder.
    pub fn load(path: &Path) -> Result<Self> {
        if !path.exists() {
            let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            if let Some((name, text)) = BUILTIN_CONFIGS.iter().find(|(name, _)| *name == stem) {
                return Self::from_json(text, &format!("built-in configs/{name}.json"));
            }
        }
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read config {}", path.display()))?;
        Self::from_json(&text, &path.display().to_string())
    }

    pub fn validate(&self) -> Result<()> {
        self.model.validate()?;
        self.train.validate()?;
        let own = self.train.proxy_teacher == ProxyTeacher::Own;
        let has_teacher = self.model.plan.as_ref().is_some_and(|p| p.refine_image_patch > 0);
        if self.train.proxy_weight > 0.0 && own && !has_teacher {
            bail!("train.proxy_weight needs a teacher: the plan's read-out refined on image windows (model.plan_readout and model.refine_image_patch, as in hnet-plan), or train.proxy_teacher = \"matcher\"");
        }
        let fine_features = self.model.plan.as_ref().is_some_and(|p| p.fine_features > 0);
        if fine_features && self.train.proxy_weight == 0.0 && self.train.candidate_choice == 0.0 {
            bail!("model.fine_features learn from the proxy's confident matches or from train.candidate_choice: set train.proxy_weight or train.candidate_choice");
        }
        let learned_fill = self.model.plan.as_ref().is_some_and(|p| p.learned_fill > 0);
        if self.train.learned_fill_choice_where_open && !learned_fill {
            bail!("train.learned_fill_choice_where_open teaches the learned fill's choice: set model.learned_fill");
        }
        if self.train.learned_fill_choice_open_apart && !self.train.learned_fill_choice_where_open {
            bail!(
                "train.learned_fill_choice_open_apart weighs train.learned_fill_choice_where_open's pixels: set it too"
            );
        }
        if self.train.candidate_choice > 0.0 && !fine_features {
            bail!("train.candidate_choice teaches the learned full-resolution features: set model.fine_features");
        }
        let settings = [
            ("proxy_fill", self.train.proxy_fill),
            ("proxy_full_only", self.train.proxy_full_only),
            ("proxy_unseen_sides", self.train.proxy_unseen_sides),
            ("proxy_teacher", !own),
            ("proxy_min_texture", self.train.proxy_min_texture > 0.0),
            ("proxy_decides_repeated", self.train.proxy_decides_repeated),
        ];
        for (key, on) in settings {
            if on && self.train.proxy_weight == 0.0 {
                bail!("train.{key} is a setting of proxy supervision: set train.proxy_weight");
            }
        }
        if self.train.synthetic_baseline_min < 1.0 && self.data != DataSource::Synthetic {
            bail!("train.synthetic_baseline_min draws the synthetic world's rigs; the data here is {}", self.data);
        }
        let lr_check = self.model.plan.as_ref().is_some_and(|p| p.lr_check > 0.0);
        if self.train.proxy_fill && own && !lr_check {
            bail!("train.proxy_fill fills what the left-right check fails: set model.lr_check");
        }
        Ok(())
    }
}

/// The files of `configs/`, built into the binary: (name, JSON).
pub const BUILTIN_CONFIGS: [(&str, &str); 12] = [
    ("adapt-edge", include_str!("../configs/adapt-edge.json")),
    ("adapt-fill", include_str!("../configs/adapt-fill.json")),
    ("adapt-fine", include_str!("../configs/adapt-fine.json")),
    ("backbone", include_str!("../configs/backbone.json")),
    ("cpu-small", include_str!("../configs/cpu-small.json")),
    ("demo", include_str!("../configs/demo.json")),
    ("hnet", include_str!("../configs/hnet.json")),
    ("hnet-plan", include_str!("../configs/hnet-plan.json")),
    ("se-sd", include_str!("../configs/se-sd.json")),
    ("se-sd-eg-mea", include_str!("../configs/se-sd-eg-mea.json")),
    ("se-sd-eg-mnl", include_str!("../configs/se-sd-eg-mnl.json")),
    ("se-sd-ot-mnl", include_str!("../configs/se-sd-ot-mnl.json")),
];

/// `base` with the keys of the JSON object `overrides` replaced, re-read with unknown keys rejected.
fn merged<T: Serialize + serde::de::DeserializeOwned>(base: &T, overrides: &Value) -> Result<T> {
    let mut v = serde_json::to_value(base)?;
    let pristine = v.clone();
    let (Some(dst), Some(src)) = (v.as_object_mut(), overrides.as_object()) else {
        bail!("expected a JSON object");
    };
    for (k, val) in src {
        if !dst.contains_key(k) {
            bail!("unknown key `{k}`");
        }
        dst.insert(k.clone(), val.clone());
    }
    serde_json::from_value(v).map_err(|e| {
        // serde names the expected type, not the key: find the key by trying each alone.
        let key = src.iter().find(|(k, val)| {
            let mut one = pristine.clone();
            one[k.as_str()] = (*val).clone();
            serde_json::from_value::<T>(one).is_err()
        });
        match key {
            Some((k, val)) => anyhow::anyhow!("key `{k}`: {e} (got {val})"),
            None => anyhow::anyhow!("{e}"),
        }
    })
}

#[cfg(test)]
#[path = "config_tests.rs"]
mod tests;
