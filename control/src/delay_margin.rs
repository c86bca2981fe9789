//! How much network delay the consensus gains tolerate (the paper's open issue of network
//! delays, section 6): the delay at which the first closed-loop root reaches the stability
//! boundary, for the sampled loop at the scenario's rate and in continuous time.
//!
//! The delayed loop is x' = A0 x + A1 x(t - tau) (continuous) or x[k+1] = Phi0 x[k] +
//! Phi1 x[k - d] (sampled), with the delayed part of low rank, A1 = Gamma W. Its roots on the
//! boundary (s = j omega, or z = e^(j theta)) solve det(I - w W (M)^-1 Gamma) = 0 with
//! M = j omega I - A0 (or z I - Phi0) and w = e^(-j omega tau) (or z^-d): for each frequency,
//! 1 / w is an eigenvalue mu of W M^-1 Gamma, and a root crosses where |mu| = 1, at the delay
//! the phase of w gives. The loop without delay must be stable (Proposition 1 and the sampled
//! check); the first crossing is then the margin (the frequency-sweeping test of delay
//! systems, e.g. Gu, Kharitonov and Chen 2003, ch. 2).

use nalgebra::{Complex, DMatrix};

use crate::design::{rk4_held_input, ChannelModel, DesignReport};
use crate::network::DelayConvention;
use crate::topology::Topology;

/// Frequencies tried between the lowest and the Nyquist frequency (log-spaced), before each
/// crossing is bisected.
const SWEEP_POINTS: usize = 1500;
/// The lowest frequency swept, rad/s: a crossing below it needs a delay of hours.
const LOWEST_RAD_S: f64 = 1e-4;
/// The fleet's own margin is computed up to this size (the sweep is O(N^3) per frequency).
pub const MAX_AGENTS_FOR_MARGIN: usize = 32;

/// Where the first root reaches the stability boundary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crossing {
    /// The delay at which it does: seconds (continuous) or ticks (sampled), not rounded.
    pub delay: f64,
    /// Its frequency, rad/s.
    pub frequency_rad_s: f64,
}

/// A delayed linear loop: A0 (or Phi0) and the factors of its delayed part.
#[derive(Debug, Clone)]
pub struct DelayLoop {
    pub undelayed: DMatrix<Complex<f64>>,
    pub gamma: DMatrix<Complex<f64>>,
    pub w: DMatrix<Complex<f64>>,
}

/// Time base of a [`DelayLoop`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TimeBase {
    Continuous,
    /// Sampled at this step (the delay is in ticks).
    Sampled {
        dt_s: f64,
    },
}

impl DelayLoop {
    /// The eigenvalues mu of W M^-1 Gamma at `frequency_rad_s`.
    fn multipliers(&self, base: TimeBase, frequency_rad_s: f64) -> Option<Vec<Complex<f64>>> {
        let n = self.undelayed.nrows();
        let point = match base {
            TimeBase::Continuous => Complex::new(0.0, frequency_rad_s),
            TimeBase::Sampled { dt_s } => Complex::from_polar(1.0, frequency_rad_s * dt_s),
        };
        let m = DMatrix::<Complex<f64>>::identity(n, n) * point - &self.undelayed;
        let solved = m.lu().solve(&self.gamma)?;
        let small = &self.w * solved;
        let schur = small.try_schur(f64::EPSILON, crate::design::SCHUR_MAX_ITERATIONS)?;
        Some(schur.eigenvalues()?.iter().copied().collect())
    }

    fn outside(&self, base: TimeBase, frequency_rad_s: f64) -> Option<usize> {
        self.multipliers(base, frequency_rad_s)
            .map(|mus| mus.iter().filter(|mu| mu.norm() > 1.0).count())
    }

