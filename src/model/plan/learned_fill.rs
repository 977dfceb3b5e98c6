//! Beyond the paper (`hnet-plan`, `model.learned_fill`): a learned stage for the pixels one camera
//! does not see, so that the network's own output handles them without post-processing. Behind a
//! near object's left outline the right camera sees a nearer surface, view synthesis has no right
//! answer, and the network gives such pixels the near disparity (a halo); at the left side the match
//! leaves the other image. The stage reads where its two views disagree (the left-right gap, as the
//! check of `consistency.rs` computes it), where the match leaves the other view, the view's image,
//! and the minima and maxima of its own disparity along the row over windows of 5 … 65 px; a
//! learned gate says where to move and a learned attention along the row (`row_attention.rs`)
//! which of the disparities beside the pixel to move to.
//! It is taught by the post-processing of its own input (by default the occlusion fills, the border
//! fill and the left-right check's fill of `occlusion.rs` and `consistency.rs`; with
//! `model.learned_fill_teacher` = `full`, every post-processing stage), its input detached: it
//! learns where its teacher acts and what it puts there, and does at best what it does, as a
//! network of its own.
use super::super::config::{FillPick, FillTeacher, ModelConfig};
use super::super::layers::{normalise_image, split_views, zero_conv, Conv2d};
use super::consistency::{left_right_gap, outside_other_view};
use super::edge::conv3x3;
use super::padding::SidePadding;
use super::post::post_process;
use super::row_attention::{RowAttention, RowInputs};
use tch::{nn, nn::Module, Kind, Tensor};

/// Widths in pixels of the row windows whose minimum and maximum the trunk reads (how far the
/// pixel's disparity is from them): the widest spans the band Motorcycle is adapted with (64 px).
pub const ROW_WINDOWS: [i64; 5] = [5, 9, 17, 33, 65];

/// Dilations of the residual blocks: with the stem, a receptive field of 65 pixels, so a pixel in
/// a halo sees the outline beside it.
const DILATIONS: [i64; 5] = [1, 2, 4, 8, 16];

/// Disparity in pixels → the network's input scale (as the edge refinement's).
pub(super) const DISPARITY_SCALE: f64 = 0.1;

/// The gate's logit at a fresh stage: closed everywhere (a probability of 0.03 % that the teacher
/// move a pixel), so a fresh stage changes nothing.
const GATE_OFFSET: f64 = -8.0;

/// The gate's logit above which the stage moves a pixel (a 2 % probability that the teacher moves
/// it). The teacher moves about a tenth of the pixels, and a gate trained by the logistic loss
/// stays below 0 on many of the moves it has learned; a fresh gate (at [`GATE_OFFSET`]) stays shut.
const GATE_OPEN: f64 = -4.0;

/// What the heads' outputs are multiplied by: Adam moves a weight by about its learning rate per
/// step, and the gate's logit has to move by about ten to open.
pub(super) const LOGIT_GAIN: f64 = 10.0;

/// Input planes: the image (3), the gap (1), whether the match leaves the other view (1), and the
/// disparity's distance to each window's minimum and maximum.
const INPUTS: i64 = 5 + 2 * ROW_WINDOWS.len() as i64;

#[derive(Debug)]
pub struct LearnedFill {
    stem: Conv2d,
    blocks: Vec<Conv2d>,
    /// Whether the teacher would move a pixel: a logit, which starts at [`GATE_OFFSET`].
    gate: Conv2d,
    /// Which disparity beside the pixel on its row to move to.
    choice: RowAttention,
}

/// Every window's minimum then maximum of `disp [N, 1, H, W]` along the row: `[N, 2K, H, W]`.
pub fn row_extremes(disp: &Tensor) -> Tensor {
    let max = |t: &Tensor, k: i64| t.max_pool2d([1, k], [1, 1], [0, k / 2], [1, 1], false);
    let minima = ROW_WINDOWS.iter().map(|&k| -max(&-disp, k));
    let maxima = ROW_WINDOWS.iter().map(|&k| max(disp, k));
    Tensor::cat(&minima.chain(maxima).collect::<Vec<_>>(), 1)
}

impl LearnedFill {
    /// `channels` wide throughout; `stay`: the choice also scores the pixel's own disparity
    /// (`model.learned_fill_stay`).
    pub fn new(vs: nn::Path, channels: i64, stay: bool) -> Self {
        let blocks = DILATIONS
            .iter()
            .enumerate()
            .map(|(i, &d)| conv3x3(&vs / format!("block{i}"), channels, channels, d))
            .collect();
        LearnedFill {
            stem: conv3x3(&vs / "stem", INPUTS, channels, 1),
            blocks,
            gate: zero_conv(&vs / "gate", channels, 1, 3),
            choice: RowAttention::new(&vs / "choice", channels, stay),
        }
    }

