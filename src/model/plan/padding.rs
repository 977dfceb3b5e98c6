//! Beyond the paper (`hnet-plan`, `model.side_padding`): the geometry of images padded at the
//! sides before the network. Every convolution pads with zeros, so an edge pixel's features depend
//! on its distance to the side while its partner in the other view sits at another distance; with
//! the edge columns repeated outwards first, both see the same surroundings. Grids over the padded
//! input are cropped back to the image, and widths and bands refer to the real image.
use tch::Tensor;

/// Padding of `pad` pixels on each side of images `image_w` wide.
#[derive(Clone, Copy, Debug)]
pub struct SidePadding {
    pub pad: i64,
    pub image_w: i64,
}

impl SidePadding {
    /// `[N, C, H, W]` with `pad` edge-replicated columns added on each side (unchanged if 0).
    pub fn apply(&self, x: &Tensor) -> Tensor {
        if self.pad > 0 {
            x.pad([self.pad, self.pad, 0, 0], "replicate", None)
        } else {
            x.shallow_clone()
        }
    }

    pub fn padded_w(&self) -> i64 {
        self.image_w + 2 * self.pad
    }

    /// k of a grid `fw` wide over the padded input: 2^k input pixels per grid pixel.
    pub fn grid_shift(&self, fw: i64) -> i64 {
        (self.padded_w() as f64 / fw as f64).log2().round() as i64
    }

    /// (first real column, real columns) of a grid `fw` wide over the padded input.
    pub fn real_columns(&self, fw: i64) -> (i64, i64) {
        let k = self.grid_shift(fw);
        (self.pad >> k, (self.image_w as f64 / (1 << k) as f64).ceil() as i64)
    }

    /// `f` applied to the image's columns of a grid `[…, fw]` over the padded input; the padded
    /// columns pass through unchanged.
    pub fn on_real_columns(&self, t: &Tensor, f: impl FnOnce(&Tensor) -> Tensor) -> Tensor {
        let fw = t.size()[t.dim() - 1];
        let (first, n) = self.real_columns(fw);
        if self.pad == 0 {
            return f(t);
        }
        Tensor::cat(&[t.narrow(-1, 0, first), f(&t.narrow(-1, first, n)), t.narrow(-1, first + n, fw - first - n)], -1)
    }

    /// A grid `[…, fw]` over the padded input cropped back to the image's columns.
    pub fn crop(&self, t: Tensor) -> Tensor {
        if self.pad == 0 {
            return t;
        }
        let (first, n) = self.real_columns(t.size()[t.dim() - 1]);
        t.narrow(-1, first, n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn every_grid_crops_back_to_the_image_columns() {
        let p = SidePadding { pad: 32, image_w: 100 };
        // Values 1 … 100, so zero padding would differ from the repeated edge columns.
        let x = (Tensor::arange(100, (Kind::Float, Device::Cpu)) + 1.0).view([1, 1, 1, 100]);
        let padded = p.apply(&x);
        assert_eq!(padded.size()[3], 164);
        assert_eq!(p.crop(padded.shallow_clone()).view([-1]), x.view([-1]), "full-resolution crop");
        // Grids at strides 2 … 32 (ceil sizes, as strided convolutions give) keep ceil(100 / 2^k).
        for k in 1..=5 {
            let fw = (164f64 / (1 << k) as f64).ceil() as i64;
            assert_eq!(p.grid_shift(fw), k);
            assert_eq!(p.real_columns(fw), (32 >> k, (100f64 / (1 << k) as f64).ceil() as i64), "stride 2^{k}");
        }
        let ones = Tensor::ones([32], (Kind::Float, Device::Cpu));
        assert_eq!(padded.narrow(3, 0, 32).view([-1]), ones, "left edge column repeated");
        assert_eq!(padded.narrow(3, 132, 32).view([-1]), &ones * 100.0, "right edge column repeated");
        // A map over the real columns leaves the padding alone.
        let mapped = p.on_real_columns(&padded, |real| real + 1.0);
        assert_eq!(p.crop(mapped.shallow_clone()).view([-1]), x.view([-1]) + 1.0);
        assert_eq!(mapped.narrow(3, 0, 32), padded.narrow(3, 0, 32));
        assert_eq!(mapped.narrow(3, 132, 32), padded.narrow(3, 132, 32));
    }
}
