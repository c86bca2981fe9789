//! Design and analysis of the consensus tracking law: the cooperative-leader matrix H (eq.
//! 18-19), Lemma 2's spanning-tree condition, the stability certificate of Proposition 1
//! (eq. 24-27) and gains by pole placement (eq. 28). The Li et al. 2013 benchmark's feedback
//! gain comes from a Riccati equation here too.
//!
//! It lives beside the law it designs because an agent process turns a scenario's desired
//! poles into the gains it flies with, and `coordinator design` reports the same computation.

use nalgebra::{Complex, DMatrix, DVector, RowDVector};

use crate::topology::Topology;

/// One single-input single-output linear channel x' = A x + B v, y = C x (eq. 16).
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelModel {
    pub a: DMatrix<f64>,
    pub b: DVector<f64>,
    pub c: RowDVector<f64>,
}

impl ChannelModel {
    /// The quadrotor's channels after feedback linearization (eq. 29-32).
    pub fn double_integrator() -> Self {
        Self {
            a: DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]),
            b: DVector::from_column_slice(&[0.0, 1.0]),
            c: RowDVector::from_row_slice(&[1.0, 0.0]),
        }
    }

    pub fn order(&self) -> usize {
        self.a.nrows()
    }
}

/// Why a design was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    #[error(
        "the reference cannot reach agent(s) {}: the graph has no spanning tree rooted at the \
         reference (Lemma 2)",
        agent_list(.unreachable)
    )]
    NoSpanningTree { unreachable: Vec<usize> },
    #[error(
        "unstable design (Proposition 1): for eigenvalue {} of H the closed-loop pole {} has \
         Re >= 0",
        complex_text(.eigenvalue),
        complex_text(.pole)
    )]
    Unstable {
        eigenvalue: Complex<f64>,
        pole: Complex<f64>,
    },
    #[error(
        "the sampled closed loop is unstable at {rate_hz} Hz (Proposition 1 holds in continuous \
         time): for eigenvalue {} of H the tick-to-tick multiplier {} has |z| = {:.3} >= 1; the \
         mode's fastest closed-loop pole {} needs a much shorter step than 1/{rate_hz} s: raise \
         loop_rate_hz or choose slower poles",
        complex_text(.eigenvalue),
        complex_text(.multiplier),
        .multiplier.norm(),
        complex_text(.fastest_pole)
    )]
    SampledUnstable {
        eigenvalue: Complex<f64>,
        multiplier: Complex<f64>,
        fastest_pole: Complex<f64>,
        rate_hz: f64,
    },
    #[error("pole placement needs {expected} poles for this channel, got {given}")]
    WrongPoleCount { expected: usize, given: usize },
    #[error("the desired poles must come in complex-conjugate pairs")]
    PolesNotConjugate,
    #[error("min Re(lambda(H)) = {0} is not positive: the gains cannot be placed")]
    NonPositiveEigenvalue(f64),
    #[error("the augmented channel is not controllable: its poles cannot be placed")]
    NotControllable,
}

/// Agent numbers as written in files: indices plus one.
pub fn agent_list(indices: &[usize]) -> String {
    let numbers: Vec<String> = indices.iter().map(|i| (i + 1).to_string()).collect();
    numbers.join(", ")
}

/// Agent ids (from 1, ascending) for people: runs of consecutive ids as ranges (`1-3,7`).
pub fn agent_ranges(agents: &[usize]) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut index = 0;
    while index < agents.len() {
        let start = agents[index];
        let mut end = start;
        while index + 1 < agents.len() && agents[index + 1] == end + 1 {
            index += 1;
            end = agents[index];
        }
        parts.push(if end > start {
            format!("{start}-{end}")
        } else {
            start.to_string()
        });
        index += 1;
    }
    parts.join(",")
}

pub fn complex_text(z: &Complex<f64>) -> String {
    if z.im.abs() < 1e-12 {
        format!("{:.4}", z.re)
    } else {
        format!(
            "{:.4} {} {:.4}i",
            z.re,
            if z.im < 0.0 { '-' } else { '+' },
            z.im.abs()
        )
    }
}

