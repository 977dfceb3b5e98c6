//! Where training pairs come from: `synthetic`, `kitti:ROOT`, `cityscapes:ROOT` or `pairs:DIR`,
//! parsed once (from the command line or a config) into a [`DataSource`].
use anyhow::{bail, Result};
use std::path::PathBuf;

/// Where training pairs come from, written `synthetic`, `kitti:ROOT`, `cityscapes:ROOT` or
/// `pairs:DIR` on the command line and in configs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DataSource {
    /// The built-in synthetic street world.
    Synthetic,
    Kitti(PathBuf),
    Cityscapes(PathBuf),
    /// A folder of the user's own rectified pairs.
    Pairs(PathBuf),
}

impl std::str::FromStr for DataSource {
    type Err = anyhow::Error;
    fn from_str(spec: &str) -> Result<Self> {
        if spec == "synthetic" {
            return Ok(DataSource::Synthetic);
        }
        let (kind, root) = spec.split_once(':').unwrap_or((spec, ""));
        let make = match kind {
            "kitti" => DataSource::Kitti,
            "cityscapes" => DataSource::Cityscapes,
            "pairs" => DataSource::Pairs,
            other => {
                bail!("unknown data source `{other}` (expected synthetic, kitti:ROOT, cityscapes:ROOT or pairs:DIR)")
            }
        };
        if root.is_empty() {
            bail!("data source `{kind}` needs a folder, e.g. {kind}:/path/to/data");
        }
        Ok(make(PathBuf::from(root)))
    }
}

impl std::fmt::Display for DataSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DataSource::Synthetic => write!(f, "synthetic"),
            DataSource::Kitti(p) => write!(f, "kitti:{}", p.display()),
            DataSource::Cityscapes(p) => write!(f, "cityscapes:{}", p.display()),
            DataSource::Pairs(p) => write!(f, "pairs:{}", p.display()),
        }
    }
}

impl serde::Serialize for DataSource {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for DataSource {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let spec = String::deserialize(d)?;
        spec.parse().map_err(|e: anyhow::Error| serde::de::Error::custom(e))
    }
}

/// For clap: `--data SPEC`.
pub fn parse_data_source(spec: &str) -> std::result::Result<DataSource, String> {
    spec.parse().map_err(|e: anyhow::Error| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_print_back_and_bad_ones_are_named() {
        for spec in ["synthetic", "kitti:/data/kitti", "cityscapes:cs", "pairs:my rig/run 1"] {
            let source: DataSource = spec.parse().unwrap();
            assert_eq!(source.to_string(), spec);
            let json = serde_json::to_string(&source).unwrap();
            assert_eq!(serde_json::from_str::<DataSource>(&json).unwrap(), source);
        }
        assert_eq!("pairs:a:b".parse::<DataSource>().unwrap(), DataSource::Pairs("a:b".into()));
        for (spec, named) in [("kitti", "needs a folder"), ("pairs:", "needs a folder"), ("nyu:/x", "`nyu`")] {
            let err = spec.parse::<DataSource>().unwrap_err().to_string();
            assert!(err.contains(named), "{spec}: {err}");
        }
    }
}
