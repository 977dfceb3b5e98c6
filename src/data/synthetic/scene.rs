//! Random KITTI-like street layouts: a ground plane 1.65 m below the camera with a road, car-like
//! boxes on it, walls and fences (slabs) beside it, poles, clutter, and a far backdrop with sky.
//! Coordinates are the left camera's: x right, y down, z forward (metres).
use super::texture::{hsv, Material, Pattern, Rgb};
use crate::rng::Rng;

/// Height of the camera above the ground plane (KITTI's rig), so the ground is the plane y = 1.65.
pub const CAMERA_HEIGHT: f64 = 1.65;
/// Nearest depth any object may reach, so every surface lies in the 3-300 m band.
pub const MIN_OBJECT_DEPTH: f64 = 3.0;

/// A solid that a ray can hit.
#[derive(Clone, Debug)]
pub enum Shape {
    /// Box with half extents `half` about `centre`, turned by a yaw angle about the vertical axis.
    Cuboid { centre: [f64; 3], half: [f64; 3], cos_yaw: f64, sin_yaw: f64 },
    /// Vertical cylinder standing on the ground, axis at (x, z), reaching up to `top_y`.
    Pole { x: f64, z: f64, radius: f64, top_y: f64 },
}

impl Shape {
    /// The eight corners of a box bounding the shape, for screen-space culling.
    pub fn bounding_corners(&self) -> [[f64; 3]; 8] {
        // Centre, vertical half extent, and the two horizontal half-axes of the bounding box.
        let (centre, half_height, ex, ez) = match *self {
            Shape::Cuboid { centre, half, cos_yaw, sin_yaw } => (
                centre,
                half[1],
                [cos_yaw * half[0], 0.0, -sin_yaw * half[0]],
                [sin_yaw * half[2], 0.0, cos_yaw * half[2]],
            ),
            Shape::Pole { x, z, radius, top_y } => (
                [x, 0.5 * (top_y + CAMERA_HEIGHT), z],
                0.5 * (CAMERA_HEIGHT - top_y),
                [radius, 0.0, 0.0],
                [0.0, 0.0, radius],
            ),
        };
        let mut out = [[0.0; 3]; 8];
        for (i, corner) in out.iter_mut().enumerate() {
            let sx = if i & 1 == 0 { -1.0 } else { 1.0 };
            let sy = if i & 2 == 0 { -1.0 } else { 1.0 };
            let sz = if i & 4 == 0 { -1.0 } else { 1.0 };
            *corner = [
                centre[0] + sx * ex[0] + sz * ez[0],
                centre[1] + sy * half_height,
                centre[2] + sx * ex[2] + sz * ez[2],
            ];
        }
        out
    }

    /// Smallest z of the shape (its nearest depth in the camera frame).
    pub fn min_depth(&self) -> f64 {
        self.bounding_corners().iter().map(|c| c[2]).fold(f64::INFINITY, f64::min)
    }
}

#[derive(Clone, Debug)]
pub struct Object {
    pub shape: Shape,
    pub material: Material,
}

/// The ground: a road of lanes between kerbs, pavement or grass beyond.
#[derive(Clone, Debug)]
pub struct Ground {
    pub road_half_width: f64,
    pub lanes: usize,
    pub asphalt: Material,
    pub verge: Material,
    pub marking: Rgb,
}

/// Far scenery on the plane z = `z`: hills/buildings below a noisy skyline, textured sky above.
#[derive(Clone, Debug)]
pub struct Backdrop {
    pub z: f64,
    pub scenery: Material,
    pub sky: Material,
    /// Mean skyline height in y (negative: above the camera) and its noisy amplitude.
    pub skyline_y: f64,
    pub skyline_amplitude: f64,
    pub salt: u32,
}

#[derive(Clone, Debug)]
pub struct Scene {
    pub objects: Vec<Object>,
    pub ground: Ground,
    pub backdrop: Backdrop,
    /// Unit vector towards the sun (y down, so its y is negative).
    pub sun: [f64; 3],
}

fn random_colour(rng: &mut Rng, sat: (f64, f64), val: (f64, f64)) -> Rgb {
    hsv(rng.uniform(), rng.range(sat.0, sat.1), rng.range(val.0, val.1))
}