/// Eq. 18-19: H = L + Q, L the Laplacian (row i counts the agents i hears, -1 for each of
/// them), Q = diag(q) connecting the reference to the leader; over the agents still in the
/// fleet (rows and columns in agent order, agents that left omitted).
pub fn cooperative_leader_matrix(topology: &Topology) -> DMatrix<f64> {
    let present = topology.present();
    let n = present.len();
    let row = |agent: usize| present.iter().position(|&p| p == agent);
    let mut h = DMatrix::zeros(n, n);
    for (r, &i) in present.iter().enumerate() {
        for &j in topology.hears(i) {
            if let Some(c) = row(j) {
                h[(r, c)] -= 1.0;
                h[(r, r)] += 1.0;
            }
        }
    }
    if let Some(leader) = row(topology.leader()) {
        h[(leader, leader)] += 1.0;
    }
    h
}

/// Eigenvalues of a real matrix, complex in general (the graph may be directed), sorted by
/// real then imaginary part.
/// Bounded in time whatever the matrix: nalgebra's own `complex_eigenvalues` iterates without
/// bound, and the H of a 256-agent complete graph (one eigenvalue repeated 255 times) made it
/// cycle for ever.
pub fn eigenvalues(matrix: &DMatrix<f64>) -> Vec<Complex<f64>> {
    let mut values: Vec<Complex<f64>> = if is_symmetric(matrix) {
        // The symmetric QR iteration (an undirected graph's H) always converges.
        matrix
            .clone()
            .symmetric_eigenvalues()
            .iter()
            .map(|&re| Complex::new(re, 0.0))
            .collect()
    } else {
        general_eigenvalues(matrix)
    };
    sort_complex(&mut values);
    values
}

fn is_symmetric(matrix: &DMatrix<f64>) -> bool {
    matrix.is_square()
        && (0..matrix.nrows()).all(|r| (0..r).all(|c| matrix[(r, c)] == matrix[(c, r)]))
}

/// Real Schur form, bounded; else the complex Schur form of the matrix moved off the real axis
/// (an exact shift of every eigenvalue by the same imaginary amount, which breaks the conjugate
/// symmetry that stalls the real iteration); NaN where both give up, which every check treats
/// as unstable.
fn general_eigenvalues(matrix: &DMatrix<f64>) -> Vec<Complex<f64>> {
    if let Some(schur) = matrix.clone().try_schur(f64::EPSILON, SCHUR_MAX_ITERATIONS) {
        return schur.complex_eigenvalues().iter().copied().collect();
    }
    let n = matrix.nrows();
    let shift = Complex::new(0.0, 1.0 + matrix.norm());
    let shifted = matrix.map(|x| Complex::new(x, 0.0)) + DMatrix::identity(n, n) * shift;
    match shifted
        .try_schur(f64::EPSILON, SCHUR_MAX_ITERATIONS)
        .and_then(|schur| schur.eigenvalues())
    {
        Some(values) => values.iter().map(|z| z - shift).collect(),
        None => vec![Complex::new(f64::NAN, f64::NAN); n],
    }
}

fn sort_complex(values: &mut [Complex<f64>]) {
    values.sort_by(|a, b| a.re.total_cmp(&b.re).then(a.im.total_cmp(&b.im)));
}

/// Eq. 27: the closed-loop matrix of one mode, [A - lambda B K, F B; -lambda C, 0].
pub fn mode_matrix(
    model: &ChannelModel,
    k: &RowDVector<f64>,
    f: f64,
    lambda: Complex<f64>,
) -> DMatrix<Complex<f64>> {
    let n = model.order();
    let to_c = |x: f64| Complex::new(x, 0.0);
    let bk = &model.b * k;
    let mut m = DMatrix::from_element(n + 1, n + 1, Complex::new(0.0, 0.0));
    for r in 0..n {
        for c in 0..n {
            m[(r, c)] = to_c(model.a[(r, c)]) - lambda * bk[(r, c)];
        }
        m[(r, n)] = to_c(f * model.b[r]);
        m[(n, r)] = -lambda * model.c[r];
    }
    m
}

