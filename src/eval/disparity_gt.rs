//! Readers for ground-truth disparity maps in pixels of the left image, in the formats stereo
//! benchmarks ship: PFM (Middlebury, SceneFlow), 16-bit PNG (KITTI 2012/2015: value / 256),
//! 8-bit PNG (value = disparity) and NumPy `.npy` / `.npz` (float32 or float64).
//! Every reader returns `[H, W]` float32 with NaN where the disparity is unknown: non-finite,
//! or ≤ 0 (KITTI's 0 and Middlebury's inf both mean "no measurement").
use anyhow::{bail, Context, Result};
use std::path::Path;
use tch::{Kind, Tensor};

/// File extensions [`load_gt_disparity`] reads, in the order a ground-truth folder is searched.
pub const GT_EXTENSIONS: [&str; 4] = ["pfm", "png", "npy", "npz"];

/// Array names preferred inside an `.npz`; otherwise its first array is used.
const NPZ_NAMES: [&str; 2] = ["disp", "disparity"];

/// Reads a ground-truth disparity map by its extension (see [`GT_EXTENSIONS`]).
pub fn load_gt_disparity(path: &Path) -> Result<Tensor> {
    let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
    let raw = match ext.as_str() {
        "pfm" => read_pfm(path),
        "png" => read_png_disparity(path),
        "npy" => read_npy_disparity(path),
        "npz" => read_npz_disparity(path),
        _ => bail!(
            "ground-truth disparity {} has an unknown extension (expected one of {})",
            path.display(),
            GT_EXTENSIONS.join(", ")
        ),
    }
    .with_context(|| format!("cannot read ground-truth disparity {}", path.display()))?;
    Ok(mark_invalid(&raw))
}

/// NaN wherever the value is non-finite or ≤ 0.
fn mark_invalid(t: &Tensor) -> Tensor {
    let t = t.to_kind(Kind::Float);
    let valid = t.isfinite().logical_and(&t.gt(0.0));
    t.where_self(&valid, &Tensor::from(f32::NAN))
}

/// PFM: "Pf" (one channel) or "PF" (three: the first is used), width, height, then a scale whose
/// sign gives the byte order (negative = little-endian); float rows are stored bottom to top.
pub fn read_pfm(path: &Path) -> Result<Tensor> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut pos = 0usize;
    let mut token = || -> Result<String> {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() && pos - start < 32 {
            pos += 1;
        }
        if start == pos {
            bail!("PFM header is truncated");
        }
        Ok(String::from_utf8_lossy(&bytes[start..pos]).into_owned())
    };
    let channels = match token()?.as_str() {
        "Pf" => 1,
        "PF" => 3,
        other => bail!("not a PFM file (magic {other:?}, expected \"Pf\" or \"PF\")"),
    };
    let w: usize = token()?.parse().context("PFM width is not a number")?;
    let h: usize = token()?.parse().context("PFM height is not a number")?;
    let scale: f64 = token()?.parse().context("PFM scale is not a number")?;
    if w == 0 || h == 0 || scale == 0.0 || !scale.is_finite() {
        bail!("PFM header has width {w}, height {h}, scale {scale}");
    }
    // exactly one whitespace byte separates the header from the data
    if pos >= bytes.len() || !bytes[pos].is_ascii_whitespace() {
        bail!("PFM header is not followed by a whitespace byte");
    }
    let data = &bytes[pos + 1..];
    let need = w * h * channels * 4;
    if data.len() < need {
        bail!("PFM data is truncated: {} bytes for {w}x{h}x{channels} floats ({need} needed)", data.len());
    }
    let little_endian = scale < 0.0;
    let mut out = vec![0f32; w * h];
    for file_row in 0..h {
        let row = h - 1 - file_row;
        for x in 0..w {
            let at = ((file_row * w + x) * channels) * 4;
            let b: [u8; 4] = data[at..at + 4].try_into().unwrap();
            out[row * w + x] = if little_endian { f32::from_le_bytes(b) } else { f32::from_be_bytes(b) };
        }
    }
    Ok(Tensor::from_slice(&out).view([h as i64, w as i64]))
}

