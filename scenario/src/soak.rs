//! The soak's thresholds: their names, defaults and valid ranges, in one place for the
//! scenario's `[soak]` table and for `coordinator soak`'s flags (which override the table).

/// One threshold a soak is judged by. `key` is its name in `[soak]`, `flag` on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SoakThreshold {
    /// Worst interval's wake-up lateness p99 over every agent, in microseconds.
    LatenessP99Us,
    /// Deadline overruns per tick over the whole soak.
    OverrunRate,
    /// Growth of any agent process's resident memory, first interval to last, in KiB.
    RssGrowthKib,
    /// The worst agent's lateness p99 in an interval against the host probe's on its core.
    LatenessVsProbe,
    /// The fleet's overrun rate against the host probe's, when both miss `max_overrun_rate`.
    OverrunVsProbe,
}

/// A value for some of the thresholds, by threshold: what `[soak]` gives, or the flags.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ThresholdValues([Option<f64>; SoakThreshold::ALL.len()]);

impl ThresholdValues {
    /// The value given for `threshold`, if any.
    pub fn get(&self, threshold: SoakThreshold) -> Option<f64> {
        self.0[threshold as usize]
    }

    /// The values `value` gives, by threshold (not checked yet: see [`ThresholdValues::check`]).
    pub fn from_fn(value: impl Fn(SoakThreshold) -> Option<f64>) -> Self {
        Self(SoakThreshold::ALL.map(value))
    }

    /// Each value given, checked by its threshold's rule: the first that breaks it, with what
    /// it must be (the caller names where it came from).
    pub fn check(&self) -> Result<(), (SoakThreshold, String)> {
        for threshold in SoakThreshold::ALL {
            if let Some(value) = self.get(threshold) {
                threshold
                    .check(value)
                    .map_err(|message| (threshold, message))?;
            }
        }
        Ok(())
    }
}

impl SoakThreshold {
    pub const ALL: [SoakThreshold; 5] = [
        SoakThreshold::LatenessP99Us,
        SoakThreshold::OverrunRate,
        SoakThreshold::RssGrowthKib,
        SoakThreshold::LatenessVsProbe,
        SoakThreshold::OverrunVsProbe,
    ];

