//! Beyond the paper (`hnet-plan`): a disparity read out of a band-limited MEA transport plan, as
//! STTR regresses disparity from its OT plan (Li et al., ICCV 2021, §3.4). For each pixel, the
//! plan's row gives a weight to every admissible match; the disparity is the weighted mean of the
//! displacement over a small window around the row's mode, so that a second, distant mode (a
//! repeated texture) cannot pull the estimate into the middle of the band.
use tch::{Kind, Tensor};

/// Half-width (feature pixels) of the window around the mode that the read-out averages over.
pub const MODE_WINDOW: i64 = 2;

/// Disparities in feature pixels `[2B, 1, H, W]` (left views first) from the MEA matching of a
/// pair batch `[2B·H, W, W]`: groups 0..B·H are l→r (rows: left x_j, columns: right x_k, so
/// d = x_j − x_k), groups B·H.. are r→l (rows: right x_j, d = x_k − x_j).
pub fn plan_disparity(plan: &Tensor, batch2: i64, height: i64) -> Tensor {
    let (g, p, _) = plan.size3().expect("[G, P, P] matching");
    let x = Tensor::arange(p, (Kind::Float, plan.device()));
    let shift = x.unsqueeze(1) - x.unsqueeze(0); // x_j − x_k
    let displacement = Tensor::stack(&[shift.shallow_clone(), shift.neg()], 0).unsqueeze(1); // [2, 1, P, P]
    let plan4 = plan.to_kind(Kind::Float).view([2, g / 2, p, p]);
    let mode = plan4.argmax(3, true); // [2, G/2, P, 1]
    let cols = Tensor::arange(p, (Kind::Int64, plan.device())).view([1, 1, 1, p]);
    let near_mode = (cols - mode).abs().le(MODE_WINDOW).to_kind(Kind::Float);
    let weights = plan4 * near_mode;
    let num = (&weights * displacement).sum_dim_intlist(3i64, false, Kind::Float);
    let den = weights.sum_dim_intlist(3i64, false, Kind::Float).clamp_min(1e-12);
    (num / den).clamp_min(0.0).view([batch2, 1, height, p])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::attention::{AttentionConfig, MutualAttention};
    use crate::model::config::{Matching, Scope};
    use tch::{nn, Device};

    /// A textured feature map pair with disparity `d`: left x matches right x − d.
    fn shifted_pair(d: i64) -> Tensor {
        tch::manual_seed(2);
        let wide = Tensor::randn([1, 16, 3, 40 + d], (Kind::Float, Device::Cpu));
        let left = wide.narrow(3, 0, 40);
        let right = wide.narrow(3, d, 40);
        Tensor::cat(&[left, right], 0)
    }

    /// A band-limited MEA block's settings (0.3 of the width), starting as the identity.
    fn mea(matching: Matching, occlusion_bin: bool) -> AttentionConfig {
        AttentionConfig {
            matching,
            scope: Scope::Mea,
            reduction: 1,
            sinkhorn_iters: 10,
            sinkhorn_eps: 0.1,
            disparity_band: 0.3,
            side_cells: 0,
            occlusion_bin,
            zero_start: true,
            disparity: false,
        }
    }

    #[test]
    fn read_out_recovers_a_constant_shift() {
        for (matching, occlusion_bin) in [(Matching::Ot, false), (Matching::Ot, true), (Matching::Eg, false)] {
            let vs = nn::VarStore::new(Device::Cpu);
            let cfg = mea(matching, occlusion_bin);
            let block = MutualAttention::new(vs.root() / "a", 16, cfg);
            let pair = shifted_pair(5);
            let (_, plan) = block.forward_pair_with_matching(&pair);
            let d = plan_disparity(&plan, 2, 3);
            assert_eq!(d.size(), vec![2, 1, 3, 40]);
            // The 5 columns at each end without a partner: with uniform masses and no bin, OT
            // makes them push mass onto their neighbours' matches, so only pixels away from both
            // ends read the shift; with the occlusion bin, every pixel that has a match does.
            let (left, right) = if occlusion_bin {
                (d.get(0).narrow(2, 5, 35), d.get(1).narrow(2, 0, 35))
            } else {
                (d.get(0).narrow(2, 10, 25), d.get(1).narrow(2, 5, 25))
            };
            for (view, t) in [("left", left), ("right", right)] {
                let within = (t - 5.0).abs().lt(0.5).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
                assert!(
                    within > 0.95,
                    "{matching:?} (bin {occlusion_bin}) {view}: only {within} of the pixels read 5 ± 0.5 px"
                );
            }
        }
    }

    #[test]
    fn attention_disparity_adds_the_read_out_to_both_branches_with_its_gradient() {
        // `model.attention_disparity`: with the Y path's projection zeroed and the disparity's
        // set to 1 on every channel, a block adds exactly each view's read-out (×10 / width).
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = AttentionConfig { zero_start: false, disparity: true, ..mea(Matching::Ot, true) };
        let block = MutualAttention::new(vs.root() / "a", 16, cfg);
        tch::no_grad(|| {
            for (name, mut t) in vs.variables() {
                match name.as_str() {
                    "a.out.weight" | "a.out.bias" | "a.disparity_out.bias" => _ = t.zero_(),
                    "a.disparity_out.weight" => _ = t.fill_(1.0),
                    _ => {}
                }
            }
        });
        let pair = shifted_pair(5);
        let (y, plan) = block.forward_pair_with_matching(&pair);
        let added = &y - &pair;
        let by_hand = plan_disparity(&plan, 2, 3) * (10.0 / 40.0);
        assert!((&added - by_hand.expand_as(&added)).abs().max().double_value(&[]) < 1e-5);
        // Away from the ends both views read the 5 px shift: 1.25 on every channel.
        let (left, right) = (added.get(0).narrow(2, 5, 35), added.get(1).narrow(2, 0, 35));
        for (view, t) in [("left", left), ("right", right)] {
            let within = (t - 1.25).abs().lt(0.1).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
            assert!(within > 0.95, "{view}: only {within} of the pixels read 5 px");
        }
        // With the Y path's projection at zero, the matching's projections learn through the
        // read-out alone.
        let x = pair.set_requires_grad(true);
        block.forward_pair(&x).sum(Kind::Float).backward();
        let grad = vs.variables()["a.query.weight"].grad();
        assert!(
            grad.defined() && grad.abs().sum(Kind::Float).double_value(&[]) > 0.0,
            "no gradient through the read-out"
        );
    }
}