/// A strongly textured, colourful material whose feature sizes suit an object of size `scale` m.
fn random_material(rng: &mut Rng, scale: f64) -> Material {
    let a = random_colour(rng, (0.3, 0.95), (0.15, 0.55));
    let b = random_colour(rng, (0.1, 0.9), (0.55, 1.0));
    let pattern = match rng.below(4) {
        0 => Pattern::Blotches,
        1 => Pattern::Stripes { axis: rng.below(3), period: scale * rng.range(0.08, 0.3), duty: rng.range(0.3, 0.6) },
        2 => {
            let height = rng.range(0.08, 0.35);
            Pattern::Bricks { length: height * rng.range(1.8, 3.5), height, mortar: height * rng.range(0.12, 0.25) }
        }
        _ => Pattern::Checker { size: scale * rng.range(0.05, 0.2) },
    };
    Material {
        a,
        b,
        pattern,
        noise_freq: rng.range(0.6, 2.5) / scale.max(0.3),
        detail: rng.range(0.25, 0.5),
        salt: rng.next_u64() as u32,
    }
}

fn cuboid_on_ground(x: f64, z: f64, half: [f64; 3], yaw: f64, lift: f64) -> Shape {
    Shape::Cuboid { centre: [x, CAMERA_HEIGHT - lift - half[1], z], half, cos_yaw: yaw.cos(), sin_yaw: yaw.sin() }
}

/// Adds a car: a body box and a narrower cabin on top, placed at depth >= MIN_OBJECT_DEPTH.
fn add_car(rng: &mut Rng, objects: &mut Vec<Object>, x: f64, z: f64, yaw: f64) {
    let half = [rng.range(0.8, 1.0), rng.range(0.45, 0.6), rng.range(1.8, 2.4)];
    let body = cuboid_on_ground(x, z, half, yaw, rng.range(0.15, 0.3));
    let lift = CAMERA_HEIGHT
        - match body {
            Shape::Cuboid { centre, half, .. } => centre[1] - half[1],
            _ => unreachable!("a car body is a cuboid"),
        };
    let cabin_half = [half[0] * 0.85, rng.range(0.3, 0.45), half[2] * rng.range(0.45, 0.6)];
    let cabin = cuboid_on_ground(x, z, cabin_half, yaw, lift);
    let mut paint = random_material(rng, 2.0);
    paint.a = random_colour(rng, (0.6, 1.0), (0.35, 0.95));
    let mut glass = random_material(rng, 1.0);
    glass.a = random_colour(rng, (0.0, 0.4), (0.05, 0.3));
    objects.push(Object { shape: body, material: paint });
    objects.push(Object { shape: cabin, material: glass });
}