    /// `images [2B, 3, H, W]` in [0, 1] and `disp_px [2B, 1, H, W]` in pixels (left views first,
    /// detached by the caller). Right views run mirrored, so that the pixels their camera alone
    /// sees lie on the same side of an outline as a left view's. `pick` is how the choice reads
    /// its scores: [`FillPick::Mean`] in training, `model.learned_fill_pick` at inference.
    pub fn forward(&self, images: &Tensor, disp_px: &Tensor, pick: FillPick) -> Filled {
        let gap = left_right_gap(disp_px);
        let outside = outside_other_view(disp_px).to_kind(Kind::Float);
        let (images, disp, gap, outside) =
            (mirror_right(images), mirror_right(disp_px), mirror_right(&gap), mirror_right(&outside));
        let extremes = row_extremes(&disp);
        let distances = (&extremes - &disp).abs() * DISPARITY_SCALE;
        let gap = (gap * DISPARITY_SCALE).clamp(-5.0, 5.0);
        let planes = [normalise_image(&images), gap.shallow_clone(), outside.shallow_clone(), distances];
        let mut y = self.stem.forward(&Tensor::cat(&planes, 1)).leaky_relu();
        for conv in &self.blocks {
            y = (&y + conv.forward(&y)).leaky_relu();
        }
        let gate_logit = self.gate.forward(&y) * LOGIT_GAIN + GATE_OFFSET;
        let row = RowInputs { trunk: &y, disp: &disp, gap: &gap, outside: &outside };
        let target = self.choice.forward(&row, pick);
        // Where the gate says the teacher would move a pixel, it takes the choice; the loss trains
        // the gate as a classifier and the choice as a value, never a blend of the two.
        let moved = target.where_self(&gate_logit.gt(GATE_OPEN), &disp);
        Filled { disp: mirror_right(&moved), gate_logit: mirror_right(&gate_logit), target: mirror_right(&target) }
    }
}

/// `t [2B, …, W]` with its right views (the second half) mirrored; its own inverse.
fn mirror_right(t: &Tensor) -> Tensor {
    let (l, r) = split_views(t);
    Tensor::cat(&[l, r.flip([3])], 0)
}

/// The learned fill's output, `[2B, 1, H, W]` each, in pixels: the disparity, the gate's logit
/// (whether to move) and the disparity it would move to.
pub struct Filled {
    pub disp: Tensor,
    pub gate_logit: Tensor,
    pub target: Tensor,
}

/// What the learned fill is taught: the post-processing that `model.learned_fill_teacher` names
/// ([`FillTeacher`]) of its input `disp` (network units, padded grid; `unit` per pixel), without a
/// graph.
pub fn teacher_label(x: &Tensor, disp: &Tensor, stages: &ModelConfig, sides: &SidePadding, unit: f64) -> Tensor {
    let disp = disp.detach();
    let run = |teacher: &ModelConfig| {
        let plan = teacher.plan.as_ref().expect("the learned fill is a stage of hnet-plan's plan");
        tch::no_grad(|| post_process(x, &disp, plan, stages.disparity_band, sides, unit))
    };
    match stages.plan.as_ref().expect("hnet-plan's plan").learned_fill_teacher {
        FillTeacher::Fills => run(&stages.fills_only()),
        FillTeacher::Full => run(stages),
        FillTeacher::Mixed => mixed_label(&disp, &run(&stages.fills_only()), &run(stages), unit),
    }
}

/// The fills' label where they move `input` by more than [`MOVED_PX`], the full post-processing's
/// elsewhere (all three `unit` per pixel).
fn mixed_label(input: &Tensor, fills: &Tensor, full: &Tensor, unit: f64) -> Tensor {
    fills.where_self(&(fills - input).abs().gt(MOVED_PX * unit), full)
}

/// Pixels by which the teacher must move a pixel for the gate to be taught to open there.
pub const MOVED_PX: f64 = 0.5;

/// What the learned fill is taught from: its output, its input and its teacher's post-processing
/// of that input (the label), all in pixels.
pub struct FillTraining {
    pub filled: Filled,
    pub input: Tensor,
    pub label: Tensor,
}

/// Where the learned fill's choice is taught beside the pixels its teacher moves
/// (`train.learned_fill_choice_where_open`, `train.learned_fill_choice_open_apart`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ChoiceTaught {
    /// Only where the teacher moves a pixel.
    Moved,
    /// Also where the gate opens at inference, the label there the pixel's own disparity; one
    /// mean over both.
    Open,
    /// As `Open`, but the mean over the moves plus the mean over the open pixels the teacher
    /// leaves, so that the moves weigh as much however many pixels the gate opens on.
    OpenApart,
}

