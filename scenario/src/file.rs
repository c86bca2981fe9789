//! The file's spelling of the control crate's types: `kind = "ramp"`, `preset = "path"`. The
//! control crate knows no file format, so the serde side of its types lives here.

use control::reference::Signal;
use control::topology::Preset;
use serde::Deserialize;

/// `[[reference.<channel>]]`: one component of a reference signal (see [`Signal`]).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub(crate) enum RawSignal {
    Step {
        value: f64,
        #[serde(default)]
        start_s: f64,
    },
    Ramp {
        slope: f64,
        #[serde(default)]
        start_s: f64,
    },
    Sinusoid {
        amplitude: f64,
        frequency_hz: f64,
        #[serde(default)]
        phase_rad: f64,
        #[serde(default)]
        start_s: f64,
    },
    Points {
        points: Vec<[f64; 2]>,
        #[serde(default)]
        start_s: f64,
    },
}

impl From<RawSignal> for Signal {
    fn from(raw: RawSignal) -> Self {
        match raw {
            RawSignal::Step { value, start_s } => Signal::Step { value, start_s },
            RawSignal::Ramp { slope, start_s } => Signal::Ramp { slope, start_s },
            RawSignal::Sinusoid {
                amplitude,
                frequency_hz,
                phase_rad,
                start_s,
            } => Signal::Sinusoid {
                amplitude,
                frequency_hz,
                phase_rad,
                start_s,
            },
            RawSignal::Points { points, start_s } => Signal::Points { points, start_s },
        }
    }
}

/// `[topology] preset = "..."` (see [`Preset`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum RawPreset {
    Path,
    Ring,
    Star,
    Complete,
}

impl From<RawPreset> for Preset {
    fn from(raw: RawPreset) -> Self {
        match raw {
            RawPreset::Path => Preset::Path,
            RawPreset::Ring => Preset::Ring,
            RawPreset::Star => Preset::Star,
            RawPreset::Complete => Preset::Complete,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawGains {
    pub(crate) k: Option<[f64; 2]>,
    pub(crate) f: Option<f64>,
    pub(crate) g: Option<f64>,
    /// Desired closed-loop poles at min Re(lambda(H)) as [re, im] pairs (eq. 28).
    pub(crate) poles: Option<Vec<[f64; 2]>>,
}