/// Writes a one-channel little-endian PFM ("Pf", scale -1), rows bottom to top.
pub fn write_pfm(path: &Path, disp: &Tensor) -> Result<()> {
    let (h, w) = disp.size2().with_context(|| format!("PFM {} needs an [H, W] tensor", path.display()))?;
    let v = crate::image_io::to_vec_f32(disp)?;
    let mut bytes = format!("Pf\n{w} {h}\n-1.0\n").into_bytes();
    for row in (0..h as usize).rev() {
        for x in &v[row * w as usize..(row + 1) * w as usize] {
            bytes.extend_from_slice(&x.to_le_bytes());
        }
    }
    crate::image_io::write_bytes_atomic(path, &bytes)
}

/// A greyscale PNG: 16-bit is disparity × 256 (KITTI), 8-bit is the disparity itself.
fn read_png_disparity(path: &Path) -> Result<Tensor> {
    let img = image::open(path).with_context(|| format!("cannot decode PNG {}", path.display()))?;
    let (w, h) = (img.width() as i64, img.height() as i64);
    let values: Vec<f32> = match &img {
        image::DynamicImage::ImageLuma16(l) => l.as_raw().iter().map(|&v| v as f32 / 256.0).collect(),
        image::DynamicImage::ImageLuma8(l) => l.as_raw().iter().map(|&v| v as f32).collect(),
        other => bail!("disparity PNG must be 8- or 16-bit greyscale, got {:?}", other.color()),
    };
    Ok(Tensor::from_slice(&values).view([h, w]))
}

/// Accepts `[H, W]`, `[1, H, W]` or `[H, W, 1]` float32/float64 arrays.
fn disparity_array(t: Tensor, what: &str) -> Result<Tensor> {
    if !matches!(t.kind(), Kind::Float | Kind::Double) {
        bail!("{what} must be float32 or float64, got {:?}", t.kind());
    }
    let size = t.size();
    let t = match size.as_slice() {
        [_, _] => t,
        [1, h, w] | [h, w, 1] => t.reshape([*h, *w]),
        _ => bail!("{what} must be an [H, W] array, got shape {size:?}"),
    };
    Ok(t.to_kind(Kind::Float))
}

fn read_npy_disparity(path: &Path) -> Result<Tensor> {
    let t = crate::image_io::read_npy(path).with_context(|| format!("cannot read .npy {}", path.display()))?;
    disparity_array(t, "the .npy array")
}

/// The array named `disp` or `disparity`, else the first array of the archive.
fn read_npz_disparity(path: &Path) -> Result<Tensor> {
    check_zip(path)?;
    let arrays = Tensor::read_npz(path).with_context(|| format!("cannot read .npz {}", path.display()))?;
    let index = arrays.iter().position(|(name, _)| NPZ_NAMES.contains(&name.as_str())).unwrap_or(0);
    let Some((name, t)) = arrays.into_iter().nth(index) else {
        bail!(".npz archive holds no arrays");
    };
    disparity_array(t, &format!("array \"{name}\" of the .npz"))
}

