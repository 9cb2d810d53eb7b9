//! Errors of the geometry crate.

/// What went wrong while building a crop grid or resampling an image.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GeometryError {
    /// A grid parameter is out of its valid range.
    #[error("invalid crop grid: {reason}")]
    InvalidGrid {
        /// Which parameter, and why.
        reason: String,
    },
    /// The requested horizontal overlap cannot be produced by any focal length.
    #[error(
        "no focal length gives an overlap of {overlap_px} px between {views} views of width {view_width} px \
         (achievable: {min_px:.1} to {max_px:.1} px)"
    )]
    UnreachableOverlap {
        /// Requested overlap in pixels.
        overlap_px: f64,
        /// Number of azimuth views.
        views: u32,
        /// Width of one view in pixels.
        view_width: u32,
        /// Smallest achievable overlap.
        min_px: f64,
        /// Largest achievable overlap.
        max_px: f64,
    },
    /// An image does not have the size the operation expects.
    #[error("image is {found_width}x{found_height}, expected {expected_width}x{expected_height}")]
    SizeMismatch {
        /// Expected width.
        expected_width: u32,
        /// Expected height.
        expected_height: u32,
        /// Width found.
        found_width: u32,
        /// Height found.
        found_height: u32,
    },
    /// An ERP width that cannot be used.
    #[error(
        "invalid ERP size {width}x{height}: width must be even, at least 4, and twice the height"
    )]
    InvalidErp {
        /// Width requested.
        width: u32,
        /// Height requested.
        height: u32,
    },
    /// A pose matrix that is not a rigid transform.
    #[error("not a rigid transform: {reason}")]
    NotRigid {
        /// What is wrong with it.
        reason: String,
    },
}
