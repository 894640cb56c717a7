//! The one crate that links OpenCV: everything that looks at pixels.
//! - Object segmentation ([`segmenter`], [`geometric`]): a mask and points of the object in
//!   every frame, with the hands cut out, from depth and the labels' seeds; colour
//!   refinement by OpenCV's GrabCut ([`refine`]) and outlines by its border following
//!   ([`contour`]).
//! - [`calibrate`]: the headset–camera calibration from a session of still poses with a
//!   chessboard in view (board detection and OpenCV's hand-eye solvers here, the
//!   refinement by reprojection error in pure Rust).

pub mod calibrate;
pub mod contour;
pub mod geometric;
pub mod overlay;
mod refine;
pub mod segmenter;
pub mod still;
pub mod take;
pub use calibrate::{
    BoardSpec, Calibration, CalibrationLimits, Method, Observation, StillView, calibrate,
    detect_board, gray_of, observe,
};
pub use geometric::{GeometricSegmenter, SegmentConfig, iou};
pub use overlay::{Overlay, preview_jpeg, strip_jpeg};
pub use segmenter::{FrameInput, SegmentFlag, Segmentation, Segmenter};
pub use still::{Still, StillLimits, session_views, still_stretches};
pub use take::{
    DEFAULT_MAX_WIDTH_PX, TakeCamera, colour_of, depth_bytes, depth_of, mask_from_runs, mask_runs,
    rgb_pixels, segment_frame, segment_take,
};

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum SegmentError {
    /// OpenCV reported an error.
    #[error("OpenCV: {0}")]
    OpenCv(String),
    /// Too few usable views.
    #[error("{found} views with the board found; at least {needed} are needed")]
    TooFewViews {
        /// Views with the board found.
        found: usize,
        /// Views needed.
        needed: usize,
    },
    /// The image is not what its size says.
    #[error("image of {len} bytes is not {width}×{height} rgb8")]
    BadImage {
        /// Bytes given.
        len: usize,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// The calibration's residuals exceed the limits.
    #[error("calibration rejected: {0}")]
    Rejected(String),
}

impl From<opencv::Error> for SegmentError {
    fn from(e: opencv::Error) -> Self {
        SegmentError::OpenCv(e.to_string())
    }
}
