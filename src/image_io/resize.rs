//! Resizing maps and images between the network's input size and the data's.
use tch::{Kind, Tensor};

/// Bilinear resize (align_corners = false) of a `[H, W]`, `[C, H, W]` or `[B, C, H, W]` tensor to
/// `h × w`, as float; returned unchanged (but as float) when it already has that size. Shrinking
/// is antialiased (the filter widens with the factor, as PIL and torchvision's antialias do), so
/// fine texture is averaged instead of aliased.
pub fn resize_bilinear(t: &Tensor, h: i64, w: i64) -> Tensor {
    let dims = t.dim();
    let s = t.size();
    let t = t.to_kind(Kind::Float);
    if s[dims - 2] == h && s[dims - 1] == w {
        return t;
    }
    let t4 = match dims {
        2 => t.unsqueeze(0).unsqueeze(0),
        3 => t.unsqueeze(0),
        _ => t,
    };
    let shrinks = h < s[dims - 2] || w < s[dims - 1];
    let out = if shrinks {
        t4.internal_upsample_bilinear2d_aa([h, w], false, None, None)
    } else {
        t4.upsample_bilinear2d([h, w], false, None, None)
    };
    match dims {
        2 => out.squeeze_dim(0).squeeze_dim(0),
        3 => out.squeeze_dim(0),
        _ => out,
    }
}