    /// Its key in the scenario's `[soak]` table.
    pub fn key(self) -> &'static str {
        match self {
            SoakThreshold::LatenessP99Us => "max_lateness_p99_us",
            SoakThreshold::OverrunRate => "max_overrun_rate",
            SoakThreshold::RssGrowthKib => "max_rss_growth_kib",
            SoakThreshold::LatenessVsProbe => "max_lateness_vs_probe",
            SoakThreshold::OverrunVsProbe => "max_overrun_vs_probe",
        }
    }

    /// Its flag on `coordinator soak`'s command line.
    pub fn flag(self) -> &'static str {
        match self {
            SoakThreshold::LatenessP99Us => "--max-lateness-p99-us",
            SoakThreshold::OverrunRate => "--max-overrun-rate",
            SoakThreshold::RssGrowthKib => "--max-rss-growth-kib",
            SoakThreshold::LatenessVsProbe => "--max-lateness-vs-probe",
            SoakThreshold::OverrunVsProbe => "--max-overrun-vs-probe",
        }
    }

    /// The flag's value in its help, by unit.
    pub fn value_name(self) -> &'static str {
        match self {
            SoakThreshold::LatenessP99Us => "MICROSECONDS",
            SoakThreshold::OverrunRate => "FRACTION",
            SoakThreshold::RssGrowthKib => "KIB",
            SoakThreshold::LatenessVsProbe | SoakThreshold::OverrunVsProbe => "RATIO",
        }
    }

    /// The value used when neither the flag nor `[soak]` gives one.
    pub const fn default_value(self) -> f64 {
        match self {
            // One period at 1 kHz.
            SoakThreshold::LatenessP99Us => 1000.0,
            SoakThreshold::OverrunRate => 0.01,
            SoakThreshold::RssGrowthKib => 1024.0,
            SoakThreshold::LatenessVsProbe => 1.5,
            SoakThreshold::OverrunVsProbe => 1.5,
        }
    }

    /// What a valid value is, in words (for the error).
    pub fn expected(self) -> &'static str {
        match self {
            SoakThreshold::LatenessP99Us => "must be a positive number of microseconds",
            SoakThreshold::OverrunRate => "must be a fraction of the ticks, from 0 to 1",
            SoakThreshold::RssGrowthKib => "must be 0 or more",
            SoakThreshold::LatenessVsProbe | SoakThreshold::OverrunVsProbe => {
                "must be a ratio of 1 or more"
            }
        }
    }

    /// Whether `value` is valid for this threshold.
    pub fn is_valid(self, value: f64) -> bool {
        value.is_finite()
            && match self {
                SoakThreshold::LatenessP99Us => value > 0.0,
                SoakThreshold::OverrunRate => (0.0..=1.0).contains(&value),
                SoakThreshold::RssGrowthKib => value >= 0.0,
                SoakThreshold::LatenessVsProbe | SoakThreshold::OverrunVsProbe => value >= 1.0,
            }
    }

    /// `value` if valid, else what it must be and what it was (the caller names where).
    pub fn check(self, value: f64) -> Result<f64, String> {
        if self.is_valid(value) {
            Ok(value)
        } else {
            Err(format!("{}, got {value}", self.expected()))
        }
    }

    /// The flag's help line: what it judges and where its value comes from, default included.
    pub fn help(self) -> String {
        let what = match self {
            SoakThreshold::LatenessP99Us => {
                "Fail when an interval's wake-up lateness p99 exceeds this (microseconds)"
            }
            SoakThreshold::OverrunRate => {
                "Fail when more than this fraction of ticks overrun their deadline"
            }
            SoakThreshold::RssGrowthKib => {
                "Fail when an agent process's resident memory grows more than this (KiB)"
            }
            SoakThreshold::LatenessVsProbe => {
                "Fail an interval whose worst agent's lateness p99 exceeds this many times the \
                 host probe's p99 on its core, plus one period"
            }
            SoakThreshold::OverrunVsProbe => {
                "A fleet that misses --max-overrun-rate is host-limited (not failed) while its \
                 overrun rate stays within this many times the host probe's beside it"
            }
        };
        format!(
            "{what} [default: [soak] {}, else {}]",
            self.key(),
            self.default_value()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_default_is_valid_and_the_bounds_hold() {
        for threshold in SoakThreshold::ALL {
            assert!(
                threshold.is_valid(threshold.default_value()),
                "{threshold:?}"
            );
            assert!(!threshold.is_valid(f64::NAN), "{threshold:?}");
            assert!(!threshold.is_valid(-1.0), "{threshold:?}");
            assert!(threshold.help().contains(threshold.key()));
        }
        assert!(!SoakThreshold::OverrunRate.is_valid(1.5));
        assert!(!SoakThreshold::LatenessP99Us.is_valid(0.0));
        assert!(SoakThreshold::RssGrowthKib.is_valid(0.0));
        assert!(!SoakThreshold::LatenessVsProbe.is_valid(0.9));
    }

    #[test]
    fn values_are_kept_by_threshold_and_checked_by_its_rule() {
        let given = |threshold| (threshold == SoakThreshold::OverrunRate).then_some(0.5);
        let values = ThresholdValues::from_fn(given);
        values.check().expect("valid");
        for threshold in SoakThreshold::ALL {
            assert_eq!(values.get(threshold), given(threshold), "{threshold:?}");
        }
        let (threshold, message) = ThresholdValues::from_fn(|_| Some(1.5))
            .check()
            .expect_err("1.5 is no overrun rate");
        assert_eq!(threshold, SoakThreshold::OverrunRate);
        assert!(message.contains("from 0 to 1, got 1.5"), "{message}");
    }
}
