//! The one merge of what a run is asked (its command line), what its scenario's `[soak]`
//! table says and the defaults, for the policies of a fleet run: restarts, the soak's
//! interval, and the real-time settings this machine permits. The defaults are written here
//! only; the command line's help reads them.

use std::time::Duration;

use ipc_types::RunMode;
use runtime::rt::{self, RealtimeSettings};
use scenario::{RestartKind, Scenario, SoakSettings};

use crate::supervise::RestartPolicy;

/// Restarts allowed per agent when neither the flags nor `[soak] max_restarts` say.
pub const DEFAULT_MAX_RESTARTS: u32 = 10;
/// The wait before the first restart when neither the flags nor `[soak] restart_backoff_s` say.
pub const DEFAULT_RESTART_BACKOFF: Duration = Duration::from_millis(500);
/// What a soak does with a failed agent when neither the flags nor `[soak] restart` say.
pub const DEFAULT_SOAK_RESTART: RestartKind = RestartKind::OnFailure;
/// A soak's interval when neither the flags nor `[soak] interval_s` say.
pub const DEFAULT_SOAK_INTERVAL: Duration = Duration::from_secs(10);

/// The restart policy of a run whose flags ask `kind` (and perhaps a number and a wait), the
/// scenario's `[soak]` filling what they leave open, then the defaults.
pub fn restart_policy(
    kind: RestartKind,
    max_restarts: Option<u32>,
    backoff: Option<Duration>,
    soak: &SoakSettings,
) -> RestartPolicy {
    match kind {
        RestartKind::Never => RestartPolicy::Never,
        RestartKind::OnFailure => RestartPolicy::OnFailure {
            max_restarts: max_restarts
                .or(soak.max_restarts)
                .unwrap_or(DEFAULT_MAX_RESTARTS),
            backoff: backoff
                .or(soak.restart_backoff_s.map(Duration::from_secs_f64))
                .unwrap_or(DEFAULT_RESTART_BACKOFF),
        },
    }
}

/// What a soak does with a failed agent: as asked, else `[soak] restart`, else the default.
pub fn soak_restart(asked: Option<RestartKind>, soak: &SoakSettings) -> RestartKind {
    asked.or(soak.restart).unwrap_or(DEFAULT_SOAK_RESTART)
}

/// A soak's interval: as asked, else `[soak] interval_s`, else the default.
pub fn soak_interval(asked: Option<Duration>, soak: &SoakSettings) -> Duration {
    asked
        .or(soak.interval_s.map(Duration::from_secs_f64))
        .unwrap_or(DEFAULT_SOAK_INTERVAL)
}

/// The shortest wall period a realtime fleet is started with: below it every agent's tick
/// overruns on any host this runtime flies on (a wake-up alone costs tens of microseconds).
pub const MIN_REALTIME_PERIOD: Duration = Duration::from_micros(100);

/// A realtime run whose wall period is shorter than [`MIN_REALTIME_PERIOD`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "{}: `loop_rate_hz` = {loop_rate_hz} at --time-scale {time_scale} is a wall period of \
     {period_us:.3} us; a realtime fleet keeps periods of {} us or more (lower the rate or \
     the time scale; simulate and lockstep take any rate)",
    scenario.display(), MIN_REALTIME_PERIOD.as_micros()
)]
pub struct PeriodTooShort {
    pub scenario: std::path::PathBuf,
    pub loop_rate_hz: f64,
    pub time_scale: f64,
    pub period_us: f64,
}

/// Refuses a realtime run of `scenario` at `time_scale` whose wall period no agent can keep.
pub fn check_realtime_period(scenario: &Scenario, time_scale: f64) -> Result<(), PeriodTooShort> {
    let period_s = scenario.dt_s() / time_scale;
    if period_s >= MIN_REALTIME_PERIOD.as_secs_f64() * (1.0 - 1e-9) {
        return Ok(());
    }
    Err(PeriodTooShort {
        scenario: scenario.source.clone(),
        loop_rate_hz: scenario.loop_rate_hz,
        time_scale,
        period_us: period_s * 1e6,
    })
}