impl FillTraining {
    /// The gate learns, by a logistic loss, which pixels the teacher moves (by more than
    /// [`MOVED_PX`]); the choice learns, by L1 in pixels on those pixels, what it puts there, and
    /// with [`ChoiceTaught::Open`] or [`ChoiceTaught::OpenApart`] also on the pixels where the
    /// gate opens at inference, whose label is then their own disparity.
    /// A logistic loss keeps teaching a closed gate where it should open; an L1 loss on a gated
    /// blend stopped doing so once the gate saturated (closed everywhere within ten steps on a box
    /// scene).
    pub fn loss(&self, taught: ChoiceTaught) -> Tensor {
        let moved = (&self.label - &self.input).abs().gt(MOVED_PX);
        let gate = self.filled.gate_logit.binary_cross_entropy_with_logits::<Tensor>(
            &moved.to_kind(Kind::Float),
            None,
            None,
            tch::Reduction::Mean,
        );
        let error = (&self.filled.target - &self.label).abs();
        let mean_over = |pixels: &Tensor| {
            let pixels = pixels.to_kind(Kind::Float);
            (&error * &pixels).sum(Kind::Float) / pixels.sum(Kind::Float).clamp_min(1.0)
        };
        let open = || self.filled.gate_logit.detach().gt(GATE_OPEN);
        let choice = match taught {
            ChoiceTaught::Moved => mean_over(&moved),
            ChoiceTaught::Open => mean_over(&moved.logical_or(&open())),
            ChoiceTaught::OpenApart => mean_over(&moved) + mean_over(&open().logical_and(&moved.logical_not())),
        };
        gate + choice
    }

    /// The mean distance in pixels of the output to the label.
    pub fn error_px(&self) -> f64 {
        (&self.filled.disp - &self.label).abs().mean(Kind::Float).double_value(&[])
    }
}

#[cfg(test)]
mod tests {
    use super::super::consistency::fill_inconsistent;
    use super::*;
    use tch::{nn::OptimizerConfig, Device};

    /// One row of `w` pixels from `f`, as `[1, 1, 1, w]`.
    fn row(w: i64, f: impl Fn(i64) -> f64) -> Tensor {
        Tensor::from_slice(&(0..w).map(f).collect::<Vec<f64>>()).to_kind(Kind::Float).view([1, 1, 1, w])
    }

    #[test]
    fn row_extremes_are_the_window_s_minimum_and_maximum() {
        let w = 80;
        let d = row(w, |x| ((x * 37) % 23) as f64);
        let e = row_extremes(&d);
        assert_eq!(e.size(), vec![1, 2 * ROW_WINDOWS.len() as i64, 1, w]);
        let values: Vec<f64> = (0..w).map(|x| ((x * 37) % 23) as f64).collect();
        for (i, &k) in ROW_WINDOWS.iter().enumerate() {
            for x in [0, 3, 40, 79] {
                let window = &values[(x - k / 2).max(0) as usize..=(x + k / 2).min(w - 1) as usize];
                let (lo, hi) = window.iter().fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
                let at = |plane: usize| e.double_value(&[0, plane as i64, 0, x]);
                assert_eq!(at(i), lo, "minimum of {k} px at {x}");
                assert_eq!(at(ROW_WINDOWS.len() + i), hi, "maximum of {k} px at {x}");
            }
        }
    }

    #[test]
    fn the_mixed_label_is_the_fills_where_they_move_a_pixel_and_the_full_one_elsewhere() {
        // In units of 0.5 per pixel: the fills move x 1 by 4 px and x 2 by 0.4 px (under MOVED_PX).
        let input = row(4, |_| 3.0);
        let fills = row(4, |x| [3.0, 5.0, 3.2, 3.0][x as usize]);
        let full = row(4, |x| [4.0, 6.0, 2.0, 3.0][x as usize]);
        let mixed = mixed_label(&input, &fills, &full, 0.5);
        assert!(mixed.equal(&row(4, |x| [4.0, 5.0, 2.0, 3.0][x as usize])), "{mixed}");
    }