/// One tick of x' = A x + B v with v held over the tick, as RK4 integrates it (for a linear
/// plant, the 4th-order Taylor series of the exact step): x[k+1] = A_d x[k] + gamma v[k].
pub fn rk4_held_input(model: &ChannelModel, dt_s: f64) -> (DMatrix<f64>, DVector<f64>) {
    let n = model.order();
    let identity = DMatrix::<f64>::identity(n, n);
    let ah = &model.a * dt_s;
    let ah2 = &ah * &ah;
    let ah3 = &ah2 * &ah;
    let ah4 = &ah3 * &ah;
    let a_d = &identity + &ah + &ah2 / 2.0 + &ah3 / 6.0 + &ah4 / 24.0;
    let gamma = (&identity + &ah / 2.0 + &ah2 / 6.0 + &ah3 / 24.0) * &model.b * dt_s;
    (a_d, gamma)
}

/// The mode of eq. 27 as the fleet runs it, one tick of `dt_s` at a time: the input is computed
/// from the states at the start of the tick and held over it, the plant is integrated with RK4
/// (for a linear plant with a held input, the 4th-order Taylor series of the exact step; exact
/// for the double integrator) and xi with forward Euler. Returns the matrix that maps one tick's
/// [x; xi] to the next's.
pub fn sampled_mode_matrix(
    model: &ChannelModel,
    k: &RowDVector<f64>,
    f: f64,
    lambda: Complex<f64>,
    dt_s: f64,
) -> DMatrix<Complex<f64>> {
    let n = model.order();
    let (a_d, gamma) = rk4_held_input(model, dt_s);
    let to_c = |x: f64| Complex::new(x, 0.0);
    let mut m = DMatrix::from_element(n + 1, n + 1, Complex::new(0.0, 0.0));
    for r in 0..n {
        for c in 0..n {
            m[(r, c)] = to_c(a_d[(r, c)]) - lambda * gamma[r] * k[c];
        }
        m[(r, n)] = to_c(f * gamma[r]);
        m[(n, r)] = -lambda * model.c[r] * dt_s;
    }
    m[(n, n)] = Complex::new(1.0, 0.0);
    m
}

/// The tick-to-tick multiplier of largest modulus of one mode sampled at `dt_s` (the spectral
/// radius of [`sampled_mode_matrix`]): the mode decays from tick to tick when its modulus is
/// below 1.
pub fn largest_multiplier(
    model: &ChannelModel,
    k: &RowDVector<f64>,
    f: f64,
    lambda: Complex<f64>,
    dt_s: f64,
) -> Complex<f64> {
    let matrix = sampled_mode_matrix(model, k, f, lambda, dt_s);
    largest_by_modulus(complex_matrix_eigenvalues(&matrix))
}

/// The value of largest modulus (zero for none).
fn largest_by_modulus(values: impl IntoIterator<Item = Complex<f64>>) -> Complex<f64> {
    values.into_iter().fold(Complex::new(0.0, 0.0), |a, b| {
        // A NaN (a value that did not converge) wins, so that no check passes on it.
        if b.norm().is_nan() || b.norm() > a.norm() {
            b
        } else {
            a
        }
    })
}

/// Proposition 1's condition on one closed-loop pole: it must lie in the open left half-plane.
pub fn pole_is_unstable(pole: &Complex<f64>) -> bool {
    pole.re >= 0.0 || pole.re.is_nan()
}

/// The sampled loop's condition on one mode's largest tick-to-tick multiplier: below 1.
pub fn multiplier_grows(multiplier: &Complex<f64>) -> bool {
    multiplier.norm() >= 1.0 || multiplier.norm().is_nan()
}

/// The sampled loop at `dt_s`: refuse gains whose modes are stable in continuous time
/// (Proposition 1) but grow from tick to tick, as a pole far beyond 1/dt does.
pub fn check_sampled(
    report: &DesignReport,
    model: &ChannelModel,
    dt_s: f64,
) -> Result<(), DesignError> {
    for mode in &report.modes {
        let multiplier = largest_multiplier(model, &report.k, report.f, mode.eigenvalue, dt_s);
        if multiplier_grows(&multiplier) {
            let fastest_pole = largest_by_modulus(mode.poles.iter().copied());
            return Err(DesignError::SampledUnstable {
                eigenvalue: mode.eigenvalue,
                multiplier,
                fastest_pole,
                rate_hz: 1.0 / dt_s,
            });
        }
    }
    Ok(())
}

