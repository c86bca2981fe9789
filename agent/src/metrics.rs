//! What an agent measures about its own loop, into histograms sized up front so that
//! recording never allocates.

use std::io::{Read, Write};
use std::path::Path;

use hdrhistogram::serialization::{Deserializer, Serializer, V2Serializer};
use hdrhistogram::Histogram;

/// Highest value a histogram holds: 60 s in nanoseconds (larger values saturate).
const HIGHEST_NS: u64 = 60_000_000_000;
/// Significant digits: 0.1 % resolution.
const SIGNIFICANT_DIGITS: u8 = 3;

/// The measured figures, in the order they are stored.
pub const FIGURES: [&str; 4] = [
    "wake_lateness_ns",
    "one_hop_latency_ns",
    "data_age_ns",
    "compute_ns",
];

/// Counters kept beside the histograms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LoopCounters {
    pub ticks: u64,
    /// Ticks whose work ended after the next tick's deadline.
    pub deadline_overruns: u64,
    /// Neighbour samples that were replaced before this agent read them (sequence gaps).
    pub overwritten_samples: u64,
    /// Neighbour states not used because they were too old (treated as a lost link).
    pub stale_neighbour_uses: u64,
    /// Messages refused: non-finite values, unknown agent, sequence going backwards.
    pub rejected_messages: u64,
}

const COUNTERS: usize = 5;

impl LoopCounters {
    fn to_array(self) -> [u64; COUNTERS] {
        [
            self.ticks,
            self.deadline_overruns,
            self.overwritten_samples,
            self.stale_neighbour_uses,
            self.rejected_messages,
        ]
    }

    fn from_array(a: [u64; COUNTERS]) -> Self {
        Self {
            ticks: a[0],
            deadline_overruns: a[1],
            overwritten_samples: a[2],
            stale_neighbour_uses: a[3],
            rejected_messages: a[4],
        }
    }
}

/// One agent's timing figures.
#[derive(Debug, Clone)]
pub struct LoopTimings {
    /// Indexed like [`FIGURES`].
    pub histograms: [Histogram<u64>; 4],
    pub counters: LoopCounters,
}

/// Why a timing file could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum TimingFileError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not a timing file: {message}")]
    Format { path: String, message: String },
}

impl LoopTimings {
    pub fn new() -> Self {
        let make = || {
            Histogram::new_with_bounds(1, HIGHEST_NS, SIGNIFICANT_DIGITS)
                .expect("constant bounds are valid")
        };
        Self {
            histograms: [make(), make(), make(), make()],
            counters: LoopCounters::default(),
        }
    }

    #[inline]
    pub fn record(&mut self, figure: usize, value_ns: u64) {
        // Never allocates: the histogram does not auto-resize; values past the top saturate.
        self.histograms[figure].saturating_record(value_ns.max(1));
    }

    /// Add another agent's figures (for the fleet-wide report).
    pub fn merge(&mut self, other: &LoopTimings) {
        for (mine, theirs) in self.histograms.iter_mut().zip(&other.histograms) {
            // Same bounds on both sides, so this cannot fail.
            let _ = mine.add(theirs);
        }
        let a = self.counters.to_array();
        let b = other.counters.to_array();
        self.counters = LoopCounters::from_array(std::array::from_fn(|i| a[i] + b[i]));
    }

    /// Write the figures to `path` (histograms in HdrHistogram's V2 encoding).
    pub fn write_to(&self, path: &Path) -> Result<(), TimingFileError> {
        let io = |source| TimingFileError::Io {
            path: path.display().to_string(),
            source,
        };
        let mut bytes = Vec::new();
        bytes.extend_from_slice(b"QFTIMING1");
        for value in self.counters.to_array() {
            bytes.extend_from_slice(&value.to_le_bytes());
        }
        for histogram in &self.histograms {
            let mut encoded = Vec::new();
            V2Serializer::new()
                .serialize(histogram, &mut encoded)
                .map_err(|e| TimingFileError::Format {
                    path: path.display().to_string(),
                    message: format!("{e:?}"),
                })?;
            bytes.extend_from_slice(&(encoded.len() as u64).to_le_bytes());
            bytes.extend_from_slice(&encoded);
        }
        let mut file = std::fs::File::create(path).map_err(io)?;
        file.write_all(&bytes).map_err(io)
    }

    pub fn read_from(path: &Path) -> Result<LoopTimings, TimingFileError> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| TimingFileError::Io {
            path: name.clone(),
            source,
        })?;
        let format = |message: &str| TimingFileError::Format {
            path: name.clone(),
            message: message.to_string(),
        };
        let rest = bytes
            .strip_prefix(b"QFTIMING1")
            .ok_or_else(|| format("bad magic"))?;
        let mut reader = rest;
        let next_u64 = |reader: &mut &[u8]| -> Result<u64, TimingFileError> {
            let mut word = [0u8; 8];
            reader
                .read_exact(&mut word)
                .map_err(|_| format("truncated"))?;
            Ok(u64::from_le_bytes(word))
        };
        let mut counters = [0u64; COUNTERS];
        for c in &mut counters {
            *c = next_u64(&mut reader)?;
        }
        let mut timings = LoopTimings::new();
        timings.counters = LoopCounters::from_array(counters);
        for histogram in &mut timings.histograms {
            let len = next_u64(&mut reader)? as usize;
            if reader.len() < len {
                return Err(format("truncated histogram"));
            }
            let (encoded, tail) = reader.split_at(len);
            *histogram = Deserializer::new()
                .deserialize(&mut &encoded[..])
                .map_err(|e| format(&format!("{e:?}")))?;
            reader = tail;
        }
        Ok(timings)
    }
}

impl Default for LoopTimings {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timing_file_round_trips() {
        let mut timings = LoopTimings::new();
        for v in [1_000u64, 20_000, 3_000_000] {
            timings.record(0, v);
        }
        timings.counters.deadline_overruns = 7;
        let dir = std::env::temp_dir().join(format!("qf-timing-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("t.bin");
        timings.write_to(&path).expect("write");
        let back = LoopTimings::read_from(&path).expect("read");
        assert_eq!(back.counters.deadline_overruns, 7);
        assert_eq!(back.histograms[0].len(), 3);
        assert_eq!(back.histograms[0].max(), timings.histograms[0].max());
        std::fs::remove_dir_all(&dir).ok();
    }
}
