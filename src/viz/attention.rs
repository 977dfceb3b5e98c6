//! What the mutual attention sees: for one left pixel, the weights its attention blocks give to
//! the pixels of the same row of the right image (MEA weights or the OT transport plan), at every
//! attention level, drawn over the right image next to the depth map.
use super::draw::{Canvas, TextSize};
use crate::config::Scope;
use crate::image_io::{magma, to_vec_f32};
use crate::model::hnet::AttentionRecord;
use serde::Serialize;
use tch::{Kind, Tensor};

/// One level's weights over the right image's matching row for a left pixel.
#[derive(Clone, Debug, Serialize)]
pub struct AttentionRow {
    pub place: String,
    /// The pixel's row and column at this level's resolution.
    pub row: i64,
    pub col: i64,
    /// Weights over the level's `width` right positions of that row, summing to 1.
    pub weights: Vec<f32>,
    /// Where the largest weight falls, in pixels of the picture's width.
    pub peak_x: f64,
}

/// Weights for the left pixel (x, y) of an image `image_w × image_h` at every recorded block.
pub fn attention_rows(records: &[AttentionRecord], x: f64, y: f64, image_w: i64, image_h: i64) -> Vec<AttentionRow> {
    records
        .iter()
        .map(|r| {
            let row = ((y / image_h as f64) * r.height as f64).floor().clamp(0.0, (r.height - 1) as f64) as i64;
            let col = ((x / image_w as f64) * r.width as f64).floor().clamp(0.0, (r.width - 1) as f64) as i64;
            let line = match r.scope {
                // [h, w, w]: group = row, entry [col, k].
                Scope::Mea => r.matching.get(row).get(col),
                // [1, hw, hw]: the left position's weights over the right image, restricted to its row.
                Scope::Mnl => r.matching.get(0).get(row * r.width + col).narrow(0, row * r.width, r.width),
            };
            let line = line.to_kind(Kind::Float).clamp_min(0.0);
            let total = line.sum(Kind::Float).double_value(&[]).max(1e-30);
            let weights = to_vec_f32(&(line / total)).unwrap_or_default();
            let k = weights.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map_or(0, |(k, _)| k);
            let peak_x = (k as f64 + 0.5) * image_w as f64 / r.width as f64;
            AttentionRow { place: r.place.clone(), row, col, weights, peak_x }
        })
        .collect()
}

/// The picture: the left image with the pixel marked, the depth map, then per level the right
/// image with the row's weights as a colour band (magma, strong = bright) and the peak marked.
pub fn attention_picture(
    left: &Tensor,
    right: &Tensor,
    depth_colour: &Tensor,
    rows: &[AttentionRow],
    x: f64,
    y: f64,
) -> Tensor {
    let (_, h, w) = left.size3().expect("[3, H, W]");
    let label_h = 12;
    let panels = 2 + rows.len() as i64;
    let mut c = Canvas::new(w as usize, (panels * (h + label_h)) as usize, [0.08, 0.08, 0.1]);
    let white = [1.0, 1.0, 1.0];
    let green = [0.2, 1.0, 0.3];
    let mut top = 0;
    let mut panel = |c: &mut Canvas, img: &Tensor, label: &str| {
        c.text(2, top + 1, label, TextSize::Label, white);
        c.blit(img, 0, top + label_h);
        let y0 = top + label_h;
        top += h + label_h;
        y0
    };
    let y0 = panel(&mut c, left, &format!("left pixel ({x:.0}, {y:.0})"));
    let (px, py) = (x.round() as i64, y0 + y.round() as i64);
    c.line((px - 6) as f64, py as f64, (px + 6) as f64, py as f64, green, 2);
    c.line(px as f64, (py - 6) as f64, px as f64, (py + 6) as f64, green, 2);
    panel(&mut c, depth_colour, "depth");
    let dimmed = right * 0.55;
    for r in rows {
        let label = format!("{}: peak at x = {:.0}", r.place, r.peak_x);
        let y0 = panel(&mut c, &dimmed, &label);
        let max = r.weights.iter().cloned().fold(0.0f32, f32::max).max(1e-30);
        let band = (h / 16).max(3);
        let yc = y0 + y.round() as i64;
        for xx in 0..w {
            let k = ((xx as f64 + 0.5) / w as f64 * r.weights.len() as f64) as usize;
            let col = magma(r.weights[k.min(r.weights.len() - 1)] / max);
            let col = [col[0] as f32 / 255.0, col[1] as f32 / 255.0, col[2] as f32 / 255.0];
            c.rect(xx, yc - band, xx, yc + band, col);
        }
        let pk = r.peak_x.round() as i64;
        c.line(pk as f64, (yc - 3 * band) as f64, pk as f64, (yc + 3 * band) as f64, green, 2);
    }
    c.to_tensor()
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn rows_pick_the_pixel_and_normalise() {
        // MEA record of a 2×4 level: row 1, column 2 of the left puts its weight on right column 0.
        let m = Tensor::ones([2, 4, 4], (Kind::Float, Device::Cpu)) * 0.01;
        let _ = m.get(1).get(2).get(0).fill_(5.0);
        let rec = AttentionRecord { place: "test".into(), scope: Scope::Mea, height: 2, width: 4, matching: m };
        let rows = attention_rows(&[rec], 45.0, 15.0, 80, 20);
        assert_eq!((rows[0].row, rows[0].col), (1, 2));
        assert!((rows[0].weights.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        assert_eq!(rows[0].peak_x, 10.0);
        let left = Tensor::zeros([3, 20, 80], (Kind::Float, Device::Cpu));
        let pic = attention_picture(&left, &left, &left, &rows, 45.0, 15.0);
        assert_eq!(pic.size(), vec![3, 3 * 32, 80]);
    }
}