/// A design refused, with everything computed up to the refusal, so that a report can show H,
/// its eigenvalues and the poles with the bad ones marked instead of a bare error.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{reason}")]
pub struct RefusedDesign {
    pub reason: DesignError,
    pub report: DesignReport,
    /// The loop's tick the sampled loop was checked at.
    pub dt_s: f64,
}

/// Every check a flown design must pass, in order: Lemma 2's spanning tree, Proposition 1
/// (eq. 24-27) and the sampled loop at the fleet's tick. A refusal keeps the report.
/// `spectrum` is the graph's own ([`Spectrum::of`] `topology`).
pub fn certify(
    topology: &Topology,
    spectrum: &Spectrum,
    model: &ChannelModel,
    k: &RowDVector<f64>,
    f: f64,
    dt_s: f64,
) -> Result<DesignReport, Box<RefusedDesign>> {
    let report = survey(spectrum, model, k, f);
    let verdict = check_spanning_tree(topology)
        .and_then(|()| check_stable(&report))
        .and_then(|()| check_sampled(&report, model, dt_s));
    match verdict {
        Ok(()) => Ok(report),
        Err(reason) => Err(Box::new(RefusedDesign {
            reason,
            report,
            dt_s,
        })),
    }
}

/// Iterations a complex Schur decomposition may take before it is given up. nalgebra's own
/// `schur()` iterates without bound, and a defective matrix (the W M^-1 Gamma of a star whose
/// leader hears nobody, every eigenvalue of H at 1) made it cycle for ever.
pub const SCHUR_MAX_ITERATIONS: usize = 10_000;

/// Eigenvalues of a complex square matrix.
fn complex_matrix_eigenvalues(m: &DMatrix<Complex<f64>>) -> Vec<Complex<f64>> {
    // The complex Schur form is triangular, so this succeeds; the real embedding
    // [Re -Im; Im Re] (whose spectrum is the eigenvalues and their conjugates) is the fallback.
    let schur = m.clone().try_schur(f64::EPSILON, SCHUR_MAX_ITERATIONS);
    if let Some(values) = schur.and_then(|s| s.eigenvalues()) {
        let mut values: Vec<_> = values.iter().copied().collect();
        sort_complex(&mut values);
        return values;
    }
    let n = m.nrows();
    let mut real = DMatrix::zeros(2 * n, 2 * n);
    for r in 0..n {
        for c in 0..n {
            real[(r, c)] = m[(r, c)].re;
            real[(r, c + n)] = -m[(r, c)].im;
            real[(r + n, c)] = m[(r, c)].im;
            real[(r + n, c + n)] = m[(r, c)].re;
        }
    }
    eigenvalues(&real)
}

/// H (eq. 18-19) of one graph and its eigenvalues, decomposed once: the gains placed at its
/// min Re (eq. 28) and every check of Proposition 1 on that graph read the same one. At 256
/// agents the decomposition was most of what loading a scenario cost, and each agent loads it.
#[derive(Debug, Clone, PartialEq)]
pub struct Spectrum {
    pub h: DMatrix<f64>,
    pub eigenvalues: Vec<Complex<f64>>,
    pub min_re_eigenvalue: f64,
}

impl Spectrum {
    pub fn of(topology: &Topology) -> Spectrum {
        let h = cooperative_leader_matrix(topology);
        let eigenvalues = eigenvalues(&h);
        let min_re_eigenvalue = min_real_part(&eigenvalues);
        Spectrum {
            h,
            eigenvalues,
            min_re_eigenvalue,
        }
    }
}

/// The closed-loop poles belonging to one eigenvalue of H.
#[derive(Debug, Clone, PartialEq)]
pub struct ModePoles {
    pub eigenvalue: Complex<f64>,
    pub poles: Vec<Complex<f64>>,
}

/// Everything `coordinator design` reports about one set of gains on one graph.
#[derive(Debug, Clone, PartialEq)]
pub struct DesignReport {
    pub h: DMatrix<f64>,
    pub eigenvalues: Vec<Complex<f64>>,
    pub min_re_eigenvalue: f64,
    pub k: RowDVector<f64>,
    pub f: f64,
    pub modes: Vec<ModePoles>,
}

