//! Beyond the paper (`hnet-plan`, `model.learned_fill`): the learned fill's choice, a 1-D attention
//! along the row (as STTR's along the epipolar line) over the disparities at fixed offsets to the
//! left and right of a pixel. The check's fill copies the nearest consistent disparity beside a
//! halo, which lies one halo's width away: an offset, not a window's extreme. A candidate's score
//! is the dot product of the pixel's query with the key at the candidate's position (both from the
//! fill's trunk; the key also reads the candidate's left-right gap, whether its match leaves the
//! other view and its disparity) plus a learned bias per offset. Training reads the
//! softmax-weighted mean of the candidates' disparities, which has a gradient; inference reads the
//! mean too, or the candidate of the largest score (`model.learned_fill_pick`), since where the
//! scores hesitate between two surfaces their mean lies on neither. With
//! `model.learned_fill_vertical` the candidates also include the disparities at fixed offsets
//! above and below the pixel: along an outline that runs with the rows, every candidate of the row
//! lies on the same side of it.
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

/// Offsets in rows above and below a pixel (`model.learned_fill_vertical`), out to about the
/// blur of the network's output across an outline.
pub const VERTICAL_OFFSETS: [i64; 8] = [1, 2, 3, 4, 6, 8, 12, 16];

/// The signed offsets, leftwards then rightwards.
pub fn signed_offsets() -> Vec<i64> {
    signed(&OFFSETS)
}

/// `offsets` negated, then as they are.
fn signed(offsets: &[i64]) -> Vec<i64> {
    offsets.iter().map(|&o| -o).chain(offsets.iter().copied()).collect()
}

/// `t [N, C, H, W]` at each signed offset along the row, the row's end pixels repeated beyond it:
/// `[N, C, H, K, W]`, slot k holding `t[.., x + offset_k]`. Slices of one padded copy: a gather
/// along the row (`index_select` and a reorder) made the stage's forward pass twice as slow.
pub fn at_offsets(t: &Tensor) -> Tensor {
    shifted(t, 3, &OFFSETS)
}

/// `t [N, C, H, W]` at each signed offset along the column (upwards, then downwards), the column's
/// end pixels repeated beyond it: `[N, C, H, K, W]`, slot k holding `t[.., y + offset_k, x]`.
pub fn at_vertical_offsets(t: &Tensor) -> Tensor {
    shifted(t, 2, &VERTICAL_OFFSETS)
}

/// `t` at each signed offset along `dim` (2: rows, 3: columns), as slices of one copy padded by
/// its edge values: `[N, C, H, K, W]`.
fn shifted(t: &Tensor, dim: i64, offsets: &[i64]) -> Tensor {
    let n = t.size()[dim as usize];
    let reach = offsets[offsets.len() - 1];
    let pad = if dim == 3 { [reach, reach, 0, 0] } else { [0, 0, reach, reach] };
    let padded = t.replication_pad2d(pad);
    let slots: Vec<Tensor> = signed(offsets).iter().map(|&o| padded.narrow(dim, reach + o, n)).collect();
    Tensor::stack(&slots, 3)
}

#[derive(Debug)]
pub struct RowAttention {
    /// The pixel's query; starts at zero, so a fresh choice is the candidates' mean.
    query: Conv2d,
    key: Conv2d,
    /// A learned preference per offset (nearer or farther), added to every score.
    offset_bias: Tensor,
    /// Whether the candidates include those above and below ([`VERTICAL_OFFSETS`]).
    vertical: bool,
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
    /// Reads a trunk `trunk_channels` wide; `vertical` adds the candidates above and below.
    pub fn new(vs: nn::Path, trunk_channels: i64, vertical: bool) -> Self {
        let k = 2 * (OFFSETS.len() + if vertical { VERTICAL_OFFSETS.len() } else { 0 }) as i64;
        RowAttention {
            query: conv1x1_const(&vs / "query", trunk_channels, KEY, 0.0),
            key: conv1x1(&vs / "key", trunk_channels + KEY_PLANES, KEY),
            offset_bias: vs.zeros("offset_bias", &[k]),
            vertical,
        }
    }

    /// `t` at every candidate's position: the row's offsets, then (if vertical) the column's.
    fn candidates(&self, t: &Tensor) -> Tensor {
        match self.vertical {
            true => Tensor::cat(&[at_offsets(t), at_vertical_offsets(t)], 3),
            false => at_offsets(t),
        }
    }

