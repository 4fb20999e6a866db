//! Run output: observers of the time loop. Nothing in the physics imports these.

pub mod mcap_log;
pub mod progress;

pub use mcap_log::McapLog;
pub use progress::Progress;
