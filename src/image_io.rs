//! Reading and writing images as tensors, with errors that name the file, and atomic writes
//! (temporary file + rename) so an interrupted run never leaves a torn output.
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use tch::{Kind, Tensor};

/// Loads an 8- or 16-bit PNG/JPEG as a `[3, H, W]` float tensor in [0, 1]; greyscale is replicated.
pub fn load_rgb(path: &Path) -> Result<Tensor> {
    let img = image::open(path).with_context(|| format!("cannot read image {}", path.display()))?;
    let rgb = img.to_rgb32f();
    let (w, h) = rgb.dimensions();
    if w == 0 || h == 0 {
        bail!("image {} is empty", path.display());
    }
    let t = Tensor::from_slice(rgb.as_raw()).view([h as i64, w as i64, 3]).permute([2, 0, 1]);
    Ok(t.contiguous())
}

/// Loads a single-channel 16-bit PNG as raw integer values `[H, W]` (f32), e.g. KITTI depth ×256.
pub fn load_png16(path: &Path) -> Result<Tensor> {
    let img = image::open(path).with_context(|| format!("cannot read 16-bit PNG {}", path.display()))?;
    let l = img.to_luma16();
    let (w, h) = l.dimensions();
    let v: Vec<f32> = l.as_raw().iter().map(|&x| x as f32).collect();
    Ok(Tensor::from_slice(&v).view([h as i64, w as i64]))
}

/// A sibling temporary path in the same folder, so `rename` is atomic.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

/// Flushes a file, or a folder's entries (after a rename), to the disk.
pub fn sync_path(path: &Path) -> Result<()> {
    std::fs::File::open(path).and_then(|f| f.sync_all()).with_context(|| format!("cannot sync {} to disk", path.display()))
}

/// The folder holding `path` ("." for a bare file name).
fn parent_dir(path: &Path) -> &Path {
    path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."))
}

/// Writes with `write` into a temporary file, syncs it, renames it over `path` and syncs the
/// folder, so that after a crash `path` holds either the old or the whole new content.
pub fn write_atomic(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let dir = parent_dir(path);
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create folder {}", dir.display()))?;
    let tmp = temp_path(path);
    let result = write(&tmp).and_then(|_| sync_path(&tmp)).and_then(|_| {
        std::fs::rename(&tmp, path).with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))?;
        sync_path(dir)
    });
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.with_context(|| format!("cannot write {}", path.display()))
}

/// Bilinear resize (align_corners = false) of a `[H, W]`, `[C, H, W]` or `[B, C, H, W]` tensor to
/// `h × w`, as float; returned unchanged (but as float) when it already has that size. Shrinking
/// is antialiased (the filter widens with the factor, as PIL and torchvision's antialias do), so
/// fine texture is averaged instead of aliased.
pub fn resize_bilinear(t: &Tensor, h: i64, w: i64) -> Tensor {
    let dims = t.dim();
    let s = t.size();
    let t = t.to_kind(Kind::Float);
    if s[dims - 2] == h && s[dims - 1] == w {
        return t;
    }
    let t4 = match dims {
        2 => t.unsqueeze(0).unsqueeze(0),
        3 => t.unsqueeze(0),
        _ => t,
    };
    let shrinks = h < s[dims - 2] || w < s[dims - 1];
    let out = if shrinks {
        t4.internal_upsample_bilinear2d_aa([h, w], false, None, None)
    } else {
        t4.upsample_bilinear2d([h, w], false, None, None)
    };
    match dims {
        2 => out.squeeze_dim(0).squeeze_dim(0),
        3 => out.squeeze_dim(0),
        _ => out,
    }
}

/// Writes `bytes` (e.g. a JSON text) to `path` atomically.
pub fn write_bytes_atomic(path: &Path, bytes: impl AsRef<[u8]>) -> Result<()> {
    write_atomic(path, |tmp| Ok(std::fs::write(tmp, bytes.as_ref())?))
}

/// Flattens a float tensor to a Vec<f32> (any shape).
pub fn to_vec_f32(t: &Tensor) -> Result<Vec<f32>> {
    let t = t.to_kind(Kind::Float).to_device(tch::Device::Cpu).contiguous().view([-1]);
    Ok(Vec::<f32>::try_from(&t)?)
}

/// Saves a `[3, H, W]` tensor in [0, 1] as an 8-bit RGB PNG.
pub fn save_rgb(path: &Path, t: &Tensor) -> Result<()> {
    let (c, h, w) = t.size3()?;
    if c != 3 {
        bail!("save_rgb expects 3 channels, got {c}");
    }
    let hwc = to_vec_f32(&t.permute([1, 2, 0]))?;
    let bytes: Vec<u8> = hwc.iter().map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
    let img = image::RgbImage::from_raw(w as u32, h as u32, bytes).context("rgb buffer size")?;
    write_atomic(path, |tmp| Ok(img.save_with_format(tmp, image::ImageFormat::Png)?))
}

