//! Minimal raster drawing on `[3, H, W]` float images: filled rectangles, lines, and text in
//! embedded-graphics' bitmap fonts (compiled into the binary, so pictures need no system fonts).
use embedded_graphics::mono_font::{ascii, MonoFont, MonoTextStyle};
use embedded_graphics::pixelcolor::Rgb888;
use embedded_graphics::prelude::{DrawTarget, OriginDimensions, Point, RgbColor, Size};
use embedded_graphics::text::{Baseline, Text};
use embedded_graphics::{Drawable, Pixel};
use tch::Tensor;

/// The two text sizes pictures use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TextSize {
    /// Axis labels and panel captions (6×10 pixels per character).
    Label,
    /// Plot titles (10×20).
    Title,
}

impl TextSize {
    fn font(self) -> &'static MonoFont<'static> {
        match self {
            TextSize::Label => &ascii::FONT_6X10,
            TextSize::Title => &ascii::FONT_10X20,
        }
    }
}

/// An RGB canvas in row-major `Vec<f32>` (values in [0, 1]).
pub struct Canvas {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Canvas {
    pub fn new(width: usize, height: usize, background: [f32; 3]) -> Self {
        let mut data = Vec::with_capacity(width * height * 3);
        for _ in 0..width * height {
            data.extend_from_slice(&background);
        }
        Canvas { width, height, data }
    }

    pub fn set(&mut self, x: i64, y: i64, c: [f32; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            self.data[i..i + 3].copy_from_slice(&c);
        }
    }

    pub fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: [f32; 3]) {
        for y in y0.min(y1)..=y0.max(y1) {
            for x in x0.min(x1)..=x0.max(x1) {
                self.set(x, y, c);
            }
        }
    }

    /// A line of the given thickness (Bresenham steps).
    pub fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: [f32; 3], thick: i64) {
        let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as i64).max(1);
        for i in 0..=n {
            let t = i as f64 / n as f64;
            let (x, y) = ((x0 + t * (x1 - x0)).round() as i64, (y0 + t * (y1 - y0)).round() as i64);
            self.rect(x - thick / 2, y - thick / 2, x + (thick - 1) / 2, y + (thick - 1) / 2, c);
        }
    }

    /// `s` with its top-left corner at (x, y); characters outside ASCII draw as `?`.
    pub fn text(&mut self, x: i64, y: i64, s: &str, size: TextSize, c: [f32; 3]) {
        let [r, g, b] = c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8);
        let style = MonoTextStyle::new(size.font(), Rgb888::new(r, g, b));
        let at = Point::new(x as i32, y as i32);
        // Drawing on a canvas cannot fail (pixels outside it are dropped).
        let _ = Text::with_baseline(s, at, style, Baseline::Top).draw(self);
    }

    /// Copies a `[3, h, w]` image into the canvas at (x, y).
    pub fn blit(&mut self, img: &Tensor, x: i64, y: i64) {
        let (_, h, w) = img.size3().expect("[3, H, W]");
        let v = crate::image_io::to_vec_f32(&img.permute([1, 2, 0])).expect("float image");
        for yy in 0..h {
            for xx in 0..w {
                let i = ((yy * w + xx) * 3) as usize;
                self.set(x + xx, y + yy, [v[i], v[i + 1], v[i + 2]]);
            }
        }
    }

    pub fn to_tensor(&self) -> Tensor {
        Tensor::from_slice(&self.data).view([self.height as i64, self.width as i64, 3]).permute([2, 0, 1]).contiguous()
    }
}

/// Width in pixels of `s` drawn at `size`.
pub fn text_width(s: &str, size: TextSize) -> i64 {
    let f = size.font();
    let n = s.chars().count() as i64;
    n * (f.character_size.width + f.character_spacing) as i64 - (n > 0) as i64 * f.character_spacing as i64
}

impl OriginDimensions for Canvas {
    fn size(&self) -> Size {
        Size::new(self.width as u32, self.height as u32)
    }
}

impl DrawTarget for Canvas {
    type Color = Rgb888;
    type Error = std::convert::Infallible;
    fn draw_iter<I: IntoIterator<Item = Pixel<Rgb888>>>(&mut self, pixels: I) -> Result<(), Self::Error> {
        for Pixel(p, c) in pixels {
            self.set(p.x as i64, p.y as i64, [c.r(), c.g(), c.b()].map(|v| v as f32 / 255.0));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_and_shapes_land_where_asked() {
        let mut c = Canvas::new(40, 24, [0.0; 3]);
        let at = |c: &Canvas, x: usize, y: usize| c.data[(y * c.width + x) * 3];
        let lit = |c: &Canvas, x0: usize, x1: usize| {
            (0..c.height).flat_map(|y| (x0..x1).map(move |x| (x, y))).filter(|&(x, y)| at(c, x, y) > 0.5).count()
        };
        c.text(2, 1, "l", TextSize::Label, [1.0; 3]);
        // 'l' is a vertical stroke: lit pixels inside its 6-pixel cell, none outside it.
        assert!(lit(&c, 2, 8) >= 6, "{} pixels of 'l'", lit(&c, 2, 8));
        assert_eq!(lit(&c, 8, 40), 0);
        assert_eq!(lit(&c, 0, 2), 0);
        // Lower and upper case differ (the old font had capitals only).
        let mut a = Canvas::new(12, 12, [0.0; 3]);
        let mut b = Canvas::new(12, 12, [0.0; 3]);
        a.text(0, 0, "a", TextSize::Label, [1.0; 3]);
        b.text(0, 0, "A", TextSize::Label, [1.0; 3]);
        assert_ne!(a.data, b.data);
        c.rect(30, 10, 32, 12, [0.5; 3]);
        assert_eq!(at(&c, 31, 11), 0.5);
        c.set(-1, 100, [1.0; 3]); // outside: ignored
        c.text(35, 20, "far off the edge", TextSize::Title, [1.0; 3]);
        assert_eq!(c.to_tensor().size(), vec![3, 24, 40]);
        assert_eq!(text_width("abc", TextSize::Label), 18);
        assert_eq!(text_width("abc", TextSize::Title), 30);
    }
}
