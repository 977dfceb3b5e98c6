//! Per-pixel ray casting of a [`Scene`] from one camera of the rectified rig: the nearest hit gives
//! the z-depth (so occlusions are exact) and the colour (solid texture at the 3-D point, Lambert +
//! ambient under a fixed sun, light haze). Pure Vec<f64>/Vec<f32> math; tensors are made by the caller.
use super::scene::{Backdrop, Ground, Scene, Shape, CAMERA_HEIGHT};
use super::texture::{fbm, filtered_square, Rgb};
use super::Intrinsics;

/// One rendered view: `rgb` is channel-major `[3, H, W]` in [0, 1], `depth` is `[H, W]` z in metres.
pub struct View {
    pub rgb: Vec<f32>,
    pub depth: Vec<f32>,
}

/// What a camera ray hit first.
#[derive(Clone, Copy)]
enum Surface {
    Object(usize),
    Ground,
    Backdrop,
}

const AMBIENT: f64 = 0.45;
const DIFFUSE: f64 = 0.65;
const HAZE: Rgb = [0.72, 0.76, 0.82];
const HAZE_DISTANCE: f64 = 700.0;

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Ray `o + t d` against a shape; returns the nearest `t` in (0, t_max), the outward unit normal,
/// and the hit point in the shape's own frame (where its texture lives).
fn intersect(shape: &Shape, o: [f64; 3], d: [f64; 3], t_max: f64) -> Option<(f64, [f64; 3], [f64; 3])> {
    match *shape {
        Shape::Cuboid { centre, half, cos_yaw, sin_yaw } => {
            let rel = [o[0] - centre[0], o[1] - centre[1], o[2] - centre[2]];
            let q = [cos_yaw * rel[0] - sin_yaw * rel[2], rel[1], sin_yaw * rel[0] + cos_yaw * rel[2]];
            let dl = [cos_yaw * d[0] - sin_yaw * d[2], d[1], sin_yaw * d[0] + cos_yaw * d[2]];
            let (mut t_near, mut t_far, mut axis) = (f64::NEG_INFINITY, f64::INFINITY, 0);
            for k in 0..3 {
                if dl[k].abs() < 1e-12 {
                    if q[k].abs() > half[k] {
                        return None;
                    }
                    continue;
                }
                let inv = 1.0 / dl[k];
                let (a, b) = ((-half[k] - q[k]) * inv, (half[k] - q[k]) * inv);
                let (lo, hi) = if a < b { (a, b) } else { (b, a) };
                if lo > t_near {
                    t_near = lo;
                    axis = k;
                }
                t_far = t_far.min(hi);
            }
            if t_near > t_far || t_near <= 1e-9 || t_near >= t_max {
                return None;
            }
            let mut nl = [0.0; 3];
            nl[axis] = -dl[axis].signum();
            let normal = [cos_yaw * nl[0] + sin_yaw * nl[2], nl[1], -sin_yaw * nl[0] + cos_yaw * nl[2]];
            let local = [q[0] + t_near * dl[0], q[1] + t_near * dl[1], q[2] + t_near * dl[2]];
            Some((t_near, normal, local))
        }
        Shape::Pole { x, z, radius, top_y } => {
            let (px, pz) = (o[0] - x, o[2] - z);
            let a = d[0] * d[0] + d[2] * d[2];
            let b = px * d[0] + pz * d[2];
            let c = px * px + pz * pz - radius * radius;
            let disc = b * b - a * c;
            if a < 1e-12 || disc < 0.0 {
                return None;
            }
            let t = (-b - disc.sqrt()) / a;
            let y = o[1] + t * d[1];
            if t <= 1e-9 || t >= t_max || y < top_y || y > CAMERA_HEIGHT {
                return None;
            }
            let (hx, hz) = (px + t * d[0], pz + t * d[2]);
            // Wrap the texture around the pole: arc length, height, radial offset.
            let local = [radius * hz.atan2(hx), y, radius * 3.0];
            Some((t, [hx / radius, 0.0, hz / radius], local))
        }
    }
}

fn ground_colour(g: &Ground, p: [f64; 3], fp: f64) -> Rgb {
    let (x, z) = (p[0], p[2]);
    let lane_width = 2.0 * g.road_half_width / g.lanes as f64;
    let kerb = ((x.abs() - g.road_half_width) / fp + 0.5).clamp(0.0, 1.0);
    if kerb == 1.0 {
        return g.verge.colour(p, fp);
    }
    let road = g.asphalt.colour(p, fp);
    // Lane lines 0.15 m wide at every lane boundary: solid at the kerbs, dashed between lanes.
    let duty = 0.15 / lane_width;
    let along = (x + g.road_half_width) / lane_width;
    let line = filtered_square(along + 0.5 * duty, duty, fp / lane_width);
    let k = (along + 0.5).floor() as i64;
    let dash = if k <= 0 || k >= g.lanes as i64 { 1.0 } else { filtered_square(z / 9.0, 0.4, fp / 9.0) };
    let m = line * dash;
    let road = [0, 1, 2].map(|c| road[c] + (g.marking[c] - road[c]) * m);
    if kerb == 0.0 {
        return road;
    }
    let verge = g.verge.colour(p, fp);
    [0, 1, 2].map(|c| road[c] + (verge[c] - road[c]) * kerb)
}