impl DesignReport {
    /// The graph's H and eigenvalues this report was made on.
    pub fn spectrum(&self) -> Spectrum {
        Spectrum {
            h: self.h.clone(),
            eigenvalues: self.eigenvalues.clone(),
            min_re_eigenvalue: self.min_re_eigenvalue,
        }
    }

    /// Every closed-loop pole, over all modes.
    pub fn poles(&self) -> impl Iterator<Item = Complex<f64>> + '_ {
        self.modes.iter().flat_map(|m| m.poles.iter().copied())
    }

    /// The 2 % settling time the poles predict, 4 / |Re| of the slowest (the usual estimate
    /// for a dominant pole; `None` if a pole is not in the left half-plane).
    pub fn settling_time_s(&self) -> Option<f64> {
        let slowest = self.poles().map(|p| p.re).reduce(f64::max)?;
        (slowest < 0.0).then(|| 4.0 / -slowest)
    }
}

/// Lemma 2: refuse a graph whose agents the reference cannot all reach.
pub fn check_spanning_tree(topology: &Topology) -> Result<(), DesignError> {
    let unreachable = topology.unreachable_from_reference();
    if unreachable.is_empty() {
        Ok(())
    } else {
        Err(DesignError::NoSpanningTree { unreachable })
    }
}

/// Proposition 1 (eq. 24-27): the closed-loop poles of every mode, refusing a design with a
/// pole that is not in the open left half-plane.
pub fn analyse(
    topology: &Topology,
    model: &ChannelModel,
    k: &RowDVector<f64>,
    f: f64,
) -> Result<DesignReport, DesignError> {
    check_spanning_tree(topology)?;
    let report = survey(&Spectrum::of(topology), model, k, f);
    check_stable(&report)?;
    Ok(report)
}

/// H, its eigenvalues and the closed-loop poles of every mode (eq. 27), whether or not they
/// pass: what [`analyse`] checks and a refused design shows.
pub fn survey(
    spectrum: &Spectrum,
    model: &ChannelModel,
    k: &RowDVector<f64>,
    f: f64,
) -> DesignReport {
    let modes = spectrum
        .eigenvalues
        .iter()
        .map(|&eigenvalue| ModePoles {
            eigenvalue,
            poles: complex_matrix_eigenvalues(&mode_matrix(model, k, f, eigenvalue)),
        })
        .collect();
    DesignReport {
        h: spectrum.h.clone(),
        eigenvalues: spectrum.eigenvalues.clone(),
        min_re_eigenvalue: spectrum.min_re_eigenvalue,
        k: k.clone(),
        f,
        modes,
    }
}

/// Proposition 1: every closed-loop pole of every mode has Re < 0.
pub fn check_stable(report: &DesignReport) -> Result<(), DesignError> {
    for mode in &report.modes {
        if let Some(&pole) = mode.poles.iter().find(|p| pole_is_unstable(p)) {
            return Err(DesignError::Unstable {
                eigenvalue: mode.eigenvalue,
                pole,
            });
        }
    }
    Ok(())
}

/// NaN when any value is NaN (an eigenvalue that did not converge), so that no check passes
/// on it.
pub fn min_real_part(values: &[Complex<f64>]) -> f64 {
    values
        .iter()
        .map(|z| z.re)
        .fold(f64::INFINITY, |lowest, re| {
            if lowest.is_nan() || re.is_nan() {
                f64::NAN
            } else {
                lowest.min(re)
            }
        })
}

