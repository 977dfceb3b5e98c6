//! Writing checkpoints during training, and finding the one `--resume` continues from. Each
//! checkpoint is written into a temporary folder, synced and renamed into place, then the run's
//! `latest` pointer is replaced atomically, so a crash never leaves a torn checkpoint, and
//! `--resume` continues from the newest complete one ([`resolve_resume`]). The folder's layout is
//! `crate::checkpoint`'s.
use super::adam::Adam;
use crate::checkpoint::{is_complete, step_dirs, CheckpointMeta, META_FILE, MODEL_FILE, OPTIMIZER_FILE};
use crate::image_io::{sync_path, write_bytes_atomic};
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use tch::nn;

/// Writes a checkpoint of `vs` (and `opt`) under `run_dir/checkpoints/step-NNNNNNNN` and points
/// `run_dir/checkpoints/latest` at it, then removes all but the newest `train.keep_checkpoints` of
/// `meta`'s config. Returns the checkpoint folder.
///
/// Every file goes into a temporary folder that is synced and then renamed into place; a step
/// that already exists is moved aside first and removed only after the new one is in place.
/// `latest` is replaced atomically after that, and pruning keeps what `latest` names. A crash at
/// any moment leaves the previous checkpoints and a `latest` that names a complete one.
pub fn save(run_dir: &Path, vs: &nn::VarStore, opt: Option<&Adam>, meta: &CheckpointMeta) -> Result<PathBuf> {
    let root = run_dir.join("checkpoints");
    std::fs::create_dir_all(&root).with_context(|| format!("cannot create {}", root.display()))?;
    let name = format!("step-{:08}", meta.step);
    let final_dir = root.join(&name);
    let tmp = root.join(format!(".{name}.{}.tmp", std::process::id()));
    let aside = root.join(format!(".{name}.{}.old", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let written = (|| -> Result<()> {
        std::fs::create_dir_all(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        vs.save(tmp.join(MODEL_FILE)).context("cannot write model weights")?;
        if let Some(opt) = opt {
            opt.save(&tmp.join(OPTIMIZER_FILE))?;
        }
        std::fs::write(tmp.join(META_FILE), serde_json::to_string_pretty(meta)?)
            .context("cannot write checkpoint.json")?;
        for f in [MODEL_FILE, OPTIMIZER_FILE, META_FILE] {
            if tmp.join(f).exists() {
                sync_path(&tmp.join(f))?;
            }
        }
        sync_path(&tmp)?;
        let replacing = final_dir.exists();
        if replacing {
            std::fs::rename(&final_dir, &aside)
                .with_context(|| format!("cannot move the old {} aside", final_dir.display()))?;
        }
        if let Err(e) = std::fs::rename(&tmp, &final_dir) {
            if replacing {
                let _ = std::fs::rename(&aside, &final_dir);
            }
            return Err(e).with_context(|| format!("cannot move {} into place", tmp.display()));
        }
        sync_path(&root)?;
        if replacing {
            let _ = std::fs::remove_dir_all(&aside);
        }
        Ok(())
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e.context(format!("cannot write checkpoint {}", final_dir.display())));
    }
    write_bytes_atomic(&root.join("latest"), &name)?;
    prune(&root, meta.config.train.keep_checkpoints, &name);
    Ok(final_dir)
}

/// Removes all but the `keep` newest complete checkpoints (0 = none); never the one named `latest`.
fn prune(root: &Path, keep: usize, latest: &str) {
    if keep == 0 {
        return;
    }
    let complete: Vec<PathBuf> = step_dirs(root).into_iter().map(|(_, p)| p).filter(|p| is_complete(p, true)).collect();
    for old in complete.iter().rev().skip(keep) {
        if old.file_name().is_some_and(|n| n != latest) {
            let _ = std::fs::remove_dir_all(old);
        }
    }
}

/// The checkpoint `hnet train --resume PATH` continues from. A checkpoint folder is taken as
/// given. For a run folder, the newest complete checkpoint: what a crash left half-written
/// (temporary folders, step folders without all their files) is reported and removed, a step
/// moved aside and not replaced is put back, and `latest` is pointed at the checkpoint chosen.
pub fn resolve_resume(path: &Path) -> Result<PathBuf> {
    if path.join(META_FILE).is_file() {
        if !is_complete(path, true) {
            bail!(
                "checkpoint {} is incomplete (it needs {MODEL_FILE}, {OPTIMIZER_FILE} and a valid {META_FILE})",
                path.display()
            );
        }
        return Ok(path.to_path_buf());
    }
    let root = if path.join("checkpoints").is_dir() { path.join("checkpoints") } else { path.to_path_buf() };
    if !root.is_dir() {
        bail!("--resume {}: no such run or checkpoint folder", path.display());
    }
    for entry in std::fs::read_dir(&root).with_context(|| format!("cannot list {}", root.display()))?.flatten() {
        let p = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        if let Some(base) = name.strip_prefix('.').and_then(|n| n.split('.').next()).filter(|_| name.ends_with(".old"))
        {
            let original = root.join(base);
            if !original.exists() && is_complete(&p, true) {
                tracing::warn!(
                    "restoring {} from {} (a crash interrupted its replacement)",
                    original.display(),
                    p.display()
                );
                std::fs::rename(&p, &original).with_context(|| format!("cannot restore {}", original.display()))?;
                continue;
            }
        }
        if name.starts_with('.') && (name.ends_with(".tmp") || name.ends_with(".old")) {
            tracing::warn!("removing {}, left over from an interrupted write", p.display());
            let _ = if p.is_dir() { std::fs::remove_dir_all(&p) } else { std::fs::remove_file(&p) };
        }
    }
    let mut newest = None;
    for (_, dir) in step_dirs(&root) {
        if is_complete(&dir, true) {
            newest = Some(dir);
        } else {
            tracing::warn!("removing incomplete checkpoint {}", dir.display());
            std::fs::remove_dir_all(&dir)
                .with_context(|| format!("cannot remove incomplete checkpoint {}", dir.display()))?;
        }
    }
    let dir =
        newest.with_context(|| format!("--resume {}: no complete checkpoint in {}", path.display(), root.display()))?;
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let latest = root.join("latest");
    if std::fs::read_to_string(&latest).map(|t| t.trim().to_string()).ok().as_deref() != Some(name.as_str()) {
        tracing::warn!("{} did not name the newest complete checkpoint; it now names {name}", latest.display());
        write_bytes_atomic(&latest, &name)?;
    }
    Ok(dir)
}

/// What `--resume PATH` continues: the checkpoint [`resolve_resume`] finds and its sidecar.
pub fn resume_point(path: &Path) -> Result<(PathBuf, CheckpointMeta)> {
    let dir = resolve_resume(path)?;
    let meta = crate::checkpoint::load_meta(&dir)?;
    Ok((dir, meta))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{RunConfig, Variant};

    /// The step folders left in `run` after saving steps 1..=5 with `keep_checkpoints` = `keep`.
    fn kept_after_five_saves(keep: usize) -> Vec<i64> {
        let dir = tempfile::tempdir().unwrap();
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let _w = vs.root().var("w", &[2], nn::Init::Const(0.5));
        let mut cfg = RunConfig::for_variant(Variant::Backbone);
        cfg.train.keep_checkpoints = keep;
        let opt = Adam::new(&vs, 1e-3);
        for step in 1..=5 {
            save(dir.path(), &vs, Some(&opt), &CheckpointMeta::new(&cfg, 0, step)).unwrap();
        }
        assert_eq!(std::fs::read_to_string(dir.path().join("checkpoints/latest")).unwrap().trim(), "step-00000005");
        step_dirs(&dir.path().join("checkpoints")).into_iter().map(|(s, _)| s).collect()
    }

    #[test]
    fn a_run_keeps_as_many_checkpoints_as_its_config_says() {
        assert_eq!(kept_after_five_saves(RunConfig::for_variant(Variant::Backbone).train.keep_checkpoints), [4, 5]);
        assert_eq!(kept_after_five_saves(3), [3, 4, 5]);
        assert_eq!(kept_after_five_saves(0), [1, 2, 3, 4, 5]);
    }
}
