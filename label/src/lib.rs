//! Labelling a take: the headset clock mapped to the host's ([`clock`]), head and hand
//! tracks looked up at each camera frame ([`align`]), the per-frame GPS labels ([`gps`])
//! the moving part followed through the take from its depth points, with the contact
//! decision and p carried with the part where the hand does not hold it ([`motion`]),
//! and the take's quality checks ([`qa`]). Everything here is a pure function of the take's protocol messages, the
//! calibration and the settings: no IO, no clocks read, no threads.

pub mod align;
pub mod clock;
pub mod convert;
pub mod gps;
pub mod metrics;
pub mod motion;
pub mod prior;
pub mod qa;

pub use align::{Fill, Limits, Track};
pub use clock::{ClockConfig, ClockFit, ClockModel, ClockSample};
pub use gps::{FrameLabel, LabelConfig, Labeller, TakeFacts, TakeLabels, Timing};
pub use motion::{
    Contact, ContactEvidence, MAX_LOST_HOLD_NS, MotionConfig, MotionSummary, NoPartPoint,
    PartPointSource, Split, in_order,
};
pub use prior::{AxisCentre, FramePrior, FrameSegment, HAND_BONES, apply_segments};
pub use qa::{
    HOLDING_PINCH, LOW_HAND_CONFIDENCE, LOW_SEGMENT_CONFIDENCE, QaCheck, QaLimits, QaReport,
    RELEASE_PINCH, assess, frame_doubts,
};
