//! Solid (3-D) procedural textures, evaluated at the 3-D hit point so both stereo views see the same
//! colour for the same surface point. Detail finer than the pixel footprint is filtered out (octaves
//! faded, square waves box-filtered analytically), which keeps the views consistent and alias-free.

/// Linear RGB in [0, 1].
pub type Rgb = [f64; 3];

/// Avalanche mix of a 32-bit key to [0, 1).
#[inline(always)]
fn mix_to_unit(mut h: u32) -> f64 {
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297A_2D39);
    h ^= h >> 15;
    (h >> 8) as f64 / (1u32 << 24) as f64
}

/// Integer lattice hash in [0, 1) of the coordinates and a salt.
#[inline(always)]
fn lattice_hash(x: i64, y: i64, z: i64, salt: u32) -> f64 {
    mix_to_unit(
        (x as u32).wrapping_mul(0x8DA6_B343)
            ^ (y as u32).wrapping_mul(0xD816_3841)
            ^ (z as u32).wrapping_mul(0xCB1A_B31F)
            ^ salt.wrapping_mul(0x1656_67B1),
    )
}

#[inline(always)]
fn smooth(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

#[inline(always)]
fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

/// `x.floor()` without a libm call (the baseline x86-64 target has no rounding instruction).
#[inline(always)]
fn fast_floor(x: f64) -> f64 {
    let i = x as i64 as f64;
    if i > x {
        i - 1.0
    } else {
        i
    }
}

/// Trilinear value noise with smoothstep weights, in [0, 1], one lattice cell per unit.
pub fn value_noise(p: [f64; 3], salt: u32) -> f64 {
    let f = [fast_floor(p[0]), fast_floor(p[1]), fast_floor(p[2])];
    let (tx, ty, tz) = (smooth(p[0] - f[0]), smooth(p[1] - f[1]), smooth(p[2] - f[2]));
    // Per-axis hash terms of the two lattice planes, combined by xor as in `lattice_hash`.
    let hx = |i: i64| ((f[0] as i64 + i) as u32).wrapping_mul(0x8DA6_B343) ^ salt.wrapping_mul(0x1656_67B1);
    let hy = |i: i64| ((f[1] as i64 + i) as u32).wrapping_mul(0xD816_3841);
    let hz = |i: i64| ((f[2] as i64 + i) as u32).wrapping_mul(0xCB1A_B31F);
    let (x0, x1, y0, y1, z0, z1) = (hx(0), hx(1), hy(0), hy(1), hz(0), hz(1));
    let h = |x: u32, y: u32, z: u32| mix_to_unit(x ^ y ^ z);
    let c00 = lerp(h(x0, y0, z0), h(x1, y0, z0), tx);
    let c10 = lerp(h(x0, y1, z0), h(x1, y1, z0), tx);
    let c01 = lerp(h(x0, y0, z1), h(x1, y0, z1), tx);
    let c11 = lerp(h(x0, y1, z1), h(x1, y1, z1), tx);
    lerp(lerp(c00, c10, ty), lerp(c01, c11, ty), tz)
}

/// Weight of a feature of spatial frequency `freq` (cycles/m) seen with pixel footprint `footprint`
/// (m): 1 well below the Nyquist limit, fading to 0 at it.
fn band_weight(freq: f64, footprint: f64) -> f64 {
    ((0.8 - freq * footprint) / 0.4).clamp(0.0, 1.0)
}

/// Fractal sum of value noise from `base_freq` up, each octave twice the frequency and
/// `gain` times the amplitude; octaves above the footprint's Nyquist limit become their mean.
pub fn fbm(p: [f64; 3], base_freq: f64, octaves: usize, gain: f64, footprint: f64, salt: u32) -> f64 {
    let (mut sum, mut norm, mut amp, mut freq) = (0.0, 0.0, 1.0, base_freq);
    for k in 0..octaves {
        let w = band_weight(freq, footprint);
        let v = if w > 0.0 {
            let q = [p[0] * freq, p[1] * freq, p[2] * freq];
            w * value_noise(q, salt.wrapping_add(k as u32 * 101)) + (1.0 - w) * 0.5
        } else {
            0.5
        };
        sum += amp * v;
        norm += amp;
        amp *= gain;
        freq *= 2.0;
    }
    sum / norm
}

/// Box-filtered square wave: the mean over `[x - width/2, x + width/2]` of a wave that is 1 on the
/// first `duty` fraction of each unit period and 0 elsewhere (exact, via its integral).
pub fn filtered_square(x: f64, duty: f64, width: f64) -> f64 {
    let integral = |s: f64| s.floor() * duty + (s - s.floor()).min(duty);
    if width < 1e-6 {
        return if x - x.floor() < duty { 1.0 } else { 0.0 };
    }
    (integral(x + 0.5 * width) - integral(x - 0.5 * width)) / width
}

/// How a material mixes its two colours over space.
#[derive(Clone, Debug)]
pub enum Pattern {
    /// Thresholded fractal noise (blotches at several scales).
    Blotches,
    /// Parallel stripes across axis `axis`, `period` metres, wobbled by noise.
    Stripes { axis: usize, period: f64, duty: f64 },
    /// Brick courses of `height` m, bricks `length` m long along x+z, `mortar` m joints.
    Bricks { length: f64, height: f64, mortar: f64 },
    /// 3-D checkerboard of `size` m cells.
    Checker { size: f64 },
}

/// A solid texture: pattern between colours `a` and `b`, modulated by multi-scale noise detail.
#[derive(Clone, Debug)]
pub struct Material {
    pub a: Rgb,
    pub b: Rgb,
    pub pattern: Pattern,
    /// Base frequency (cycles/m) of the noise detail and blotches.
    pub noise_freq: f64,
    /// Relative amplitude of the multiplicative noise detail (0 = flat).
    pub detail: f64,
    pub salt: u32,
}

impl Material {
    /// Colour at world/object point `p` for a pixel footprint of `footprint` metres.
    pub fn colour(&self, p: [f64; 3], footprint: f64) -> Rgb {
        let fp = footprint.max(1e-4);
        let t = match self.pattern {
            Pattern::Blotches => {
                let n = fbm(p, self.noise_freq, 4, 0.55, fp, self.salt ^ 0xB10C);
                ((n - 0.5) * 3.0 + 0.5).clamp(0.0, 1.0)
            }
            Pattern::Stripes { axis, period, duty } => {
                let wobble = fbm(p, self.noise_freq * 0.5, 2, 0.5, fp, self.salt ^ 0x5791) - 0.5;
                filtered_square(p[axis] / period + 0.6 * wobble, duty, fp / period)
            }
            Pattern::Bricks { length, height, mortar } => {
                let course = p[1] / height;
                let row = course.floor();
                let along = (p[0] + p[2]) / length + 0.5 * (row.rem_euclid(2.0));
                let in_y = filtered_square(course, 1.0 - mortar / height, fp / height);
                let in_x = filtered_square(along, 1.0 - mortar / length, fp / length);
                // Each brick gets its own shade, faded to the mean once bricks shrink below pixels.
                let shade = lattice_hash(along.floor() as i64, row as i64, 0, self.salt);
                let w = band_weight(1.0 / length, fp);
                let brick = 0.25 + 0.75 * (w * shade + (1.0 - w) * 0.5);
                1.0 - in_y * in_x * brick
            }
            Pattern::Checker { size } => {
                let s = [0, 1, 2].map(|k| filtered_square(p[k] / (2.0 * size), 0.5, fp / (2.0 * size)));
                0.5 - 0.5 * (1.0 - 2.0 * s[0]) * (1.0 - 2.0 * s[1]) * (1.0 - 2.0 * s[2])
            }
        };
        let detail = fbm(p, self.noise_freq * 2.0, 5, 0.6, fp, self.salt ^ 0xDE7A);
        let m = 1.0 + self.detail * 2.0 * (detail - 0.5);
        [0, 1, 2].map(|c| ((self.a[c] + (self.b[c] - self.a[c]) * t) * m).clamp(0.0, 1.0))
    }
}

/// HSV (all in [0, 1]) to RGB, for drawing colourful random palettes.
pub fn hsv(h: f64, s: f64, v: f64) -> Rgb {
    let h6 = (h.rem_euclid(1.0)) * 6.0;
    let i = h6.floor() as i64;
    let f = h6 - i as f64;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    match i {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_noise_is_continuous_and_spans_its_range() {
        let (mut lo, mut hi) = (1.0f64, 0.0f64);
        for i in 0..2000 {
            let p = [i as f64 * 0.173, i as f64 * 0.071, 3.3];
            let v = value_noise(p, 9);
            assert!((0.0..=1.0).contains(&v));
            let v2 = value_noise([p[0] + 1e-4, p[1], p[2]], 9);
            assert!((v - v2).abs() < 1e-2, "jump at {p:?}");
            lo = lo.min(v);
            hi = hi.max(v);
        }
        assert!(lo < 0.2 && hi > 0.8, "range [{lo}, {hi}]");
    }

    #[test]
    fn filtered_square_matches_duty_and_point_samples() {
        // Wide filters average to the duty cycle; narrow ones reproduce the wave.
        assert!((filtered_square(0.37, 0.3, 10.0) - 0.3).abs() < 1e-9);
        assert!((filtered_square(0.1, 0.3, 1e-3) - 1.0).abs() < 1e-9);
        assert!(filtered_square(0.6, 0.3, 1e-3).abs() < 1e-9);
        // Straddling the edge at 0.3 with width 0.2 covers half of the "on" part.
        assert!((filtered_square(0.3, 0.3, 0.2) - 0.5).abs() < 1e-9);
    }

    #[test]
    fn large_footprint_flattens_texture() {
        let m = Material {
            a: [0.1, 0.2, 0.3],
            b: [0.9, 0.8, 0.2],
            pattern: Pattern::Checker { size: 0.2 },
            noise_freq: 1.0,
            detail: 0.4,
            salt: 1,
        };
        let spread = |fp: f64| {
            let vals: Vec<f64> = (0..200).map(|i| m.colour([i as f64 * 0.037, 0.5, 2.1], fp)[0]).collect();
            vals.iter().cloned().fold(f64::MIN, f64::max) - vals.iter().cloned().fold(f64::MAX, f64::min)
        };
        assert!(spread(0.01) > 0.4, "sharp texture should have contrast");
        assert!(spread(100.0) < 0.02, "sub-pixel texture should be averaged away");
    }
}
