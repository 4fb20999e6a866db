//! `checkpoint.bin`: the complete state of a run, from which `leuko run --resume DIR` continues
//! bitwise as if it had never stopped.
//!
//! What is saved: the time loop's state ([`LoopState`]: cells, displacements, bonds and their
//! random streams, the mobility map of adhesive runs, the next step size, the step count and
//! time), the summary collected so far, the scene text, and how many messages each topic of
//! `run.mcap` held (the log is flushed first; a resumed run copies that many back).
//!
//! Layout (little-endian): the magic `LEUKOCKP`, the format version (u32), the payload length
//! (u64), the payload's CRC-32 (u32), then the payload, CBOR-encoded (self-describing, exact
//! floats, NaN and infinities kept). A file is written to `checkpoint.bin.tmp`, synced, then
//! renamed over `checkpoint.bin`, so a reader sees the old checkpoint or the new one, never half
//! of one. A wrong magic, another format version, a short file or a checksum mismatch is an
//! error that names the file and the problem; nothing is half-loaded.

use crate::simulation::LoopState;
use crate::summary::Summary;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"LEUKOCKP";
/// Bumped whenever the saved state's layout changes; older files are refused by name.
pub const FORMAT_VERSION: u32 = 1;
const HEADER: usize = 8 + 4 + 8 + 4;

/// The checkpoint's name in a run's output folder.
pub fn path_in(dir: &Path) -> PathBuf {
    dir.join("checkpoint.bin")
}

/// When to write checkpoints (`--checkpoint-every`): every `N` steps, or every `S` simulated
/// seconds (`0.01s`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Every {
    Steps(usize),
    Seconds(f64),
}

impl Every {
    /// `N` (steps) or `S s` / `Ss` (simulated seconds), positive.
    pub fn parse(text: &str) -> Result<Every, String> {
        let t = text.trim();
        let bad = || {
            format!(
                "--checkpoint-every takes a number of steps (100) or simulated seconds (0.01s), got {text:?}"
            )
        };
        if let Some(secs) = t.strip_suffix('s') {
            let v: f64 = secs.trim().parse().map_err(|_| bad())?;
            if !(v.is_finite() && v > 0.0) {
                return Err(bad());
            }
            return Ok(Every::Seconds(v));
        }
        match t.parse::<usize>() {
            Ok(n) if n > 0 => Ok(Every::Steps(n)),
            _ => Err(bad()),
        }
    }

    /// Whether a checkpoint is due after the step that reached `step` at `time_s`, the last
    /// checkpoint having been at `last` (step, time).
    pub fn due(&self, step: usize, time_s: f64, last: (usize, f64)) -> bool {
        match *self {
            Every::Steps(n) => step / n > last.0 / n,
            // Crossing a multiple of the interval (with a relative slack for rounding).
            Every::Seconds(s) => {
                let k = |t: f64| (t / s * (1.0 + 1e-12)).floor();
                k(time_s) > k(last.1)
            }
        }
    }
}

/// The saved run.
#[derive(Serialize, Deserialize)]
pub struct Checkpoint {
    /// `leuko <version>` that wrote it.
    pub written_by: String,
    /// The scene file's path when the run started (for messages) and its text (what is run).
    pub scene_path: String,
    pub scene_text: String,
    /// Messages per topic of `run.mcap` at the checkpoint (in the order of
    /// `mcap_log::TOPICS`); `None` for a run without a log.
    pub mcap_counts: Option<Vec<u32>>,
    pub every: Option<Every>,
    pub run: LoopState,
    pub summary: Summary,
}

/// Write `path` atomically: encode, write `path.tmp`, sync, rename.
pub fn save(path: &Path, c: &Checkpoint) -> Result<(), String> {
    let mut payload = Vec::new();
    ciborium::into_writer(c, &mut payload)
        .map_err(|e| format!("cannot encode the checkpoint: {e}"))?;
    let mut bytes = Vec::with_capacity(HEADER + payload.len());
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    bytes.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
    bytes.extend_from_slice(&payload);
    let tmp = path.with_extension("bin.tmp");
    let io = |e: std::io::Error| format!("cannot write {}: {e}", tmp.display());
    let mut f = std::fs::File::create(&tmp).map_err(io)?;
    f.write_all(&bytes).map_err(io)?;
    f.sync_all().map_err(io)?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(|e| format!("cannot rename to {}: {e}", path.display()))
}

/// Read and check `path`; the error names the file and what is wrong with it.
pub fn load(path: &Path) -> Result<Checkpoint, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
    decode(&bytes).map_err(|e| format!("{}: {e}", path.display()))
}

/// [`load`] of bytes in memory.
pub fn decode(bytes: &[u8]) -> Result<Checkpoint, String> {
    if bytes.len() < HEADER || &bytes[..8] != MAGIC {
        return Err("not a leuko checkpoint (no LEUKOCKP header)".into());
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if version != FORMAT_VERSION {
        return Err(format!(
            "checkpoint format version {version}; this leuko reads version {FORMAT_VERSION}"
        ));
    }
    let len = u64::from_le_bytes(bytes[12..20].try_into().expect("8 bytes"));
    let crc = u32::from_le_bytes(bytes[20..24].try_into().expect("4 bytes"));
    let payload = &bytes[HEADER..];
    if payload.len() as u64 != len {
        return Err(format!(
            "truncated or padded: the header announces {len} bytes of state, the file has {}",
            payload.len()
        ));
    }
    let actual = crc32fast::hash(payload);
    if actual != crc {
        return Err(format!(
            "corrupted: checksum {actual:08x}, the header says {crc:08x}"
        ));
    }
    ciborium::from_reader(payload).map_err(|e| format!("corrupted: cannot decode the state: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_parses_steps_and_seconds_and_rejects_the_rest() {
        assert_eq!(Every::parse("100"), Ok(Every::Steps(100)));
        assert_eq!(Every::parse("0.5s"), Ok(Every::Seconds(0.5)));
        assert_eq!(Every::parse(" 2e-3 s"), Ok(Every::Seconds(2e-3)));
        for bad in ["0", "-3", "abc", "0s", "-1s", "infs", "NaNs", "1.5", ""] {
            assert!(Every::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn due_counts_crossed_multiples() {
        let e = Every::Steps(10);
        assert!(!e.due(9, 0.0, (0, 0.0)));
        assert!(e.due(10, 0.0, (9, 0.0)));
        assert!(!e.due(11, 0.0, (10, 0.0)));
        let s = Every::Seconds(0.1);
        assert!(!s.due(1, 0.099, (0, 0.0)));
        assert!(s.due(2, 0.1, (1, 0.099)));
        assert!(s.due(2, 0.35, (1, 0.15)));
        assert!(!s.due(3, 0.19, (2, 0.1)));
    }
}