/// Eq. 28 (with the sign of the lower-left block corrected to -min Re(lambda) C): the gains K
/// and F that give the mode at lambda = `min_re_eigenvalue` the desired `poles`.
///
/// The mode matrix is [A, 0; -lambda C, 0] - [B; 0] [lambda K, -F], so Ackermann's formula on
/// that augmented pair gives [lambda K, -F] directly.
pub fn place_poles(
    model: &ChannelModel,
    min_re_eigenvalue: f64,
    poles: &[Complex<f64>],
) -> Result<(RowDVector<f64>, f64), DesignError> {
    let n = model.order();
    if poles.len() != n + 1 {
        return Err(DesignError::WrongPoleCount {
            expected: n + 1,
            given: poles.len(),
        });
    }
    if min_re_eigenvalue <= 0.0 {
        return Err(DesignError::NonPositiveEigenvalue(min_re_eigenvalue));
    }
    let lambda = min_re_eigenvalue;
    let mut augmented_a = DMatrix::zeros(n + 1, n + 1);
    augmented_a.view_mut((0, 0), (n, n)).copy_from(&model.a);
    for c in 0..n {
        augmented_a[(n, c)] = -lambda * model.c[c];
    }
    let mut augmented_b = DVector::zeros(n + 1);
    augmented_b.rows_mut(0, n).copy_from(&model.b);

    let coefficients = real_polynomial(poles)?;
    // phi(A) = A^{n+1} + c_n A^n + ... + c_0 I, coefficients highest power first.
    let mut phi = DMatrix::zeros(n + 1, n + 1);
    for &c in &coefficients {
        phi = &phi * &augmented_a + DMatrix::identity(n + 1, n + 1) * c;
    }
    let mut controllability = DMatrix::zeros(n + 1, n + 1);
    let mut column = augmented_b.clone();
    for i in 0..=n {
        controllability.set_column(i, &column);
        column = &augmented_a * column;
    }
    let inverse = controllability
        .try_inverse()
        .ok_or(DesignError::NotControllable)?;
    let last_row = inverse.row(n).into_owned();
    let gain = last_row * phi;
    let k = RowDVector::from_iterator(n, (0..n).map(|i| gain[i] / lambda));
    Ok((k, -gain[n]))
}

/// Coefficients (highest power first, leading 1) of prod (s - pole), refusing poles that do
/// not come in conjugate pairs.
fn real_polynomial(poles: &[Complex<f64>]) -> Result<Vec<f64>, DesignError> {
    let mut coefficients = vec![Complex::new(1.0, 0.0)];
    for &pole in poles {
        let mut next = vec![Complex::new(0.0, 0.0); coefficients.len() + 1];
        for (i, &c) in coefficients.iter().enumerate() {
            next[i] += c;
            next[i + 1] -= c * pole;
        }
        coefficients = next;
    }
    let scale = coefficients.iter().map(|c| c.norm()).fold(1.0, f64::max);
    if coefficients.iter().any(|c| c.im.abs() > 1e-9 * scale) {
        return Err(DesignError::PolesNotConjugate);
    }
    Ok(coefficients.iter().map(|c| c.re).collect())
}

/// The Li et al. 2013 feedback gain K = -B^T X, X the stabilising solution of
/// A^T X + X A - X B B^T X + I = 0 (then X A + A^T X - 2 X B B^T X < 0, the condition Li et
/// al. place on P^-1). Solved by integrating the Riccati differential equation from X = 0 to
/// its fixed point, which is exact at convergence and needs no eigenvectors.
pub fn li2013_feedback(model: &ChannelModel) -> RowDVector<f64> {
    let n = model.order();
    let a_t = model.a.transpose();
    let bb_t = &model.b * model.b.transpose();
    let identity = DMatrix::<f64>::identity(n, n);
    let mut x = DMatrix::<f64>::zeros(n, n);
    let step_s = 0.01;
    for _ in 0..1_000_000 {
        let residual = &a_t * &x + &x * &model.a - &x * &bb_t * &x + &identity;
        x += &residual * step_s;
        if residual.amax() < 1e-13 {
            break;
        }
    }
    -(model.b.transpose() * x)
}

/// min Re(lambda) of the followers' block of H (agents 2..N): Li et al.'s coupling gain must
/// be at least its inverse.
pub fn follower_block_min_re(topology: &Topology) -> Option<f64> {
    let h = cooperative_leader_matrix(topology);
    let n = h.nrows();
    if n < 2 {
        return None;
    }
    let block = h.view((1, 1), (n - 1, n - 1)).into_owned();
    Some(min_real_part(&eigenvalues(&block)))
}

#[cfg(test)]
mod sampled_tests {
    use super::*;
    use crate::topology::Preset;

