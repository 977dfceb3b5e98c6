//! Beyond the paper (`hnet-plan`, `model.learned_fill`): the learned fill's choice, a 1-D attention
//! along the row (as STTR's along the epipolar line) over the disparities at fixed offsets to the
//! left and right of a pixel, and with `model.learned_fill_stay` its own. The check's fill copies
//! the nearest consistent disparity beside a halo, which lies one halo's width away: an offset, not
//! a window's extreme. A candidate's score is the dot product of the pixel's query with the key at
//! the candidate's position (both from the fill's trunk; the key also reads the candidate's
//! left-right gap, whether its match leaves the other view and its disparity) plus a learned bias
//! per offset. Training reads the softmax-weighted mean of the candidates' disparities, which has
//! a gradient; inference reads the mean too, or the candidate of the largest score
//! (`model.learned_fill_pick`), since where the scores hesitate between two surfaces their mean
//! lies on neither.
use super::super::config::FillPick;
use super::super::layers::{conv1x1, conv1x1_const, Conv2d};
use super::learned_fill::{DISPARITY_SCALE, LOGIT_GAIN};
use tch::{nn, nn::Module, Kind, Tensor};

/// Offsets in pixels on each side of a pixel: dense near it, sparser out to about the widest halo
/// of the band Motorcycle is adapted with (64 px).
pub const OFFSETS: [i64; 16] = [1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 19, 24, 30, 38, 48, 60];

/// Channels of the queries and keys.
const KEY: i64 = 8;

/// What a key reads besides the trunk: the candidate's |gap|, whether its match leaves the other
/// view, and its disparity.
const KEY_PLANES: i64 = 3;

/// The signed offsets, leftwards then rightwards (-1 … -60, 1 … 60); with `stay`, 0 (the pixel
/// itself) between them (`model.learned_fill_stay`).
pub fn signed_offsets(stay: bool) -> Vec<i64> {
    let own = stay.then_some(0);
    OFFSETS.iter().map(|&o| -o).chain(own).chain(OFFSETS).collect()
}

/// `t [N, C, H, W]` at each of `offsets` along the row, the row's end pixels repeated beyond it:
/// `[N, C, H, K, W]`, slot k holding `t[.., x + offsets[k]]`. Slices of one padded copy: a gather
/// along the row (`index_select` and a reorder) made the stage's forward pass twice as slow.
pub fn at_offsets(t: &Tensor, offsets: &[i64]) -> Tensor {
    let w = t.size()[3];
    let reach = OFFSETS[OFFSETS.len() - 1];
    let padded = t.replication_pad2d([reach, reach, 0, 0]);
    let slots: Vec<Tensor> = offsets.iter().map(|&o| padded.narrow(3, reach + o, w)).collect();
    Tensor::stack(&slots, 3)
}

#[derive(Debug)]
pub struct RowAttention {
    /// The candidates' signed offsets ([`signed_offsets`]).
    offsets: Vec<i64>,
    /// The pixel's query; starts at zero, so a fresh choice is the candidates' mean.
    query: Conv2d,
    key: Conv2d,
    /// A learned preference per offset (nearer or farther), added to every score.
    offset_bias: Tensor,
}

/// What the attention reads of one view, mirrored as the fill runs it: `[N, C, H, W]` each.
pub struct RowInputs<'a> {
    /// The fill's trunk features.
    pub trunk: &'a Tensor,
    /// Disparity in pixels.
    pub disp: &'a Tensor,
    /// The left-right gap at the network's input scale.
    pub gap: &'a Tensor,
    /// 1 where the match leaves the other view, else 0.
    pub outside: &'a Tensor,
}

impl RowAttention {
    /// Reads a trunk `trunk_channels` wide; `stay`: the pixel's own disparity is a candidate too.
    pub fn new(vs: nn::Path, trunk_channels: i64, stay: bool) -> Self {
        let offsets = signed_offsets(stay);
        RowAttention {
            query: conv1x1_const(&vs / "query", trunk_channels, KEY, 0.0),
            key: conv1x1(&vs / "key", trunk_channels + KEY_PLANES, KEY),
            offset_bias: vs.zeros("offset_bias", &[offsets.len() as i64]),
            offsets,
        }
    }