/// Draws the scene for one stereo pair; all randomness comes from `rng`.
pub fn random_scene(rng: &mut Rng) -> Scene {
    let road_half_width = rng.range(3.5, 7.5);
    let lanes = if road_half_width < 5.0 { 2 } else { 3 };
    // Asphalt: grey-ish, but with strong multi-scale blotches (patches, stains) for matching.
    let asphalt = Material {
        a: hsv(rng.uniform(), rng.range(0.0, 0.3), rng.range(0.05, 0.18)),
        b: hsv(rng.uniform(), rng.range(0.0, 0.35), rng.range(0.5, 0.75)),
        pattern: Pattern::Blotches,
        noise_freq: rng.range(0.8, 2.0),
        detail: rng.range(0.4, 0.6),
        salt: rng.next_u64() as u32,
    };
    let verge = random_material(rng, 1.5);
    let ground = Ground { road_half_width, lanes, asphalt, verge, marking: [0.92, 0.92, 0.85] };

    let mut objects = Vec::new();
    // Cars in the lanes and parked at the kerbs, at most slightly turned.
    for _ in 0..2 + rng.below(6) {
        let parked = rng.chance(0.35);
        let x = if parked {
            (road_half_width - 1.0) * if rng.chance(0.5) { -1.0 } else { 1.0 }
        } else {
            rng.range(-road_half_width + 1.2, road_half_width - 1.2)
        };
        let yaw = if rng.chance(0.1) { std::f64::consts::FRAC_PI_2 + 0.2 * rng.normal() } else { 0.08 * rng.normal() };
        let z = rng.range(6.0, 70.0);
        add_car(rng, &mut objects, x, z, yaw);
    }
    // Walls, fences and building fronts beside the road.
    for side in [-1.0, 1.0] {
        for _ in 0..rng.below(4) {
            let inner = road_half_width + rng.range(0.8, 6.0);
            let thickness = if rng.chance(0.5) { rng.range(0.2, 0.6) } else { rng.range(3.0, 15.0) };
            let z0 = rng.range(MIN_OBJECT_DEPTH, 60.0);
            let length = rng.range(5.0, 40.0).min(90.0 - z0);
            let height = if rng.chance(0.4) { rng.range(0.8, 2.2) } else { rng.range(3.0, 14.0) };
            let half = [0.5 * thickness, 0.5 * height, 0.5 * length];
            let shape = cuboid_on_ground(side * (inner + half[0]), z0 + half[2], half, 0.0, 0.0);
            objects.push(Object { shape, material: random_material(rng, height.min(length)) });
        }
    }
    // Poles (lamp posts, sign posts, trees' trunks) at the kerb.
    for _ in 0..rng.below(9) {
        let side = if rng.chance(0.5) { -1.0 } else { 1.0 };
        let shape = Shape::Pole {
            x: side * (road_half_width + rng.range(0.3, 2.5)),
            z: rng.range(5.0, 80.0),
            radius: rng.range(0.08, 0.3),
            top_y: CAMERA_HEIGHT - rng.range(3.0, 9.0),
        };
        objects.push(Object { shape, material: random_material(rng, 1.0) });
    }
    // Clutter: bins, signs, kiosks anywhere off the camera's path.
    for _ in 0..rng.below(5) {
        let half = [rng.range(0.25, 2.0), rng.range(0.3, 1.5), rng.range(0.25, 2.0)];
        let x = rng.range(1.5, 25.0) * if rng.chance(0.5) { -1.0 } else { 1.0 };
        let shape = cuboid_on_ground(x, rng.range(8.0, 80.0), half, rng.range(-0.8, 0.8), 0.0);
        objects.push(Object { shape, material: random_material(rng, 2.0 * half[1]) });
    }
    // Keep everything at least MIN_OBJECT_DEPTH away by pushing offenders back.
    for obj in &mut objects {
        let shortfall = MIN_OBJECT_DEPTH - obj.shape.min_depth();
        if shortfall > 0.0 {
            match &mut obj.shape {
                Shape::Cuboid { centre, .. } => centre[2] += shortfall + 0.01,
                Shape::Pole { z, .. } => *z += shortfall + 0.01,
            }
        }
    }

    let mut scenery = random_material(rng, 25.0);
    scenery.pattern = if rng.chance(0.5) { Pattern::Blotches } else { Pattern::Checker { size: rng.range(2.0, 8.0) } };
    let sky = Material {
        a: hsv(rng.range(0.55, 0.65), rng.range(0.3, 0.7), rng.range(0.6, 0.9)),
        b: [0.95, 0.95, 0.97],
        pattern: Pattern::Blotches,
        noise_freq: rng.range(0.01, 0.04),
        detail: 0.15,
        salt: rng.next_u64() as u32,
    };
    let backdrop = Backdrop {
        z: rng.range(150.0, 300.0),
        scenery,
        sky,
        skyline_y: CAMERA_HEIGHT - rng.range(10.0, 60.0),
        skyline_amplitude: rng.range(5.0, 30.0),
        salt: rng.next_u64() as u32,
    };
    let elevation = rng.range(0.5, 1.2);
    let azimuth = rng.range(-std::f64::consts::PI, std::f64::consts::PI);
    let sun = [elevation.cos() * azimuth.sin(), -elevation.sin(), -elevation.cos() * azimuth.cos()];
    Scene { objects, ground, backdrop, sun }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_keep_objects_in_range_and_on_the_ground() {
        for i in 0..50 {
            let scene = random_scene(&mut Rng::for_item(11, i));
            assert!(!scene.objects.is_empty());
            assert!((150.0..=300.0).contains(&scene.backdrop.z));
            for obj in &scene.objects {
                assert!(obj.shape.min_depth() >= MIN_OBJECT_DEPTH, "object too near: {:?}", obj.shape);
                let bottom = obj.shape.bounding_corners().iter().map(|c| c[1]).fold(f64::MIN, f64::max);
                assert!(bottom <= CAMERA_HEIGHT + 1e-9, "object below the ground: {:?}", obj.shape);
            }
            assert!((scene.sun.iter().map(|s| s * s).sum::<f64>() - 1.0).abs() < 1e-9 && scene.sun[1] < 0.0);
        }
    }
}
