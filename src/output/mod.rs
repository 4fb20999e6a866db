//! Run output: observers of the time loop, and the report read back from a run's log.
//! Nothing in the physics imports these.

pub mod checkpoint;
pub mod mcap_log;
pub mod progress;
pub mod report;

pub use mcap_log::McapLog;
pub use progress::Progress;
