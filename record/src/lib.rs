//! Sans-IO recording logic: the pinch detector ([`pinch`]) and the per-rig episode state
//! machine ([`episode`]). The server feeds them messages and carries out their actions.

pub mod episode;
pub mod pinch;

pub use episode::{Action, EpisodeConfig, EpisodeMachine, Input, Trigger};
pub use pinch::{PinchConfig, PinchDetector, PinchEvent};
