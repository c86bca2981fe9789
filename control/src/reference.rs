//! Reference signals r(t) per channel. A channel's reference is the sum of its components;
//! each component is zero before its start time.

use crate::vehicle::CHANNELS;
#[cfg(doc)]
use crate::vehicle::CHANNEL_NAMES;

/// One component of a reference signal.
#[derive(Debug, Clone, PartialEq)]
pub enum Signal {
    /// `value` from `start_s` on.
    Step { value: f64, start_s: f64 },
    /// `slope * (t - start_s)` from `start_s` on (the paper's r_z = 0.5 t).
    Ramp { slope: f64, start_s: f64 },
    /// `amplitude * sin(2 pi frequency_hz (t - start_s) + phase_rad)` from `start_s` on.
    Sinusoid {
        amplitude: f64,
        frequency_hz: f64,
        phase_rad: f64,
        start_s: f64,
    },
    /// `[time_s, value]` pairs, times relative to `start_s` and strictly increasing,
    /// interpolated linearly and held before the first and after the last point.
    Points { points: Vec<[f64; 2]>, start_s: f64 },
}

impl Signal {
    pub fn start_s(&self) -> f64 {
        match self {
            Signal::Step { start_s, .. }
            | Signal::Ramp { start_s, .. }
            | Signal::Sinusoid { start_s, .. }
            | Signal::Points { start_s, .. } => *start_s,
        }
    }

    /// The component's value at time `t_s`.
    pub fn value_at(&self, t_s: f64) -> f64 {
        let since_start_s = t_s - self.start_s();
        if since_start_s < 0.0 {
            return 0.0;
        }
        match self {
            Signal::Step { value, .. } => *value,
            Signal::Ramp { slope, .. } => slope * since_start_s,
            Signal::Sinusoid {
                amplitude,
                frequency_hz,
                phase_rad,
                ..
            } => {
                amplitude * (std::f64::consts::TAU * frequency_hz * since_start_s + phase_rad).sin()
            }
            Signal::Points { points, .. } => interpolate(points, since_start_s),
        }
    }
}

fn interpolate(points: &[[f64; 2]], t_s: f64) -> f64 {
    let Some(first) = points.first() else {
        return 0.0;
    };
    if t_s <= first[0] {
        return first[1];
    }
    for pair in points.windows(2) {
        let ([t0, v0], [t1, v1]) = (pair[0], pair[1]);
        if t_s <= t1 {
            return v0 + (v1 - v0) * (t_s - t0) / (t1 - t0);
        }
    }
    points.last().map_or(0.0, |last| last[1])
}

/// References of every channel, in channel order ([`CHANNEL_NAMES`]: altitude, roll, pitch,
/// yaw, x, y).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct References {
    pub channels: [Vec<Signal>; CHANNELS],
}

impl References {
    /// r(t) of every channel at `t_s`.
    pub fn sample(&self, t_s: f64) -> [f64; CHANNELS] {
        let mut sample = [0.0; CHANNELS];
        for (value, components) in sample.iter_mut().zip(&self.channels) {
            *value = components.iter().map(|c| c.value_at(t_s)).sum();
        }
        sample
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn components_start_at_their_start_time() {
        let ramp = Signal::Ramp {
            slope: 0.5,
            start_s: 2.0,
        };
        assert_eq!(ramp.value_at(1.0), 0.0);
        assert_eq!(ramp.value_at(4.0), 1.0);
        let step = Signal::Step {
            value: 3.0,
            start_s: 1.0,
        };
        assert_eq!(step.value_at(0.5), 0.0);
        assert_eq!(step.value_at(1.0), 3.0);
    }

    #[test]
    fn points_interpolate_linearly_and_hold_at_the_ends() {
        let points = Signal::Points {
            points: vec![[0.0, 1.0], [2.0, 3.0], [4.0, -1.0]],
            start_s: 10.0,
        };
        assert_eq!(points.value_at(9.0), 0.0);
        assert_eq!(points.value_at(10.0), 1.0);
        assert_eq!(points.value_at(11.0), 2.0);
        assert_eq!(points.value_at(13.0), 1.0);
        assert_eq!(points.value_at(100.0), -1.0);
    }

    #[test]
    fn channel_reference_is_the_sum_of_its_components() {
        let mut references = References::default();
        references.channels[0] = vec![
            Signal::Step {
                value: 1.0,
                start_s: 0.0,
            },
            Signal::Sinusoid {
                amplitude: 2.0,
                frequency_hz: 0.25,
                phase_rad: 0.0,
                start_s: 0.0,
            },
        ];
        let r = references.sample(1.0);
        assert!((r[0] - 3.0).abs() < 1e-12);
        assert_eq!(r[1..], [0.0; CHANNELS - 1]);
    }
}