    fn design(poles: &[(f64, f64)]) -> DesignReport {
        let topology = Topology::from_preset(Preset::Path, 5, true);
        let model = ChannelModel::double_integrator();
        let min_re = analyse(
            &topology,
            &model,
            &RowDVector::from_row_slice(&[2.0, 2.0]),
            0.01,
        )
        .expect("paper gains")
        .min_re_eigenvalue;
        let poles: Vec<_> = poles.iter().map(|&(re, im)| Complex::new(re, im)).collect();
        let (k, f) = place_poles(&model, min_re, &poles).expect("placed");
        analyse(&topology, &model, &k, f).expect("stable in continuous time")
    }

    #[test]
    fn the_paper_gains_are_stable_sampled_at_1_khz_and_far_below() {
        let model = ChannelModel::double_integrator();
        let report = design(&[(-0.0785, 0.3938), (-0.0785, -0.3938), (-0.005, 0.0)]);
        for rate_hz in [1000.0, 200.0, 10.0] {
            check_sampled(&report, &model, 1.0 / rate_hz).expect("stable sampled");
        }
    }

    #[test]
    fn poles_far_beyond_the_rate_are_refused_with_the_rate_named() {
        let model = ChannelModel::double_integrator();
        let report = design(&[(-200.0, 0.0), (-300.0, 0.0), (-400.0, 0.0)]);
        let error = check_sampled(&report, &model, 1.0 / 500.0).expect_err("explodes at 500 Hz");
        let text = error.to_string();
        assert!(text.contains("500 Hz") && text.contains("|z| ="), "{text}");
        // The same poles are fine at a rate well above them.
        check_sampled(&report, &model, 1.0 / 100_000.0).expect("stable at 100 kHz");
    }