/// Backdrop colour and whether it is sky (sky is self-lit, not shaded).
fn backdrop_colour(b: &Backdrop, p: [f64; 3], fp: f64) -> (Rgb, f64) {
    let skyline = b.skyline_y + b.skyline_amplitude * 2.0 * (fbm([p[0], 0.0, 0.0], 0.01, 4, 0.5, fp, b.salt) - 0.5);
    let sky_weight = ((skyline - p[1]) / fp + 0.5).clamp(0.0, 1.0);
    let colour = if sky_weight == 0.0 {
        b.scenery.colour(p, fp)
    } else if sky_weight == 1.0 {
        b.sky.colour(p, fp)
    } else {
        let (scenery, sky) = (b.scenery.colour(p, fp), b.sky.colour(p, fp));
        [0, 1, 2].map(|c| scenery[c] + (sky[c] - scenery[c]) * sky_weight)
    };
    (colour, sky_weight)
}

/// For every object, the ground rectangle [x0, x1, z0, z1] its shadow can fall on (the bounding
/// corners pushed down to the ground along the sun direction).
fn shadow_bounds(scene: &Scene) -> Vec<[f64; 4]> {
    let s = scene.sun;
    scene
        .objects
        .iter()
        .map(|obj| {
            let mut r = [f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY];
            for c in obj.shape.bounding_corners() {
                let mu = (c[1] - CAMERA_HEIGHT) / s[1];
                let (x, z) = (c[0] - mu * s[0], c[2] - mu * s[2]);
                r = [r[0].min(x), r[1].max(x), r[2].min(z), r[3].max(z)];
            }
            r
        })
        .collect()
}

/// Whether ground point `p` has an object between it and the sun (hard shadows, same in both views).
fn in_shadow(scene: &Scene, bounds: &[[f64; 4]], p: [f64; 3]) -> bool {
    scene.objects.iter().zip(bounds).any(|(obj, r)| {
        p[0] >= r[0]
            && p[0] <= r[1]
            && p[2] >= r[2]
            && p[2] <= r[3]
            && intersect(&obj.shape, p, scene.sun, f64::INFINITY).is_some()
    })
}

