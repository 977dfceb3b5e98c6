//! Inference on one pair: the checks of its input, and the disparity of both views at a chosen
//! network size, with the stages of a chosen config (`--network-only`, `for_width`).
use super::config::ModelConfig;
use super::hnet::{HNet, Mode, MIN_INPUT_SIDE};
use crate::image_io::resize_bilinear;
use anyhow::{bail, Result};
use tch::Tensor;

impl HNet {
    /// Rejects a pair `[3, H, W]` the network cannot take, naming the problem (smaller than
    /// 64×64 is fine: [`Self::predict_pair_with`] pads it).
    pub fn check_pair(left: &Tensor, right: &Tensor) -> Result<()> {
        let (ls, rs) = (left.size(), right.size());
        if ls.len() != 3 || ls[0] != 3 {
            bail!("expected images as [3, H, W], got {ls:?}");
        }
        if ls != rs {
            bail!("left and right images differ in size: {ls:?} vs {rs:?}");
        }
        Ok(())
    }

    /// Network disparity d = 1/D (0.1-baseline units) of both views at full resolution, inference mode.
    pub fn predict_disp(&self, left: &Tensor, right: &Tensor) -> (Tensor, Tensor) {
        let out = tch::no_grad(|| self.forward_t(left, right, Mode::Infer));
        out.views(0)
    }

    /// Network disparity `[H, W]` of both views for one pair `[3, H, W]` (on any device): the
    /// images are resized to the network input `size` (h, w) on `device`, and the disparities back.
    pub fn predict_pair_at(
        &self,
        left: &Tensor,
        right: &Tensor,
        size: (i64, i64),
        device: tch::Device,
    ) -> (Tensor, Tensor) {
        let (h, w) = (left.size()[1], left.size()[2]);
        let (dl, dr) = self.predict_pair_with(&self.cfg, left, right, size, device);
        (resize_bilinear(&dl, h, w), resize_bilinear(&dr, h, w))
    }

    /// [`HNet::predict_pair_at`] without the resize back (both views' disparities at `size`, on the
    /// CPU), with the stages of `stages`: this network's config, or one derived from it
    /// ([`ModelConfig::network_only`], [`ModelConfig::for_width`]).
    /// A side below [`MIN_INPUT_SIDE`] is padded (edge pixels repeated, below and to the right)
    /// and the output cropped back, in the units of the real width.
    pub fn predict_pair_with(
        &self,
        stages: &ModelConfig,
        left: &Tensor,
        right: &Tensor,
        size: (i64, i64),
        device: tch::Device,
    ) -> (Tensor, Tensor) {
        let (h, w) = size;
        let (ph, pw) = (h.max(MIN_INPUT_SIDE), w.max(MIN_INPUT_SIDE));
        let prep = |t: &Tensor| {
            let t = resize_bilinear(&t.to_device(device), h, w).unsqueeze(0);
            if (ph, pw) == (h, w) {
                t
            } else {
                t.pad([0, pw - w, 0, ph - h], "replicate", None)
            }
        };
        let out = tch::no_grad(|| self.infer_with(stages, &prep(left), &prep(right), w));
        let (dl, dr) = out.views(0);
        let cpu =
            |d: Tensor| d.narrow(2, 0, h).narrow(3, 0, w).squeeze_dim(0).squeeze_dim(0).to_device(tch::Device::Cpu);
        (cpu(dl), cpu(dr))
    }
}
