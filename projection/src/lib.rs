//! Pure geometry and resampling for equirectangular (ERP) panoramas and their perspective crops.
//!
//! Conventions (docs/geometry.md), radians everywhere inside this crate:
//! - ERP pixel `(u, v)` has its centre at `(u + 0.5, v + 0.5)`; longitude
//!   `λ = 2π((u + 0.5)/W − 0.5)` grows to the right and is 0 at the image centre; latitude
//!   `φ = π(0.5 − (v + 0.5)/H)` is `+π/2` at the top row.
//! - World frame: x right, y up, z forward; `ray = (cos φ sin λ, sin φ, cos φ cos λ)`.
//! - Camera frame: x right, y down, z forward. Crop pixel `(x, y)` has its centre at
//!   `(x + 0.5, y + 0.5)`.
//!
//! This crate knows nothing of files, models or stages: it takes and returns image buffers.

mod camera;
mod erp;
mod error;
mod grid;
mod image;
mod lift;
mod math;
mod reproject;
mod sample;
mod splat;

pub use camera::{PinholeCrop, ProjectionReject};
pub use erp::Erp;
pub use error::GeometryError;
pub use grid::{CropGrid, GridSpec, focal_from_overlap, overlap_from_focal};
pub use image::{Gray8, Image, Rgb8, resize_area, resize_nearest};
pub use lift::{
    PixelOrigin, RIGID_TOLERANCE, RigidTransform, point_in_world_from_erp_depth,
    points_in_world_from_depth_map, ray_in_camera_at_erp_pos, ray_in_camera_from_erp_px,
};
pub use math::{Mat3, Vec3};
pub use reproject::{
    DepthView, ErpHit, Occlusion, corresponding_pixels, corresponding_pixels_every,
    erp_hit_of_camera_point, erp_hit_of_world_point,
};
pub use sample::CropSampler;
pub use splat::{Coverage, Footprint, SplatMap};