/// Opens every entry of a zip archive: tch's `read_npz` panics on an entry it cannot open.
fn check_zip(path: &Path) -> Result<()> {
    let file = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(file))
        .with_context(|| format!("cannot read .npz {}: not a zip archive", path.display()))?;
    for i in 0..zip.len() {
        zip.by_index(i)
            .with_context(|| format!("cannot read .npz {}: entry {i} of the archive is damaged", path.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 3x4 disparities with two unknown pixels (written as inf, or 0 in PNG), values exact in all formats.
    fn gt_with_holes() -> (Vec<f32>, Vec<bool>) {
        let v = vec![10.0, 10.5, 20.0, 20.25, 10.0, f32::INFINITY, 20.0, 20.0, 12.0, 13.0, f32::INFINITY, 200.0];
        let valid = v.iter().map(|x| x.is_finite()).collect();
        (v, valid)
    }

    /// `t` equals `expect` (rounded to whole pixels when `whole`) where valid and is NaN elsewhere.
    fn check(t: &Tensor, expect: &[f32], valid: &[bool], whole: bool) {
        assert_eq!(t.size(), vec![3, 4]);
        let got = crate::image_io::to_vec_f32(t).unwrap();
        for (i, ((g, e), ok)) in got.iter().zip(expect).zip(valid).enumerate() {
            let e = if whole { e.round() } else { *e };
            if *ok {
                assert!((g - e).abs() < 1e-6, "pixel {i}: {g} vs {e}");
            } else {
                assert!(g.is_nan(), "pixel {i} should be invalid, got {g}");
            }
        }
    }

    #[test]
    fn every_format_reads_the_same_values_and_mask() {
        let dir = tempfile::tempdir().unwrap();
        let (v, valid) = gt_with_holes();
        let t = Tensor::from_slice(&v).view([3, 4]);
        let zeroed = Tensor::from_slice(&v.iter().map(|x| if x.is_finite() { *x } else { 0.0 }).collect::<Vec<_>>())
            .view([3, 4]);
        let p = |n: &str| dir.path().join(n);
        write_pfm(&p("a.pfm"), &t).unwrap();
        crate::image_io::save_png16(&p("a16.png"), &zeroed, 256.0).unwrap();
        let bytes: Vec<u8> = v.iter().map(|x| if x.is_finite() { x.round() as u8 } else { 0 }).collect();
        image::GrayImage::from_raw(4, 3, bytes).unwrap().save(p("a8.png")).unwrap();
        t.write_npy(p("a32.npy")).unwrap();
        t.to_kind(Kind::Double).write_npy(p("a64.npy")).unwrap();
        let nan_holes: Vec<f32> = v.iter().map(|x| if x.is_finite() { *x } else { f32::NAN }).collect();
        Tensor::from_slice(&nan_holes).view([3, 4]).write_npy(p("nan.npy")).unwrap();
        let other = Tensor::zeros([2, 2], (Kind::Float, tch::Device::Cpu));
        Tensor::write_npz(&[("first", &other), ("disp", &t)], p("named.npz")).unwrap();
        Tensor::write_npz(&[("arr_0", &t.to_kind(Kind::Double))], p("first.npz")).unwrap();
        for name in ["a.pfm", "a16.png", "a32.npy", "a64.npy", "nan.npy", "named.npz", "first.npz"] {
            // the values are multiples of 1/256, so the 16-bit PNG holds them exactly too
            check(&load_gt_disparity(&p(name)).unwrap(), &v, &valid, false);
        }
        // 8-bit PNG holds whole pixels: 10.5 -> 11 (written rounded), 20.25 -> 20
        check(&load_gt_disparity(&p("a8.png")).unwrap(), &v, &valid, true);
    }

    #[test]
    fn pfm_big_endian_three_channel_and_bottom_up_rows() {
        let dir = tempfile::tempdir().unwrap();
        // 2 wide, 2 high, 3 channels, big-endian (positive scale); file rows: bottom row first
        let mut bytes = b"PF\n2 2\n1.0\n".to_vec();
        for v in [3.0f32, 0.0, 0.0, 4.0, 0.0, 0.0, 1.0, 9.0, 9.0, 2.0, 9.0, 9.0] {
            bytes.extend_from_slice(&v.to_be_bytes());
        }
        let path = dir.path().join("b.pfm");
        std::fs::write(&path, &bytes).unwrap();
        let t = load_gt_disparity(&path).unwrap();
        assert_eq!(crate::image_io::to_vec_f32(&t).unwrap(), vec![1.0, 2.0, 3.0, 4.0]);
    }

    #[test]
    fn corrupt_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = |n: &str| dir.path().join(n);
        std::fs::write(p("short.pfm"), b"Pf\n4 4\n-1.0\n\0\0\0\0").unwrap();
        std::fs::write(p("magic.pfm"), b"P6\n4 4\n255\n").unwrap();
        std::fs::write(p("junk.npy"), b"junk").unwrap();
        std::fs::write(p("junk.npz"), b"junk").unwrap();
        std::fs::write(p("junk.png"), b"junk").unwrap();
        image::RgbImage::new(2, 2).save(p("rgb.png")).unwrap();
        Tensor::zeros([2, 2, 2], (Kind::Float, tch::Device::Cpu)).write_npy(p("cube.npy")).unwrap();
        Tensor::zeros([2, 2], (Kind::Int64, tch::Device::Cpu)).write_npy(p("int.npy")).unwrap();
        for (name, says) in [
            ("short.pfm", "truncated"),
            ("magic.pfm", "not a PFM"),
            ("junk.npy", "cannot read .npy"),
            ("junk.npz", "cannot read .npz"),
            ("junk.png", "cannot decode PNG"),
            ("rgb.png", "greyscale"),
            ("cube.npy", "shape"),
            ("int.npy", "float32 or float64"),
            ("missing.pfm", "cannot read"),
            ("x.tiff", "unknown extension"),
        ] {
            let err = format!("{:#}", load_gt_disparity(&p(name)).unwrap_err());
            assert!(err.contains(name) && err.contains(says), "{name}: {err}");
        }
    }
}