    /// The chosen disparity `[N, 1, H, W]` in pixels, from the offsets' scores as `pick` says.
    pub fn forward(&self, row: &RowInputs, pick: FillPick) -> Tensor {
        let k = self.offsets.len() as i64;
        let planes =
            [row.trunk.shallow_clone(), row.gap.abs(), row.outside.shallow_clone(), row.disp * DISPARITY_SCALE];
        let keys = at_offsets(&self.key.forward(&Tensor::cat(&planes, 1)), &self.offsets);
        let query = self.query.forward(row.trunk).unsqueeze(3);
        let scores = (keys * query).sum_dim_intlist(1, true, Kind::Float) + self.offset_bias.view([1, 1, 1, k, 1]);
        let candidates = at_offsets(row.disp, &self.offsets);
        match pick {
            FillPick::Mean => {
                let weights = (scores * LOGIT_GAIN).softmax(3, Kind::Float);
                (weights * &candidates).sum_dim_intlist(3, false, Kind::Float)
            }
            FillPick::Top => candidates.gather(3, &scores.argmax(3, true), false).squeeze_dim(3),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn each_slot_holds_the_row_at_its_offset_with_the_ends_repeated() {
        let (h, w) = (2, 70);
        let value = |y: i64, x: i64| (100 * y + x) as f32;
        let t = Tensor::from_slice(&(0..h).flat_map(|y| (0..w).map(move |x| value(y, x))).collect::<Vec<_>>())
            .view([1, 1, h, w]);
        for stay in [false, true] {
            let offsets = signed_offsets(stay);
            assert_eq!(offsets.len(), 2 * OFFSETS.len() + usize::from(stay));
            let slots = at_offsets(&t, &offsets);
            assert_eq!(slots.size(), vec![1, 1, h, offsets.len() as i64, w]);
            for (k, &o) in offsets.iter().enumerate() {
                for (y, x) in [(0, 0), (1, 5), (0, 35), (1, 69)] {
                    let expected = value(y, (x + o).clamp(0, w - 1));
                    let got = slots.double_value(&[0, 0, y, k as i64, x]) as f32;
                    assert_eq!(got, expected, "offset {o} at ({y}, {x}), stay {stay}");
                }
            }
        }
    }

    #[test]
    fn a_fresh_choice_is_the_mean_of_the_candidates() {
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let attention = RowAttention::new(vs.root(), 4, false);
        let (h, w) = (3, 90);
        let disp = Tensor::rand([1, 1, h, w], (Kind::Float, Device::Cpu)) * 20.0;
        let zeros = Tensor::zeros([1, 1, h, w], (Kind::Float, Device::Cpu));
        let trunk = Tensor::rand([1, 4, h, w], (Kind::Float, Device::Cpu));
        let row = RowInputs { trunk: &trunk, disp: &disp, gap: &zeros, outside: &zeros };
        let chosen = attention.forward(&row, FillPick::Mean);
        let mean = at_offsets(&disp, &signed_offsets(false)).mean_dim(3, false, Kind::Float);
        assert!(chosen.allclose(&mean, 1e-5, 1e-4, false), "a fresh choice is not the candidates' mean");
    }

    #[test]
    fn the_top_pick_is_the_disparity_at_the_offset_of_the_largest_score() {
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let attention = RowAttention::new(vs.root(), 4, false);
        // A fresh query scores every candidate by its offset's bias alone: favour 8 px to the right.
        let favoured = signed_offsets(false).iter().position(|&o| o == 8).unwrap();
        let _ = tch::no_grad(|| attention.offset_bias.get(favoured as i64).fill_(0.1));
        let (h, w) = (2, 40);
        let disp = Tensor::rand([1, 1, h, w], (Kind::Float, Device::Cpu)) * 20.0;
        let zeros = Tensor::zeros([1, 1, h, w], (Kind::Float, Device::Cpu));
        let trunk = Tensor::rand([1, 4, h, w], (Kind::Float, Device::Cpu));
        let row = RowInputs { trunk: &trunk, disp: &disp, gap: &zeros, outside: &zeros };
        let (top, mean) = (attention.forward(&row, FillPick::Top), attention.forward(&row, FillPick::Mean));
        for (y, x) in [(0, 0), (1, 20), (0, 35), (1, 39)] {
            let expected = disp.double_value(&[0, 0, y, (x + 8).min(w - 1)]);
            assert_eq!(top.double_value(&[0, 0, y, x]), expected, "top pick at ({y}, {x})");
        }
        assert!(!mean.allclose(&top, 1e-3, 1e-3, false), "the mean is a blend, not the top candidate");
    }

    /// A fresh choice with the stay candidate, the query at zero, on random rows.
    fn fresh_stay_choice(vs: &nn::VarStore) -> (RowAttention, Tensor, Tensor) {
        tch::manual_seed(0);
        let attention = RowAttention::new(vs.root(), 4, true);
        let (h, w) = (2, 40);
        let disp = Tensor::rand([1, 1, h, w], (Kind::Float, Device::Cpu)) * 20.0;
        let trunk = Tensor::rand([1, 4, h, w], (Kind::Float, Device::Cpu));
        (attention, disp, trunk)
    }

    #[test]
    fn with_the_stay_candidate_the_top_pick_can_keep_the_pixel() {
        let vs = nn::VarStore::new(Device::Cpu);
        let (attention, disp, trunk) = fresh_stay_choice(&vs);
        let stay = attention.offsets.iter().position(|&o| o == 0).expect("a stay candidate");
        let _ = tch::no_grad(|| attention.offset_bias.get(stay as i64).fill_(0.1));
        let zeros = disp.zeros_like();
        let row = RowInputs { trunk: &trunk, disp: &disp, gap: &zeros, outside: &zeros };
        assert!(attention.forward(&row, FillPick::Top).equal(&disp), "favouring offset 0 did not keep the pixel");
    }

    #[test]
    fn taught_to_keep_its_pixels_the_stay_candidate_s_bias_gets_the_hand_computed_gradient() {
        let vs = nn::VarStore::new(Device::Cpu);
        let (attention, disp, trunk) = fresh_stay_choice(&vs);
        let zeros = disp.zeros_like();
        let row = RowInputs { trunk: &trunk, disp: &disp, gap: &zeros, outside: &zeros };
        let chosen = attention.forward(&row, FillPick::Mean);
        (&chosen - &disp).abs().mean(Kind::Float).backward();
        // A fresh choice weighs its K candidates alike, so d chosen / d bias_0 = GAIN (d - chosen) / K
        // and the L1 mean's gradient is -GAIN / K times the mean |chosen - d|.
        let k = attention.offsets.len() as f64;
        let expected = -LOGIT_GAIN / k * (&chosen - &disp).abs().mean(Kind::Float).double_value(&[]);
        let stay = attention.offsets.iter().position(|&o| o == 0).unwrap() as i64;
        let got = attention.offset_bias.grad().double_value(&[stay]);
        assert!(expected < -0.1, "the rows are too flat for the test: {expected}");
        assert!((got - expected).abs() < 1e-4 * expected.abs(), "stay bias gradient {got}, by hand {expected}");
    }
}