    /// The smallest delay at which a root is on the boundary; `None` when no root crosses at
    /// any swept frequency (the loop is stable for every delay the sweep can see).
    pub fn first_crossing(&self, base: TimeBase, nyquist_rad_s: f64) -> Option<Crossing> {
        let log_lo = LOWEST_RAD_S.ln();
        let log_hi = nyquist_rad_s.ln();
        let at = |i: usize| (log_lo + (log_hi - log_lo) * i as f64 / SWEEP_POINTS as f64).exp();
        let mut best: Option<Crossing> = None;
        let mut previous = (at(0), self.outside(base, at(0)));
        for i in 1..=SWEEP_POINTS {
            let omega = at(i).min(nyquist_rad_s * (1.0 - 1e-12));
            let count = self.outside(base, omega);
            if let (Some(before), Some(now)) = (previous.1, count) {
                if before != now {
                    if let Some(crossing) = self.refine(base, previous.0, omega, before) {
                        if best.is_none_or(|b| crossing.delay < b.delay) {
                            best = Some(crossing);
                        }
                    }
                }
            }
            previous = (omega, count);
        }
        best
    }

    /// Bisect the frequency at which the count of |mu| > 1 changes from `count_lo`, and read
    /// the delay off the multiplier on the unit circle there.
    fn refine(
        &self,
        base: TimeBase,
        mut lo: f64,
        mut hi: f64,
        count_lo: usize,
    ) -> Option<Crossing> {
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if self.outside(base, mid)? == count_lo {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let omega = 0.5 * (lo + hi);
        let multipliers = self.multipliers(base, omega)?;
        let closest = multipliers
            .iter()
            .map(|mu| (mu.norm() - 1.0).abs())
            .fold(f64::INFINITY, f64::min);
        // On a bipartite graph (a path, say) the multipliers come in pairs mu, -mu that reach
        // the circle together: both are roots, and the smaller delay is the margin.
        // w = 1 / mu = e^(-j phase): the delay is phase / frequency (per tick when sampled).
        let delay = multipliers
            .iter()
            .filter(|mu| (mu.norm() - 1.0).abs() <= closest + 1e-6)
            .map(|mu| {
                let phase = mu.arg().rem_euclid(std::f64::consts::TAU);
                match base {
                    TimeBase::Continuous => phase / omega,
                    TimeBase::Sampled { dt_s } => phase / (omega * dt_s),
                }
            })
            .fold(f64::INFINITY, f64::min);
        Some(Crossing {
            delay,
            frequency_rad_s: omega,
        })
    }
}

/// The delay margins of one set of gains on one graph, under one convention.
#[derive(Debug, Clone, PartialEq)]
pub struct DelayMargin {
    pub convention: DelayConvention,
    /// The largest whole number of ticks of delay on every link for which the sampled loop is
    /// still stable, and the frequency of the root that crosses one tick later; `None`: no
    /// crossing found (or more agents than [`MAX_AGENTS_FOR_MARGIN`]).
    pub sampled_ticks: Option<u64>,
    pub sampled_crossing: Option<Crossing>,
    /// The continuous-time margin in seconds, from the characteristic equation with
    /// e^(-s tau).
    pub continuous: Option<Crossing>,
    /// The eigenvalue of H whose mode has the smallest continuous margin when every term of
    /// H is delayed (the modes then decouple), and that margin.
    pub limiting_mode: Option<(Complex<f64>, Crossing)>,
}

/// The fleet's delayed loop on one channel: per agent the state [x_i; xi_i], the law of eq.
/// 20-21 with each neighbour term delayed as `convention` says, the leader's own terms not.
fn fleet_loop(
    topology: &Topology,
    model: &ChannelModel,
    report: &DesignReport,
    convention: DelayConvention,
    base: TimeBase,
) -> DelayLoop {
    let agents = topology.agent_count();
    let n = model.order();
    let per_agent = n + 1;
    let (own, coupling_gamma) = agent_blocks(model, report, base);
    // Undelayed and delayed agent-to-agent weights: M0 x(t) + M1 x(t - tau).
    let mut m0 = DMatrix::<f64>::zeros(agents, agents);
    let mut m1 = DMatrix::<f64>::zeros(agents, agents);
    m0[(topology.leader(), topology.leader())] = 1.0;
    for i in 0..agents {
        for &j in topology.hears(i) {
            match convention {
                DelayConvention::Relative => {
                    m1[(i, i)] += 1.0;
                    m1[(i, j)] -= 1.0;
                }
                DelayConvention::Neighbour => {
                    m0[(i, i)] += 1.0;
                    m1[(i, j)] -= 1.0;
                }
            }
        }
    }
    let w_agent = coupling_rows(model, report);
    let size = agents * per_agent;
    let mut undelayed = DMatrix::<Complex<f64>>::zeros(size, size);
    let mut gamma = DMatrix::<Complex<f64>>::zeros(size, 2 * agents);
    let mut w = DMatrix::<Complex<f64>>::zeros(2 * agents, size);
    let coupling = &coupling_gamma * &w_agent;
    for i in 0..agents {
        for r in 0..per_agent {
            for c in 0..per_agent {
                undelayed[(i * per_agent + r, i * per_agent + c)] += own[(r, c)];
            }
            for q in 0..2 {
                gamma[(i * per_agent + r, 2 * i + q)] = Complex::new(coupling_gamma[(r, q)], 0.0);
            }
        }
        for j in 0..agents {
            for r in 0..per_agent {
                for c in 0..per_agent {
                    undelayed[(i * per_agent + r, j * per_agent + c)] -=
                        Complex::new(m0[(i, j)] * coupling[(r, c)], 0.0);
                }
            }
            for q in 0..2 {
                for c in 0..per_agent {
                    w[(2 * i + q, j * per_agent + c)] =
                        Complex::new(-m1[(i, j)] * w_agent[(q, c)], 0.0);
                }
            }
        }
    }
    DelayLoop {
        undelayed,
        gamma,
        w,
    }
}

/// One agent's own block [A, B F; 0, 0] (continuous) or [A_d, gamma F; 0, 1] (sampled,
/// RK4 for the plant and forward Euler for xi, as the agents fly), and the input columns
/// [B, 0; 0, 1] (scaled by the step when sampled) through which the coupling enters.
fn agent_blocks(
    model: &ChannelModel,
    report: &DesignReport,
    base: TimeBase,
) -> (DMatrix<Complex<f64>>, DMatrix<f64>) {
    let n = model.order();
    let (a, b, xi_step) = match base {
        TimeBase::Continuous => (model.a.clone(), model.b.clone(), 1.0),
        TimeBase::Sampled { dt_s } => {
            let (a_d, gamma) = rk4_held_input(model, dt_s);
            (a_d, gamma, dt_s)
        }
    };
    let mut own = DMatrix::<Complex<f64>>::zeros(n + 1, n + 1);
    let mut inputs = DMatrix::<f64>::zeros(n + 1, 2);
    for r in 0..n {
        for c in 0..n {
            own[(r, c)] = Complex::new(a[(r, c)], 0.0);
        }
        own[(r, n)] = Complex::new(report.f * b[r], 0.0);
        inputs[(r, 0)] = b[r];
    }
    if let TimeBase::Sampled { .. } = base {
        own[(n, n)] = Complex::new(1.0, 0.0);
    }
    inputs[(n, 1)] = xi_step;
    (own, inputs)
}

/// What of a neighbour's state enters the law: K x (into v) and C x (into xi').
fn coupling_rows(model: &ChannelModel, report: &DesignReport) -> DMatrix<f64> {
    let n = model.order();
    let mut rows = DMatrix::<f64>::zeros(2, n + 1);
    for c in 0..n {
        rows[(0, c)] = report.k[c];
        rows[(1, c)] = model.c[c];
    }
    rows
}

/// One mode of H with every term delayed: [x; xi]' = own [x; xi] - lambda G [x; xi](t - tau).
fn mode_loop(model: &ChannelModel, report: &DesignReport, eigenvalue: Complex<f64>) -> DelayLoop {
    let (own, inputs) = agent_blocks(model, report, TimeBase::Continuous);
    let rows = coupling_rows(model, report);
    let to_c = |m: &DMatrix<f64>| m.map(|x| Complex::new(x, 0.0));
    DelayLoop {
        undelayed: own,
        gamma: to_c(&inputs),
        w: to_c(&rows) * (-eigenvalue),
    }
}

/// The delay margins `coordinator design` reports for `report`'s gains on `topology` at
/// `dt_s`.
pub fn delay_margin(
    topology: &Topology,
    model: &ChannelModel,
    report: &DesignReport,
    convention: DelayConvention,
    dt_s: f64,
) -> DelayMargin {
    let nyquist_rad_s = std::f64::consts::PI / dt_s;
    let small_enough = topology.agent_count() <= MAX_AGENTS_FOR_MARGIN;
    let sampled = TimeBase::Sampled { dt_s };
    let sampled_crossing = small_enough
        .then(|| fleet_loop(topology, model, report, convention, sampled))
        .and_then(|lp| lp.first_crossing(sampled, nyquist_rad_s));
    let continuous = small_enough
        .then(|| fleet_loop(topology, model, report, convention, TimeBase::Continuous))
        .and_then(|lp| lp.first_crossing(TimeBase::Continuous, nyquist_rad_s));
    let limiting_mode = report
        .modes
        .iter()
        .filter_map(|mode| {
            mode_loop(model, report, mode.eigenvalue)
                .first_crossing(TimeBase::Continuous, nyquist_rad_s)
                .map(|c| (mode.eigenvalue, c))
        })
        .min_by(|a, b| a.1.delay.total_cmp(&b.1.delay));
    DelayMargin {
        convention,
        // Stable for every whole delay below the first crossing.
        sampled_ticks: sampled_crossing.map(|c| (c.delay.ceil() as u64).saturating_sub(1)),
        sampled_crossing,
        continuous,
        limiting_mode,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::design::analyse;
    use crate::topology::Preset;
    use nalgebra::RowDVector;

    /// x' = -H x(t - tau) for single integrators: stable exactly while tau < pi / (2
    /// lambda_max(H)) for a symmetric H (the first-order consensus bound).
    #[test]
    fn single_integrator_bound_is_pi_over_two_lambda_max() {
        let topology = Topology::from_preset(Preset::Path, 5, true);
        let h = crate::design::cooperative_leader_matrix(&topology);
        let lambda_max = h.clone().symmetric_eigen().eigenvalues.max();
        let to_c = |m: &DMatrix<f64>| m.map(|x| Complex::new(x, 0.0));
        let lp = DelayLoop {
            undelayed: DMatrix::zeros(5, 5),
            gamma: to_c(&DMatrix::identity(5, 5)),
            w: to_c(&(-h)),
        };
        let crossing = lp
            .first_crossing(TimeBase::Continuous, 1e4)
            .expect("a crossing");
        let expected = std::f64::consts::PI / (2.0 * lambda_max);
        assert!(
            (crossing.delay - expected).abs() < 1e-6 * expected,
            "{} vs {expected}",
            crossing.delay
        );
        assert!((crossing.frequency_rad_s - lambda_max).abs() < 1e-6);
    }

    /// The sampled single integrator x[k+1] = x[k] - a dt x[k - d] loses stability at the
    /// known d: the roots of z^(d+1) - z^d + a dt = 0 reach |z| = 1 where
    /// a dt = 2 sin(pi / (2 (2 d + 1))).
    #[test]
    fn sampled_scalar_margin_matches_the_closed_form() {
        let d = 7.0_f64;
        let a_dt = 2.0 * (std::f64::consts::PI / (2.0 * (2.0 * d + 1.0))).sin();
        let dt_s = 0.01;
        let one = |x: f64| DMatrix::from_element(1, 1, Complex::new(x, 0.0));
        let lp = DelayLoop {
            undelayed: one(1.0),
            gamma: one(1.0),
            w: one(-a_dt),
        };
        let crossing = lp
            .first_crossing(TimeBase::Sampled { dt_s }, std::f64::consts::PI / dt_s)
            .expect("a crossing");
        assert!((crossing.delay - d).abs() < 1e-6, "{}", crossing.delay);
    }

    fn paper_report(cooperative: bool) -> (Topology, DesignReport) {
        let topology = Topology::from_preset(Preset::Path, 5, cooperative);
        let model = ChannelModel::double_integrator();
        let k = RowDVector::from_row_slice(&[2.0, 2.0]);
        let report = analyse(&topology, &model, &k, 0.01).expect("paper design");
        (topology, report)
    }

    /// The spectral radius of the fleet's sampled loop lifted with a buffer of `d` past
    /// states: the brute-force answer the frequency sweep must agree with.
    pub(super) fn lifted_spectral_radius(
        convention: DelayConvention,
        topology: &Topology,
        report: &DesignReport,
        d: usize,
        dt_s: f64,
    ) -> f64 {
        let model = ChannelModel::double_integrator();
        let base = TimeBase::Sampled { dt_s };
        let lp = fleet_loop(topology, &model, report, convention, base);
        let phi0 = lp.undelayed.map(|c| c.re);
        let phi1 = (&lp.gamma * &lp.w).map(|c| c.re);
        let size = phi0.nrows();
        let mut lifted = DMatrix::<f64>::zeros(size * (d + 1), size * (d + 1));
        // Block 0 is x[k], block b is x[k - b].
        for r in 0..size {
            for c in 0..size {
                lifted[(r, c)] += phi0[(r, c)];
                lifted[(r, d * size + c)] += phi1[(r, c)];
            }
        }
        for b in 1..=d {
            for r in 0..size {
                lifted[(b * size + r, (b - 1) * size + r)] = 1.0;
            }
        }
        crate::design::eigenvalues(&lifted)
            .iter()
            .map(|z| z.norm())
            .fold(0.0, f64::max)
    }

    /// For both conventions (at a step that keeps the lifted matrix small): stable with the
    /// reported number of ticks, unstable one tick more, and near the continuous margin.
    #[test]
    fn paper_gains_brute_force_agrees_with_the_sampled_margin() {
        let (topology, report) = paper_report(true);
        for (convention, dt_s) in [
            (DelayConvention::Relative, 0.01),
            (DelayConvention::Neighbour, 0.05),
        ] {
            let model = ChannelModel::double_integrator();
            let margin = delay_margin(&topology, &model, &report, convention, dt_s);
            let ticks = margin.sampled_ticks.expect("a margin") as usize;
            assert!(ticks > 2, "{margin:?}");
            let continuous = margin.continuous.expect("continuous").delay;
            assert!(
                (ticks as f64 * dt_s - continuous).abs() < 0.2 * continuous,
                "{convention:?}: {ticks} ticks of {dt_s} s vs {continuous} s"
            );
            let at_margin = lifted_spectral_radius(convention, &topology, &report, ticks, dt_s);
            let past_it = lifted_spectral_radius(convention, &topology, &report, ticks + 1, dt_s);
            assert!(
                at_margin < 1.0,
                "{convention:?}: stable at the margin: {at_margin}"
            );
            assert!(
                past_it > 1.0,
                "{convention:?}: unstable one tick past: {past_it}"
            );
        }
    }

    /// A star whose leader hears nobody: every eigenvalue of H is 1 and the delayed loop's
    /// matrix is defective, on which an unbounded Schur iteration cycled for ever. Followers
    /// that only hear the leader late are stable at any delay (nothing feeds back through the
    /// delay) when they compare their own state now.
    #[test]
    fn a_star_whose_leader_hears_nobody_has_its_margins_computed() {
        let topology = Topology::from_preset(Preset::Star, 5, false);
        let model = ChannelModel::double_integrator();
        let k = RowDVector::from_row_slice(&[3.52, 3.0]);
        let report = analyse(&topology, &model, &k, 1.248).expect("stable");
        let dt_s = 0.001;
        let relative = delay_margin(&topology, &model, &report, DelayConvention::Relative, dt_s);
        let ticks = relative.sampled_ticks.expect("a margin");
        assert!((300..500).contains(&ticks), "{relative:?}");
        let neighbour = delay_margin(&topology, &model, &report, DelayConvention::Neighbour, dt_s);
        assert_eq!(neighbour.sampled_ticks, None, "{neighbour:?}");
    }
}