    #[test]
    fn the_sampled_mode_tends_to_the_continuous_one_for_small_steps() {
        let model = ChannelModel::double_integrator();
        let k = RowDVector::from_row_slice(&[2.0, 2.0]);
        let lambda = Complex::new(0.5, 0.0);
        let dt_s = 1e-4;
        let sampled = sampled_mode_matrix(&model, &k, 0.01, lambda, dt_s);
        let continuous = mode_matrix(&model, &k, 0.01, lambda);
        let identity = DMatrix::<Complex<f64>>::identity(3, 3);
        let difference = (sampled - identity) / Complex::new(dt_s, 0.0) - continuous;
        assert!(difference.norm() < 1e-3, "{difference}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agent_ranges_join_runs_of_consecutive_ids() {
        assert_eq!(agent_ranges(&[1, 2, 3, 7]), "1-3,7");
        assert_eq!(agent_ranges(&[4, 5]), "4-5");
        assert_eq!(agent_ranges(&[2, 4, 6]), "2,4,6");
        assert_eq!(agent_ranges(&[]), "");
    }
    use crate::topology::Preset;

    fn paper_poles() -> Vec<Complex<f64>> {
        vec![
            Complex::new(-0.0785, 0.3938),
            Complex::new(-0.0785, -0.3938),
            Complex::new(-0.0050, 0.0),
        ]
    }

    #[test]
    fn paper_h_b_min_eigenvalue_and_poles() {
        let topology = Topology::from_preset(Preset::Path, 5, true);
        let h = cooperative_leader_matrix(&topology);
        assert_eq!(
            h.row(0).iter().copied().collect::<Vec<_>>(),
            vec![2.0, -1.0, 0.0, 0.0, 0.0]
        );
        let k = RowDVector::from_row_slice(&[2.0, 2.0]);
        let report = analyse(&topology, &ChannelModel::double_integrator(), &k, 0.01)
            .expect("the paper's design is stable");
        assert!(
            (report.min_re_eigenvalue - 0.0810).abs() < 5e-5,
            "{}",
            report.min_re_eigenvalue
        );
        let slowest = &report.modes[0];
        for want in paper_poles() {
            let nearest = slowest
                .poles
                .iter()
                .map(|p| (p - want).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(
                nearest < 5e-4,
                "pole {want} missing from {:?}",
                slowest.poles
            );
        }
    }

    #[test]
    fn placing_the_paper_poles_gives_back_the_paper_gains() {
        let (k, f) = place_poles(&ChannelModel::double_integrator(), 0.0810, &paper_poles())
            .expect("placeable");
        assert!((k[0] - 2.0).abs() < 0.01, "K1 = {}", k[0]);
        assert!((k[1] - 2.0).abs() < 0.01, "K2 = {}", k[1]);
        assert!((f - 0.01).abs() < 2e-4, "F = {f}");
    }

    #[test]
    fn unstable_gains_name_the_offending_pole() {
        let topology = Topology::from_preset(Preset::Path, 5, true);
        let k = RowDVector::from_row_slice(&[2.0, -1.0]);
        let err = analyse(&topology, &ChannelModel::double_integrator(), &k, 0.01)
            .expect_err("negative damping is unstable");
        assert!(matches!(err, DesignError::Unstable { pole, .. } if pole.re >= 0.0));
    }

    #[test]
    fn directed_ring_has_complex_eigenvalues_and_is_analysed() {
        // 1 -> 2 -> 3 -> 4 -> 1: a directed cycle, H has complex eigenvalues.
        let topology = Topology::from_edges(4, &[(1, 0), (2, 1), (3, 2), (0, 3)]);
        let h = cooperative_leader_matrix(&topology);
        assert!(eigenvalues(&h).iter().any(|z| z.im.abs() > 1e-6));
        let k = RowDVector::from_row_slice(&[2.0, 2.0]);
        let report =
            analyse(&topology, &ChannelModel::double_integrator(), &k, 0.01).expect("stable");
        // Each complex mode's poles satisfy its characteristic polynomial
        // s^3 + lambda K2 s^2 + lambda K1 s + lambda F = 0.
        for mode in &report.modes {
            let l = mode.eigenvalue;
            for &s in &mode.poles {
                let residual = s * s * s + l * 2.0 * s * s + l * 2.0 * s + l * 0.01;
                assert!(residual.norm() < 1e-9, "{residual}");
            }
        }
    }

    /// The H of a large complete graph has one eigenvalue repeated n - 1 times, on which
    /// nalgebra's unbounded real Schur iteration cycled for ever.
    #[test]
    fn a_large_complete_graph_has_its_eigenvalues() {
        let agents = 256;
        let edges: Vec<_> = (0..agents)
            .flat_map(|i| (0..agents).filter(move |&j| j != i).map(move |j| (i, j)))
            .collect();
        let h = cooperative_leader_matrix(&Topology::from_edges(agents, &edges));
        let values = eigenvalues(&h);
        assert_eq!(values.len(), agents);
        // Interlacing: H = L + e e^T with L's spectrum {0, n, ..., n} puts one eigenvalue in
        // (0, n), n - 2 at n and the last in (n, n + 1).
        assert!(values[0].re > 0.0 && values[0].re < 1.0, "{}", values[0]);
        assert!(values[1..agents - 1]
            .iter()
            .all(|z| (z.re - 256.0).abs() < 1e-9));
        assert!(values[agents - 1].re > 256.0 && values[agents - 1].re < 257.0);
        assert!(values.iter().all(|z| z.im == 0.0));
    }

    #[test]
    fn a_non_finite_value_fails_every_check() {
        let values = [Complex::new(-1.0, 0.0), Complex::new(f64::NAN, 0.0)];
        assert!(min_real_part(&values).is_nan());
        assert!(pole_is_unstable(&Complex::new(f64::NAN, 0.0)));
        assert!(multiplier_grows(&largest_by_modulus(values)));
    }

    #[test]
    fn li2013_gain_for_double_integrator() {
        let k = li2013_feedback(&ChannelModel::double_integrator());
        assert!(
            (k[0] + 1.0).abs() < 1e-9 && (k[1] + 3f64.sqrt()).abs() < 1e-9,
            "{k}"
        );
    }

    #[test]
    fn no_spanning_tree_is_refused() {
        let topology = Topology::from_edges(3, &[(1, 0), (2, 2)]);
        let err = check_spanning_tree(&topology).expect_err("agent 3 hears nobody");
        assert!(err.to_string().contains("agent(s) 3"), "{err}");
    }
}