    #[test]
    fn where_open_the_choice_is_also_taught_where_the_gate_opens_and_the_teacher_stays() {
        // x 1: the teacher moves 3 → 7 px, gate open; x 2, 3 and 4: the teacher stays, gate open (a logit
        // over GATE_OPEN); x 0 and 5: the teacher stays, gate shut. The choice says 5 px everywhere.
        let input = row(6, |_| 3.0);
        let label = row(6, |x| if x == 1 { 7.0 } else { 3.0 });
        let gate_logit = row(6, |x| if (1..5).contains(&x) { GATE_OPEN + 1.0 } else { GATE_OFFSET });
        let choice_grad = |taught: ChoiceTaught| {
            let target = row(6, |_| 5.0).set_requires_grad(true);
            let filled = Filled { disp: input.shallow_clone(), gate_logit: gate_logit.shallow_clone(), target };
            let training = FillTraining { filled, input: input.shallow_clone(), label: label.shallow_clone() };
            training.loss(taught).backward();
            let grad = training.filled.target.grad();
            (0..6).map(|x| grad.double_value(&[0, 0, 0, x])).collect::<Vec<f64>>()
        };
        let close = |got: Vec<f64>, expected: [f64; 6]| {
            let near = got.iter().zip(expected).all(|(g, e)| (g - e).abs() < 1e-6);
            assert!(near, "{got:?}, by hand {expected:?}");
        };
        // The L1 mean over the taught pixels: −1 at x 1 (5 < 7) alone; where open, x 1 to 4 share
        // one mean, −¼ and +¼ (5 > 3); apart, the move is a mean of its own (−1) beside the mean
        // over the three pixels that stay (+⅓ each).
        close(choice_grad(ChoiceTaught::Moved), [0.0, -1.0, 0.0, 0.0, 0.0, 0.0]);
        close(choice_grad(ChoiceTaught::Open), [0.0, -0.25, 0.25, 0.25, 0.25, 0.0]);
        let third = 1.0 / 3.0;
        close(choice_grad(ChoiceTaught::OpenApart), [0.0, -1.0, third, third, third, 0.0]);
    }

    /// A scene of 8 rows: background at 2 px, a near box at 6 px over left x 20..30 (right x
    /// 14..24). The network's left view spreads the box 4 px onto the background it hides (the
    /// halo x 16..20), its right view is true; the left-right check fills the halo.
    fn halo_scene() -> (Tensor, Tensor, Tensor) {
        tch::manual_seed(3);
        let w = 48;
        let rows = |t: Tensor| t.expand([1, 1, 8, w], false).contiguous();
        let left = rows(row(w, |x| if (16..30).contains(&x) { 6.0 } else { 2.0 }));
        let right = rows(row(w, |x| if (14..24).contains(&x) { 6.0 } else { 2.0 }));
        let disp = Tensor::cat(&[left, right], 0);
        let images = Tensor::rand([2, 3, 8, w], (Kind::Float, Device::Cpu));
        let label = fill_inconsistent(&disp, 1.0);
        (images, disp, label)
    }

    #[test]
    fn a_fresh_stage_changes_nothing_and_its_heads_get_a_gradient() {
        let (images, disp, label) = halo_scene();
        let vs = nn::VarStore::new(Device::Cpu);
        let stage = LearnedFill::new(vs.root(), 8, false);
        let filled = stage.forward(&images, &disp, FillPick::Mean);
        assert!(filled.disp.equal(&disp), "a fresh stage moved the disparity");
        FillTraining { filled, input: disp, label }.loss(ChoiceTaught::Moved).backward();
        let grad = |name: &str| vs.variables()[name].grad().abs().sum(Kind::Float).double_value(&[]);
        assert!(grad("gate.weight") > 0.0, "the label does not reach the gate");
        assert!(grad("choice.query.weight") > 0.0, "the label does not reach the choice");
    }

    #[test]
    fn trained_on_the_check_s_fill_it_puts_the_background_in_the_halo() {
        let (images, disp, label) = halo_scene();
        let vs = nn::VarStore::new(Device::Cpu);
        tch::manual_seed(1);
        let stage = LearnedFill::new(vs.root(), 8, false);
        let mut opt = nn::Adam::default().build(&vs, 3e-3).unwrap();
        let halo = |t: &Tensor| t.get(0).narrow(2, 16, 4);
        let error = |t: &Tensor| (halo(t) - halo(&label)).abs().mean(Kind::Float).double_value(&[]);
        assert!(error(&disp) > 3.9, "the halo starts 4 px off");
        for _ in 0..100 {
            let (input, label) = (disp.shallow_clone(), label.shallow_clone());
            opt.backward_step(
                &FillTraining { filled: stage.forward(&images, &disp, FillPick::Mean), input, label }
                    .loss(ChoiceTaught::Moved),
            );
        }
        let out = tch::no_grad(|| stage.forward(&images, &disp, FillPick::Top).disp);
        assert!(error(&out) < 1.0, "the halo is still {} px off", error(&out));
        let elsewhere = (&out - &label).abs().mean(Kind::Float).double_value(&[]);
        assert!(elsewhere < 0.2, "the stage moved the rest by {elsewhere} px on average");
    }
}