/// Saves an `[H, W]` tensor as a 16-bit greyscale PNG of `round(value * scale)`, clamped to u16.
pub fn save_png16(path: &Path, t: &Tensor, scale: f64) -> Result<()> {
    let (h, w) = t.size2()?;
    let v = to_vec_f32(t)?;
    let px: Vec<u16> = v.iter().map(|x| ((*x as f64) * scale).round().clamp(0.0, 65535.0) as u16).collect();
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(w as u32, h as u32, px)
        .context("png16 buffer size")?;
    write_atomic(path, |tmp| Ok(img.save_with_format(tmp, image::ImageFormat::Png)?))
}

/// Saves an `[H, W]` float tensor as a float32 `.npy`.
pub fn save_npy(path: &Path, t: &Tensor) -> Result<()> {
    let t = t.to_kind(Kind::Float).to_device(tch::Device::Cpu).contiguous();
    write_atomic(path, |tmp| Ok(t.write_npy(tmp)?))
}

/// matplotlib's magma colour map (its 256-entry table, via `colorous`), x in [0, 1]; NaN → 0.
pub fn magma(x: f32) -> [u8; 3] {
    let x = if x.is_finite() { x.clamp(0.0, 1.0) } else { 0.0 };
    colorous::MAGMA.eval_continuous(x as f64).as_array()
}

/// Colour-maps an inverse-depth-like map `[H, W]` (near = large = bright), normalised by its
/// 95th percentile as monodepth2's pictures are, into an RGB tensor `[3, H, W]` in [0, 1].
pub fn colorize_inverse(inv: &Tensor) -> Result<Tensor> {
    let (h, w) = inv.size2()?;
    let v = to_vec_f32(inv)?;
    let mut sorted: Vec<f32> = v.iter().copied().filter(|x| x.is_finite()).collect();
    sorted.sort_by(f32::total_cmp);
    let lo = sorted.first().copied().unwrap_or(0.0);
    let hi = sorted.get(((sorted.len() as f32 * 0.95) as usize).min(sorted.len().saturating_sub(1))).copied().unwrap_or(1.0);
    let span = (hi - lo).max(1e-12);
    let mut rgb = Vec::with_capacity(v.len() * 3);
    for x in &v {
        let c = magma((x - lo) / span);
        rgb.extend(c.iter().map(|&b| b as f32 / 255.0));
    }
    Ok(Tensor::from_slice(&rgb).view([h, w, 3]).permute([2, 0, 1]).contiguous())
}

/// Checks that a file exists and is readable, naming it otherwise.
pub fn require_file(path: &Path, what: &str) -> Result<()> {
    if !path.is_file() {
        bail!("{what} {} does not exist or is not a file", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgb_and_png16_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let t = Tensor::arange(3 * 4 * 5, (Kind::Float, tch::Device::Cpu)).view([3, 4, 5]) / 59.0;
        let p = dir.path().join("a.png");
        save_rgb(&p, &t).unwrap();
        let back = load_rgb(&p).unwrap();
        assert_eq!(back.size(), vec![3, 4, 5]);
        assert!((back - &t).abs().max().double_value(&[]) < 0.5 / 255.0 + 1e-6);
        let d = Tensor::from_slice(&[1.5f32, 80.0, 0.0, 255.99]).view([2, 2]);
        let p16 = dir.path().join("d.png");
        save_png16(&p16, &d, 256.0).unwrap();
        let raw = load_png16(&p16).unwrap();
        assert_eq!(to_vec_f32(&raw).unwrap(), vec![384.0, 20480.0, 0.0, 65533.0]);
    }

    #[test]
    fn missing_image_names_the_file() {
        let err = load_rgb(Path::new("/no/such/left.png")).unwrap_err();
        assert!(format!("{err:#}").contains("/no/such/left.png"));
    }

    #[test]
    fn magma_is_matplotlibs_table() {
        // matplotlib 3.11's _magma_data rows 0, 64, 128, 191 and 255, × 255 and rounded (the old
        // 6-anchor approximation was 18 units off at some of them).
        for (k, rgb) in [(0, [0, 0, 4]), (64, [81, 18, 124]), (128, [183, 55, 121]), (191, [251, 135, 97]), (255, [252, 253, 191])] {
            let got = magma(k as f32 / 255.0);
            let off = got.iter().zip(rgb).map(|(&a, b)| (a as i32 - b).abs()).max().unwrap();
            assert!(off <= 1, "row {k}: {got:?}, matplotlib {rgb:?}");
        }
        assert_eq!(magma(f32::NAN), magma(0.0));
    }
}
