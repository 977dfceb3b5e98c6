//! Images and arrays as tensors: PNG/JPEG in, 8- and 16-bit PNG and float32 `.npy` out, with
//! errors that name the file and atomic writes.
use super::files::write_atomic;
use anyhow::{bail, Context, Result};
use std::path::Path;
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

/// Reads a `.npy` array, refusing a file whose data is shorter or longer than its header says
/// (libtorch's reader fills a truncated array without a word).
pub fn read_npy(path: &Path) -> Result<Tensor> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    // NumPy's format: 6-byte magic, 2 version bytes, then the header length (u16 in version 1,
    // u32 from version 2) and the header; the data follows.
    let header_end = match bytes.get(6) {
        Some(1) if bytes.len() >= 10 => 10 + u16::from_le_bytes([bytes[8], bytes[9]]) as usize,
        Some(2) | Some(3) if bytes.len() >= 12 => {
            12 + u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize
        }
        _ => bail!("{} is not a .npy file (no NumPy header)", path.display()),
    };
    let t = Tensor::read_npy(path).with_context(|| format!("cannot read .npy {}", path.display()))?;
    let expected = t.numel() * t.kind().elt_size_in_bytes();
    let data = bytes.len().saturating_sub(header_end);
    if data != expected {
        bail!(
            "{} holds {data} bytes of data, but its header ({:?}, {:?}) needs {expected}",
            path.display(),
            t.size(),
            t.kind()
        );
    }
    Ok(t)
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
}
