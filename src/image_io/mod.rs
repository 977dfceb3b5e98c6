//! Files in and out: images and arrays as tensors ([`images`]), atomic writes and input checks
//! ([`files`]), resizing ([`resize`]), depth pictures ([`colour`]) and the three files a depth map
//! is written as ([`depth_maps`]).
pub mod colour;
pub mod depth_maps;
pub mod files;
pub mod images;
pub mod resize;

pub use colour::{colorize_inverse, magma};
pub use depth_maps::write_depth_maps;
pub use files::{require_file, sync_path, temp_path, write_atomic, write_bytes_atomic};
pub use images::{load_png16, load_rgb, read_npy, save_npy, save_png16, save_rgb, to_vec_f32};
pub use resize::resize_bilinear;