/// How a run asks for the real-time settings (SCHED_FIFO for the agents, mlockall,
/// `/dev/cpu_dma_latency`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RealtimeAsk {
    /// Every setting, or refuse to start (`--rt`).
    Require,
    /// None (`--no-rt`).
    Refuse,
    /// Each setting this process may apply (root, or CAP_SYS_NICE, CAP_IPC_LOCK and the
    /// limits): the default.
    Permitted,
}

/// Why the real-time settings asked for cannot be had.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RealtimeError {
    #[error("--rt needs --mode realtime: a lockstep fleet keeps no clock")]
    Lockstep,
    #[error("--rt: not permitted here: {0} (drop --rt to fly with what is permitted)")]
    NotPermitted(String),
}

/// The real-time settings a fleet in `mode` flies with at SCHED_FIFO priority `priority`,
/// and the one line that says so (`None`: nothing to say). Lockstep keeps no clock, so it
/// takes none.
pub fn realtime_settings(
    ask: RealtimeAsk,
    priority: i32,
    mode: RunMode,
) -> Result<(RealtimeSettings, Option<String>), RealtimeError> {
    if mode == RunMode::Lockstep {
        if ask == RealtimeAsk::Require {
            return Err(RealtimeError::Lockstep);
        }
        return Ok((RealtimeSettings::default(), None));
    }
    if ask == RealtimeAsk::Refuse {
        return Ok((RealtimeSettings::default(), None));
    }
    let check = rt::realtime_permission(RealtimeSettings::all(priority));
    if ask == RealtimeAsk::Require && !check.refused.is_empty() {
        return Err(RealtimeError::NotPermitted(check.refused.join("; ")));
    }
    let line = if check.refused.is_empty() {
        format!(
            "real-time settings: {} (--no-rt to fly without)",
            check.permitted.describe()
        )
    } else {
        format!(
            "real-time settings: {}; not permitted here: {}",
            check.permitted.describe(),
            check.refused.join("; ")
        )
    };
    Ok((check.permitted, Some(line)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_flags_win_then_the_soak_table_then_the_defaults() {
        let table = SoakSettings {
            max_restarts: Some(3),
            restart_backoff_s: Some(2.0),
            interval_s: Some(30.0),
            restart: Some(RestartKind::Never),
            ..SoakSettings::default()
        };
        let none = SoakSettings::default();
        let on_failure = |max, backoff, soak: &SoakSettings| {
            restart_policy(RestartKind::OnFailure, max, backoff, soak)
        };
        assert_eq!(
            on_failure(Some(5), Some(Duration::from_secs(1)), &table),
            RestartPolicy::OnFailure {
                max_restarts: 5,
                backoff: Duration::from_secs(1)
            }
        );
        assert_eq!(
            on_failure(None, None, &table),
            RestartPolicy::OnFailure {
                max_restarts: 3,
                backoff: Duration::from_secs(2)
            }
        );
        assert_eq!(
            on_failure(None, None, &none),
            RestartPolicy::OnFailure {
                max_restarts: DEFAULT_MAX_RESTARTS,
                backoff: DEFAULT_RESTART_BACKOFF
            }
        );
        assert_eq!(
            restart_policy(RestartKind::Never, Some(5), None, &table),
            RestartPolicy::Never
        );
        assert_eq!(soak_restart(None, &table), RestartKind::Never);
        assert_eq!(soak_restart(None, &none), DEFAULT_SOAK_RESTART);
        assert_eq!(
            soak_restart(Some(RestartKind::OnFailure), &table),
            RestartKind::OnFailure
        );
        assert_eq!(soak_interval(None, &table), Duration::from_secs(30));
        assert_eq!(soak_interval(None, &none), DEFAULT_SOAK_INTERVAL);
    }

    #[test]
    fn lockstep_takes_no_real_time_settings_and_refuses_to_require_them() {
        assert_eq!(
            realtime_settings(RealtimeAsk::Require, 80, RunMode::Lockstep),
            Err(RealtimeError::Lockstep)
        );
        assert_eq!(
            realtime_settings(RealtimeAsk::Permitted, 80, RunMode::Lockstep),
            Ok((RealtimeSettings::default(), None))
        );
        assert_eq!(
            realtime_settings(RealtimeAsk::Refuse, 80, RunMode::Realtime),
            Ok((RealtimeSettings::default(), None))
        );
    }
}
