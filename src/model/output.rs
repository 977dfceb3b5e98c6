//! What a forward pass of the H-Net returns (its disparities at every scale and what the loss
//! sees besides them) and what it can record on the way (attention matrices, a proxy teacher).
use super::attention::MutualAttention;
use super::layers::split_views;
use super::plan::learned_fill::FillTraining;
use super::plan::padding::SidePadding;
use crate::profile::time;
use tch::Tensor;

/// One attention block's matching matrix M^{l→r} for the first pair of a batch: `[h, w, w]`
/// (MEA, per row) or `[1, hw, hw]` (MNL); rows index left positions, columns right positions.
pub struct AttentionRecord {
    pub place: String,
    pub scope: super::config::Scope,
    pub height: i64,
    pub width: i64,
    pub matching: Tensor,
}

/// Network disparities d = 1/D (§3.1) at scales 0 (full) … 3 (1/8), each `[2B, 1, h_s, w_s]`,
/// left views first; `hnet-plan` also returns the plan's read-out it refined.
pub struct HNetOutput {
    pub disps: Vec<Tensor>,
    pub readout: Option<Tensor>,
    /// The learned full-resolution matching features `[2B, C, H, W]`, when the network has them.
    pub fine_features: Option<Tensor>,
    /// The decoder's own full-resolution disparity when the learned features' matching replaced
    /// it in `disps[0]`: that matching passes it no gradient, so the loss sees it as well.
    pub decoder_full: Option<Tensor>,
    /// The iterative refinement's full-resolution outputs before its last (which is `disps[0]`).
    pub iterations: Vec<Tensor>,
    /// In training, the learned fill's output, input and label, the occlusion fills of its input
    /// (`model/plan/learned_fill.rs`; pixels, full resolution). At inference its output is
    /// `disps[0]`; in training `disps[0]` stays its input, which view synthesis trains.
    pub learned_fill: Option<FillTraining>,
}

impl HNetOutput {
    /// (left, right) disparity maps at `scale`.
    pub fn views(&self, scale: usize) -> (Tensor, Tensor) {
        split_views(&self.disps[scale])
    }

    /// The full-resolution (left, right) disparities that a loss on them trains: the decoder's own
    /// where the learned features' matching replaced them (that matching passes no gradient).
    pub fn trained_full_res(&self) -> (Tensor, Tensor) {
        split_views(self.decoder_full.as_ref().unwrap_or(&self.disps[0]))
    }

    /// What the loss of Eq. 9 sees: the (left, right) disparities of the first `scales` scales,
    /// then the plan's read-out (trained by view synthesis too, so the matching learns directly) and
    /// the decoder's own full-resolution output where learned features' matching replaced it, and
    /// the iterative refinement's earlier iterations (RAFT-Stereo's loss on every iteration).
    pub fn loss_disps(&self, scales: usize) -> Vec<(Tensor, Tensor)> {
        let mut v: Vec<_> = (0..scales.min(self.disps.len())).map(|s| self.views(s)).collect();
        v.extend(self.readout.as_ref().map(split_views));
        v.extend(self.decoder_full.as_ref().map(split_views));
        v.extend(self.iterations.iter().map(split_views));
        v
    }
}

/// What a forward pass records besides its output.
pub(super) enum Recording<'a> {
    /// Every attention block's matching matrix (for pictures).
    Attention(&'a mut Vec<AttentionRecord>),
    /// The teacher of proxy supervision.
    Teacher { disp: &'a mut Option<Tensor>, fill: bool },
}

/// Runs attention blocks, recording their matching matrices when asked.
pub(super) struct Attend<'a, 'r> {
    pub(super) sides: &'a SidePadding,
    pub(super) batch: i64,
    pub(super) record: Option<&'r mut Vec<AttentionRecord>>,
}

impl Attend<'_, '_> {
    pub(super) fn run(&mut self, att: &MutualAttention, f: &Tensor, place: String) -> (Tensor, Tensor) {
        let (y, m) = time("attention", || att.forward_pair_with_matching(f));
        if let Some(rec) = self.record.as_deref_mut() {
            // The first image's l→r groups: its h rows (MEA) or its one image (MNL), with the
            // padded columns cropped (padding is MEA-only).
            let groups = m.size()[0] / (2 * self.batch);
            let (h, fw) = (f.size()[2], f.size()[3]);
            let sides = self.sides;
            let matching = sides.crop(sides.crop(m.narrow(0, 0, groups)).transpose(1, 2)).transpose(1, 2);
            rec.push(AttentionRecord {
                place,
                scope: att.scope(),
                height: h,
                width: sides.real_columns(fw).1.min(fw),
                matching,
            });
        }
        (y, m)
    }
}
