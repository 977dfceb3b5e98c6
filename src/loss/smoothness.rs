//! Edge-aware smoothness of Eq. 8 on mean-normalised inverse depth:
//! |∂x d*| e^{−|∂x I|} + |∂y d*| e^{−|∂y I|}, with d* = d / mean(d) (Wang et al. 2018), and its
//! second-order form (beyond the paper), which lets a slanted plane's disparity ramp for free.
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

/// Which derivative of the disparity the smoothness term penalises (`train.smoothness_order`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SmoothnessOrder {
    /// Eq. 8: the first derivative. Its L1 cost is the same for any monotone profile, and its
    /// edge weights make a jump at an image edge cheapest: across a textureless stretch the
    /// disparity stays flat and jumps at the edge beyond it.
    #[default]
    First,
    /// The second derivative, |∂²x d*| and |∂²y d*|, each weighted by e^{−|∂I|} of the larger of
    /// the two image steps it spans (Yang et al. 2018): a plane's linear ramp costs nothing, so
    /// textureless ground continues the slope of the ground around it.
    Second,
}

/// Mean over pixels of Eq. 8 (or its second-order form) for `disp [B, 1, H, W]` and the image
/// `[B, 3, H, W]` at the same size.
pub fn edge_aware_smoothness(disp: &Tensor, image: &Tensor, order: SmoothnessOrder) -> Tensor {
    let mean = disp.mean_dim(&[2i64, 3][..], true, Kind::Float);
    let d = disp / (mean + 1e-7);
    // Differences of neighbours along `dim`: t[i + 1] − t[i].
    let step = |t: &Tensor, dim: i64| {
        let n = t.size()[dim as usize];
        t.narrow(dim, 1, n - 1) - t.narrow(dim, 0, n - 1)
    };
    let along = |dim: i64| {
        let image_step = step(image, dim).abs().mean_dim(1i64, true, Kind::Float);
        let n = image_step.size()[dim as usize];
        match order {
            SmoothnessOrder::First => step(&d, dim).abs() * image_step.neg().exp(),
            SmoothnessOrder::Second => {
                let spanned = image_step.narrow(dim, 0, n - 1).maximum(&image_step.narrow(dim, 1, n - 1));
                step(&step(&d, dim), dim).abs() * spanned.neg().exp()
            }
        }
        .mean(Kind::Float)
    };
    along(3) + along(2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn flat_disparity_is_free_and_edges_discount_steps() {
        let o = (Kind::Float, Device::Cpu);
        let img = Tensor::zeros([1, 3, 4, 4], o);
        assert_eq!(
            edge_aware_smoothness(&Tensor::full([1, 1, 4, 4], 0.3, o), &img, SmoothnessOrder::First).double_value(&[]),
            0.0
        );
        // A vertical step in disparity between columns 1 and 2: mean d = 1.5, d* ∈ {2/3, 4/3}.
        let step =
            Tensor::from_slice(&[1.0f32, 1.0, 2.0, 2.0]).view([1, 1, 1, 4]).expand([1, 1, 4, 4], false).contiguous();
        let flat = edge_aware_smoothness(&step, &img, SmoothnessOrder::First).double_value(&[]);
        let expect = (2.0 / 3.0) * 4.0 / 12.0; // one non-zero column of |∂x| out of 3, 4 rows
        assert!((flat - expect).abs() < 1e-5, "{flat} vs {expect}");
        // The same step on an image edge at the same place costs e^{−1} as much.
        let edge =
            Tensor::from_slice(&[0.0f32, 0.0, 1.0, 1.0]).view([1, 1, 1, 4]).expand([1, 3, 4, 4], false).contiguous();
        let discounted = edge_aware_smoothness(&step, &edge, SmoothnessOrder::First).double_value(&[]);
        assert!((discounted - expect * (-1.0f64).exp()).abs() < 1e-5);
    }

    #[test]
    fn the_second_order_form_lets_a_ramp_go_free_and_charges_its_kinks() {
        let o = (Kind::Float, Device::Cpu);
        let img = Tensor::zeros([1, 3, 6, 6], o);
        let rows = |v: &[f32]| Tensor::from_slice(v).view([1, 1, 6, 1]).expand([1, 1, 6, 6], false).contiguous();
        // A ramp down the rows, as ground is: the first order charges every row, the second none.
        let ramp = rows(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert!(edge_aware_smoothness(&ramp, &img, SmoothnessOrder::Second).double_value(&[]).abs() < 1e-6);
        assert!(edge_aware_smoothness(&ramp, &img, SmoothnessOrder::First).double_value(&[]) > 0.1);
        // Flat, then a ramp: one kink, of 1 px or 0.5 in d* = d / 2 (the mean), among each column's 4
        // second differences.
        let kink = rows(&[1.0, 1.0, 1.0, 2.0, 3.0, 4.0]);
        let got = edge_aware_smoothness(&kink, &img, SmoothnessOrder::Second).double_value(&[]);
        let expect = (1.0 / 2.0) / 4.0;
        assert!((got - expect).abs() < 1e-5, "{got} vs {expect}");
        // An image edge across either step the kink spans discounts it by e^{−1}.
        let edge = rows(&[0.0, 0.0, 0.0, 1.0, 1.0, 1.0]).expand([1, 3, 6, 6], false).contiguous();
        let discounted = edge_aware_smoothness(&kink, &edge, SmoothnessOrder::Second).double_value(&[]);
        assert!((discounted - expect * (-1.0f64).exp()).abs() < 1e-5, "{discounted}");
    }
}
