//! Beyond the paper (`hnet-plan`): learned full-resolution matching features, as MC-CNN learns the
//! matching cost (Žbontar & LeCun 2016). A small Siamese CNN (four 3×3 convolutions, a 9×9 pixel
//! receptive field) gives each pixel a feature vector; propagation and the last sub-pixel step
//! compare the two views' vectors by their cosine, averaged over a window (`model/plan/refine.rs`). Both run in training as at
//! inference, so the finest matching is learned from the photometric and proxy losses instead of
//! being fixed windows of the raw images.
use crate::model::layers::{normalise_image, ConvBlock, ReflectConv3x3};
use tch::{nn, nn::Module, Tensor};

/// Side of the window the two views' cosines are averaged over before propagation and the step
/// compare them: per-pixel cosines choose with one speckle per pixel (docs/experiments.md).
pub const WINDOW: i64 = 5;

/// Convolutions of the feature CNN (each 3×3): four give a 9×9 receptive field, MC-CNN's patch.
const LAYERS: usize = 4;

#[derive(Debug)]
pub struct FineFeatures {
    blocks: Vec<ConvBlock>,
    out: ReflectConv3x3,
}

impl FineFeatures {
    /// A CNN from RGB to `channels` features per pixel, `channels` wide throughout.
    pub fn new(vs: nn::Path, channels: i64) -> Self {
        let blocks = (0..LAYERS - 1)
            .map(|i| ConvBlock::new(&vs / format!("block{i}"), if i == 0 { 3 } else { channels }, channels))
            .collect();
        FineFeatures { blocks, out: ReflectConv3x3::new(&vs / "out", channels, channels) }
    }

    /// Features `[N, C, H, W]` of images `[N, 3, H, W]` in [0, 1] (normalised as the encoder's).
    pub fn forward(&self, images: &Tensor) -> Tensor {
        let x = normalise_image(images);
        let x = self.blocks.iter().fold(x, |x, b| b.forward(&x));
        self.out.forward(&x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn features_keep_the_size_and_see_nine_pixels_across() {
        tch::manual_seed(2);
        let vs = nn::VarStore::new(Device::Cpu);
        let net = FineFeatures::new(vs.root(), 8);
        let x = Tensor::rand([2, 3, 20, 30], (Kind::Float, Device::Cpu));
        let f = net.forward(&x);
        assert_eq!(f.size(), vec![2, 8, 20, 30]);
        // Changing one pixel changes the features within 4 pixels of it, and none farther.
        let y = x.copy();
        let _ = y.get(0).get(0).get(10).get(15).fill_(5.0);
        let changed = (net.forward(&y) - &f).abs().sum_dim_intlist(1i64, false, Kind::Float).get(0).gt(0.0);
        let cols = changed.any_dim(0, false);
        let first = cols.nonzero().min().int64_value(&[]);
        let last = cols.nonzero().max().int64_value(&[]);
        assert_eq!((first, last), (11, 19), "columns whose features changed");
    }
}