/// Renders the scene from a camera at `(cam_x, 0, 0)` looking along +z with intrinsics `k`.
pub fn render_view(scene: &Scene, k: &Intrinsics, cam_x: f64, width: usize, height: usize) -> View {
    let plane = width * height;
    let mut rgb = vec![0f32; 3 * plane];
    let mut depth = vec![0f32; plane];
    // Screen-space bounds of every object in this view (objects are all in front of the camera).
    let bounds: Vec<[f64; 4]> = scene
        .objects
        .iter()
        .map(|obj| {
            let mut b = [f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY];
            for c in obj.shape.bounding_corners() {
                let u = k.fx * (c[0] - cam_x) / c[2] + k.cx;
                let v = k.fy * c[1] / c[2] + k.cy;
                b = [b[0].min(u), b[1].max(u), b[2].min(v), b[3].max(v)];
            }
            [b[0] - 1.0, b[1] + 1.0, b[2] - 1.0, b[3] + 1.0]
        })
        .collect();
    let shadows = shadow_bounds(scene);
    let origin = [cam_x, 0.0, 0.0];
    let mut row_objects = Vec::with_capacity(scene.objects.len());
    for v in 0..height {
        let vf = v as f64;
        row_objects.clear();
        row_objects.extend((0..bounds.len()).filter(|&i| bounds[i][2] <= vf && vf <= bounds[i][3]));
        let dy = (vf - k.cy) / k.fy;
        for u in 0..width {
            let uf = u as f64;
            let d = [(uf - k.cx) / k.fx, dy, 1.0];
            // Direction has unit z, so the ray parameter t is the z-depth.
            let mut t_best = scene.backdrop.z;
            let mut hit = Surface::Backdrop;
            let mut normal = [0.0, 0.0, -1.0];
            let mut local = [0.0; 3];
            if dy > 0.0 && CAMERA_HEIGHT / dy < t_best {
                t_best = CAMERA_HEIGHT / dy;
                hit = Surface::Ground;
                normal = [0.0, -1.0, 0.0];
            }
            for &i in &row_objects {
                let b = &bounds[i];
                if uf < b[0] || uf > b[1] {
                    continue;
                }
                if let Some((t, n, l)) = intersect(&scene.objects[i].shape, origin, d, t_best) {
                    t_best = t;
                    hit = Surface::Object(i);
                    normal = n;
                    local = l;
                }
            }
            let p = [origin[0] + t_best * d[0], t_best * d[1], t_best];
            let ray_len = dot(d, d).sqrt();
            // Pixel footprint on the surface; the sqrt splits the difference between the narrow and
            // the long (foreshortened) axis so slanted ground keeps some detail without aliasing.
            let cos = (dot(normal, d) / ray_len).abs().max(0.02);
            let footprint = t_best * ray_len / (k.fx * cos.sqrt());
            let (colour, self_lit) = match hit {
                Surface::Object(i) => (scene.objects[i].material.colour(local, footprint), 0.0),
                Surface::Ground => (ground_colour(&scene.ground, p, footprint), 0.0),
                Surface::Backdrop => backdrop_colour(&scene.backdrop, p, footprint),
            };
            let sunlit = match hit {
                Surface::Ground => !in_shadow(scene, &shadows, p),
                _ => true,
            };
            let lit = AMBIENT + if sunlit { DIFFUSE * dot(normal, scene.sun).max(0.0) } else { 0.0 };
            let shade = lit + (1.0 - lit) * self_lit;
            let haze = 1.0 - (-t_best / HAZE_DISTANCE).exp();
            let pix = v * width + u;
            for c in 0..3 {
                let lin = colour[c] * shade;
                rgb[c * plane + pix] = (lin + (HAZE[c] - lin) * haze).clamp(0.0, 1.0) as f32;
            }
            depth[pix] = t_best as f32;
        }
    }
    View { rgb, depth }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_and_pole_hits_are_nearest_faces_with_outward_normals() {
        let cube = Shape::Cuboid { centre: [0.0, 0.0, 10.0], half: [1.0, 1.0, 2.0], cos_yaw: 1.0, sin_yaw: 0.0 };
        let (t, n, local) = intersect(&cube, [0.0; 3], [0.0, 0.0, 1.0], 1e9).expect("hits the front face");
        assert!((t - 8.0).abs() < 1e-9 && n == [0.0, 0.0, -1.0] && (local[2] + 2.0).abs() < 1e-9);
        assert!(intersect(&cube, [0.0; 3], [0.0, 0.0, 1.0], 7.0).is_none(), "t_max respected");
        assert!(intersect(&cube, [0.0; 3], [0.5, 0.0, 1.0], 1e9).is_none(), "misses to the side");
        // Turned 90 degrees the box shows its 1 m half-width face towards the camera.
        let turned = Shape::Cuboid { centre: [0.0, 0.0, 10.0], half: [1.0, 1.0, 2.0], cos_yaw: 0.0, sin_yaw: 1.0 };
        let (t, n, _) = intersect(&turned, [0.0; 3], [0.0, 0.0, 1.0], 1e9).unwrap();
        assert!((t - 9.0).abs() < 1e-9 && n[2] < -0.999, "t {t} n {n:?}");
        let pole = Shape::Pole { x: 1.0, z: 5.0, radius: 0.5, top_y: -3.0 };
        let (t, n, _) = intersect(&pole, [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], 1e9).unwrap();
        assert!((t - 4.5).abs() < 1e-9 && (n[2] + 1.0).abs() < 1e-9);
        assert!(intersect(&pole, [1.0, 0.0, 0.0], [0.0, -1.0, 1.0], 1e9).is_none(), "passes above its top");
    }

    #[test]
    fn objects_cast_shadows_on_the_ground_along_the_sun() {
        let mut scene = super::super::scene::random_scene(&mut crate::rng::Rng::new(1));
        let half = [1.0, 1.0, 1.0];
        scene.objects.truncate(1);
        scene.objects[0].shape =
            Shape::Cuboid { centre: [0.0, CAMERA_HEIGHT - 1.0, 20.0], half, cos_yaw: 1.0, sin_yaw: 0.0 };
        // Sun 45 degrees up, towards +x: the 2 m box's shadow reaches 2 m to its -x side.
        let r = std::f64::consts::FRAC_1_SQRT_2;
        scene.sun = [r, -r, 0.0];
        let bounds = shadow_bounds(&scene);
        let ground = |x: f64, z: f64| [x, CAMERA_HEIGHT, z];
        assert!(in_shadow(&scene, &bounds, ground(-1.5, 20.0)));
        assert!(in_shadow(&scene, &bounds, ground(-2.9, 20.5)));
        assert!(!in_shadow(&scene, &bounds, ground(-3.1, 20.0)), "beyond the shadow's tip");
        assert!(!in_shadow(&scene, &bounds, ground(1.5, 20.0)), "on the sunny side");
        assert!(!in_shadow(&scene, &bounds, ground(-1.5, 22.0)), "behind the box");
    }
}