    /// The chosen disparity `[N, 1, H, W]` in pixels, from the offsets' scores as `pick` says.
    pub fn forward(&self, row: &RowInputs, pick: FillPick) -> Tensor {
        let k = self.offset_bias.size()[0];
        let planes =
            [row.trunk.shallow_clone(), row.gap.abs(), row.outside.shallow_clone(), row.disp * DISPARITY_SCALE];
        let keys = self.candidates(&self.key.forward(&Tensor::cat(&planes, 1)));
        let query = self.query.forward(row.trunk).unsqueeze(3);
        let scores = (keys * query).sum_dim_intlist(1, true, Kind::Float) + self.offset_bias.view([1, 1, 1, k, 1]);
        let candidates = self.candidates(row.disp);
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

    /// Checks that `slots_of` on an `h × w` grid numbered 100 y + x holds, in slot k at each of
    /// `points` (y, x), the grid at `moved(y, x, offsets[k])`, clamped to the grid.
    fn check_slots(
        (h, w): (i64, i64),
        slots_of: fn(&Tensor) -> Tensor,
        offsets: &[i64],
        moved: fn(i64, i64, i64) -> (i64, i64),
        points: &[(i64, i64)],
    ) {
        let value = |y: i64, x: i64| (100 * y + x) as f32;
        let t = Tensor::from_slice(&(0..h).flat_map(|y| (0..w).map(move |x| value(y, x))).collect::<Vec<_>>())
            .view([1, 1, h, w]);
        let slots = slots_of(&t);
        assert_eq!(slots.size(), vec![1, 1, h, offsets.len() as i64, w]);
        for (k, &o) in offsets.iter().enumerate() {
            for &(y, x) in points {
                let (my, mx) = moved(y, x, o);
                let expected = value(my.clamp(0, h - 1), mx.clamp(0, w - 1));
                let got = slots.double_value(&[0, 0, y, k as i64, x]) as f32;
                assert_eq!(got, expected, "offset {o} at ({y}, {x})");
            }
        }
    }

    #[test]
    fn each_slot_holds_the_row_at_its_offset_with_the_ends_repeated() {
        let points = [(0, 0), (1, 5), (0, 35), (1, 69)];
        check_slots((2, 70), at_offsets, &signed_offsets(), |y, x, o| (y, x + o), &points);
    }

    #[test]
    fn each_vertical_slot_holds_the_column_at_its_offset_with_the_ends_repeated() {
        let points = [(0, 0), (5, 1), (20, 2), (39, 0)];
        check_slots((40, 3), at_vertical_offsets, &signed(&VERTICAL_OFFSETS), |y, x, o| (y + o, x), &points);
    }

    #[test]
    fn a_vertical_choice_can_take_the_disparity_below_a_pixel() {
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let attention = RowAttention::new(vs.root(), 4, true);
        let rows = 2 * OFFSETS.len();
        assert_eq!(attention.offset_bias.size(), vec![(rows + 2 * VERTICAL_OFFSETS.len()) as i64]);
        // Favour 4 rows down: its slot follows the row's candidates.
        let favoured = rows + signed(&VERTICAL_OFFSETS).iter().position(|&o| o == 4).unwrap();
        let _ = tch::no_grad(|| attention.offset_bias.get(favoured as i64).fill_(0.1));
        let (h, w) = (12, 30);
        let disp = Tensor::rand([1, 1, h, w], (Kind::Float, Device::Cpu)) * 20.0;
        let zeros = Tensor::zeros([1, 1, h, w], (Kind::Float, Device::Cpu));
        let trunk = Tensor::rand([1, 4, h, w], (Kind::Float, Device::Cpu));
        let row = RowInputs { trunk: &trunk, disp: &disp, gap: &zeros, outside: &zeros };
        let top = attention.forward(&row, FillPick::Top);
        for (y, x) in [(0, 0), (3, 20), (8, 29), (11, 7)] {
            let expected = disp.double_value(&[0, 0, (y + 4).min(h - 1), x]);
            assert_eq!(top.double_value(&[0, 0, y, x]), expected, "top pick at ({y}, {x})");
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
        let mean = at_offsets(&disp).mean_dim(3, false, Kind::Float);
        assert!(chosen.allclose(&mean, 1e-5, 1e-4, false), "a fresh choice is not the candidates' mean");
    }

    #[test]
    fn the_top_pick_is_the_disparity_at_the_offset_of_the_largest_score() {
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let attention = RowAttention::new(vs.root(), 4, false);
        // A fresh query scores every candidate by its offset's bias alone: favour 8 px to the right.
        let favoured = signed_offsets().iter().position(|&o| o == 8).unwrap();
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
}
