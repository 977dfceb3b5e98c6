//! Edge-aware smoothness of Eq. 8 on mean-normalised inverse depth:
//! |∂x d*| e^{−|∂x I|} + |∂y d*| e^{−|∂y I|}, with d* = d / mean(d) (Wang et al. 2018).
use tch::{Kind, Tensor};

/// Mean over pixels of Eq. 8 for `disp [B, 1, H, W]` and the image `[B, 3, H, W]` at the same size.
pub fn edge_aware_smoothness(disp: &Tensor, image: &Tensor) -> Tensor {
    let mean = disp.mean_dim(&[2i64, 3][..], true, Kind::Float);
    let d = disp / (mean + 1e-7);
    let (h, w) = (d.size()[2], d.size()[3]);
    let dx = |t: &Tensor| (t.narrow(3, 0, w - 1) - t.narrow(3, 1, w - 1)).abs();
    let dy = |t: &Tensor| (t.narrow(2, 0, h - 1) - t.narrow(2, 1, h - 1)).abs();
    let ix = dx(image).mean_dim(1i64, true, Kind::Float);
    let iy = dy(image).mean_dim(1i64, true, Kind::Float);
    (dx(&d) * ix.neg().exp()).mean(Kind::Float) + (dy(&d) * iy.neg().exp()).mean(Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn flat_disparity_is_free_and_edges_discount_steps() {
        let o = (Kind::Float, Device::Cpu);
        let img = Tensor::zeros([1, 3, 4, 4], o);
        assert_eq!(edge_aware_smoothness(&Tensor::full([1, 1, 4, 4], 0.3, o), &img).double_value(&[]), 0.0);
        // A vertical step in disparity between columns 1 and 2: mean d = 1.5, d* ∈ {2/3, 4/3}.
        let step =
            Tensor::from_slice(&[1.0f32, 1.0, 2.0, 2.0]).view([1, 1, 1, 4]).expand([1, 1, 4, 4], false).contiguous();
        let flat = edge_aware_smoothness(&step, &img).double_value(&[]);
        let expect = (2.0 / 3.0) * 4.0 / 12.0; // one non-zero column of |∂x| out of 3, 4 rows
        assert!((flat - expect).abs() < 1e-5, "{flat} vs {expect}");
        // The same step on an image edge at the same place costs e^{−1} as much.
        let edge =
            Tensor::from_slice(&[0.0f32, 0.0, 1.0, 1.0]).view([1, 1, 1, 4]).expand([1, 3, 4, 4], false).contiguous();
        let discounted = edge_aware_smoothness(&step, &edge).double_value(&[]);
        assert!((discounted - expect * (-1.0f64).exp()).abs() < 1e-5);
    }
}
