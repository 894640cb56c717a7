//! The segmentation interface: one camera frame and what the labels know about it in, the
//! object's mask and points out. [`crate::GeometricSegmenter`] is the default; a learned
//! model (SAM2 exported to ONNX, say) plugs in by implementing [`Segmenter`]
//! (`docs/segmentation.md` describes the contract).

use serde::{Deserialize, Serialize};
use vrgps_geometry::{CameraModel, RayTable};
use vrgps_label::FramePrior;
use vrgps_label::metrics::BoundingBox;

/// One aligned RGB-D frame and its prior.
#[derive(Debug, Clone, Copy)]
pub struct FrameInput<'a> {
    /// The colour camera (depth is aligned to it).
    pub camera: &'a CameraModel,
    /// The camera's per-pixel rays (same size as the camera).
    pub rays: &'a RayTable,
    /// Depth in units of `depth_scale_m`, row-major, 0 = no depth.
    pub depth: &'a [u16],
    /// Metres per depth unit.
    pub depth_scale_m: f32,
    /// Packed 8-bit colour, row-major, three channels (RGB or BGR: only refinement reads it).
    pub colour: Option<&'a [u8]>,
    /// Seeds, hands, gravity and motion direction from the labels.
    pub prior: &'a FramePrior,
}

/// Why a frame's mask is empty or doubtful.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SegmentFlag {
    /// The depth or colour is not the size the camera says.
    BadInput,
    /// Too little valid depth around the object.
    NoDepth,
    /// No seed (q1, q2, p) projects into the image.
    OutOfView,
    /// The hands cover most of where the object should be.
    HandCovers,
    /// The mask came out smaller than the smallest plausible object.
    TooSmall,
    /// No supporting surface was found under the object (the mask may include it).
    NoSupport,
    /// Much of the mask's edge runs along pixels without depth: the object may go on where
    /// the camera saw nothing (a black, glossy or clear surface), and the mask may stop
    /// short of it.
    DepthHoles,
}

/// One frame's segmentation, camera frame, metres.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Segmentation {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// 1 where the object is, 0 elsewhere, row-major (empty when the frame failed).
    pub mask: Vec<u8>,
    /// Pixels in the mask.
    pub pixels: usize,
    /// The object's points (mask pixels with depth).
    pub points: Vec<[f32; 3]>,
    /// The object's box (1st to 99th percentile of its points on each axis).
    pub object_box: Option<BoundingBox>,
    /// The moving part's centre (prismatic parts, when found).
    pub part_centre: Option<[f64; 3]>,
    /// The mask's outlines, pixel coordinates, simplified to within a pixel.
    pub contours: Vec<Vec<[f32; 2]>>,
    /// How much to trust the mask, 0–1.
    pub confidence: f32,
    /// What went wrong, if anything.
    pub flags: Vec<SegmentFlag>,
}

impl Segmentation {
    /// An empty mask with `flag` and no confidence.
    pub fn failed(width: u32, height: u32, flag: SegmentFlag) -> Segmentation {
        Segmentation { width, height, flags: vec![flag], ..Default::default() }
    }

    /// What the labels take from it.
    pub fn summary(&self, frame_number: u64) -> vrgps_label::FrameSegment {
        vrgps_label::FrameSegment {
            frame_number,
            part_centre: self.part_centre,
            object_box: self.object_box,
            confidence: self.confidence,
        }
    }
}

/// Segments the frames of one take, in order.
pub trait Segmenter: Send {
    /// The object in `frame`. Never panics on bad input: a frame it cannot segment gives an
    /// empty mask, zero confidence and a flag.
    fn segment(&mut self, frame: &FrameInput<'_>) -> Segmentation;

    /// Forgets the previous frames (a new take, or a jump in time).
    fn reset(&mut self);
}
