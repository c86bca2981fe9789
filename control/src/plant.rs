//! The nonlinear quadrotor of the paper (section 2.1), integrated with fixed-step RK4.
//!
//! Paper symbols → names used here: p_x, p_y, p_z → `position_m`; phi, theta, psi (roll,
//! pitch, yaw) → `attitude_rad`; M → `mass_kg`; I_x, I_y, I_z → `inertia_kg_m2`;
//! a_g → `gravity_m_s2`; u^{1..4} → [`Actuation`].

/// Physical parameters of one quadrotor. Defaults are the paper's (section 5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleParams {
    pub mass_kg: f64,
    /// I_x, I_y, I_z.
    pub inertia_kg_m2: [f64; 3],
    pub gravity_m_s2: f64,
    /// Lower bound on c(phi) c(theta) used by the thrust law (eq. 8): below it the thrust
    /// command is saturated instead of growing without bound near the singular attitude.
    pub min_tilt_cos: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            mass_kg: 0.6,
            inertia_kg_m2: [0.005796, 0.005796, 0.010296],
            gravity_m_s2: 9.81,
            // cos(60 deg): well past the paper's |phi|, |theta| < 45 deg operating envelope.
            min_tilt_cos: 0.5,
        }
    }
}

/// The physical envelope of [`PlantState::within_envelope`]: 100 km from the origin.
pub const ENVELOPE_POSITION_M: f64 = 1e5;
/// ... and 1 km/s (three times the speed of sound).
pub const ENVELOPE_SPEED_M_S: f64 = 1e3;

/// The envelope as messages say it: "100 km from the origin or 1000 m/s".
pub fn envelope_text() -> String {
    format!(
        "{} km from the origin or {} m/s",
        ENVELOPE_POSITION_M / 1e3,
        ENVELOPE_SPEED_M_S
    )
}

/// Index of each of the 12 states in [`PlantState::values`].
pub mod idx {
    pub const X: usize = 0;
    pub const Y: usize = 1;
    pub const Z: usize = 2;
    pub const VX: usize = 3;
    pub const VY: usize = 4;
    pub const VZ: usize = 5;
    pub const PHI: usize = 6;
    pub const THETA: usize = 7;
    pub const PSI: usize = 8;
    pub const PHI_RATE: usize = 9;
    pub const THETA_RATE: usize = 10;
    pub const PSI_RATE: usize = 11;
}

/// Number of plant states: position, velocity, attitude, attitude rates.
pub const PLANT_STATES: usize = 12;

/// Full state of one quadrotor in the earth frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantState {
    /// [x, y, z, x', y', z', phi, theta, psi, phi', theta', psi'] in m, m/s, rad, rad/s.
    pub values: [f64; PLANT_STATES],
}

/// Euclidean distance between two positions, in three dimensions.
pub fn distance_m(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

impl PlantState {
    pub fn new(
        position_m: [f64; 3],
        velocity_m_s: [f64; 3],
        attitude_rad: [f64; 3],
        attitude_rate_rad_s: [f64; 3],
    ) -> Self {
        let mut values = [0.0; PLANT_STATES];
        values[0..3].copy_from_slice(&position_m);
        values[3..6].copy_from_slice(&velocity_m_s);
        values[6..9].copy_from_slice(&attitude_rad);
        values[9..12].copy_from_slice(&attitude_rate_rad_s);
        Self { values }
    }

    pub fn position_m(&self) -> [f64; 3] {
        [
            self.values[idx::X],
            self.values[idx::Y],
            self.values[idx::Z],
        ]
    }

    pub fn velocity_m_s(&self) -> [f64; 3] {
        [
            self.values[idx::VX],
            self.values[idx::VY],
            self.values[idx::VZ],
        ]
    }

    pub fn attitude_rad(&self) -> [f64; 3] {
        [
            self.values[idx::PHI],
            self.values[idx::THETA],
            self.values[idx::PSI],
        ]
    }

    /// Euclidean distance between two vehicles, in three dimensions.
    pub fn distance_m(&self, other: &PlantState) -> f64 {
        distance_m(self.position_m(), other.position_m())
    }

    pub fn is_finite(&self) -> bool {
        self.values.iter().all(|v| v.is_finite())
    }

    /// A ground plane (not in the paper, whose vehicles fly clear of it): a vehicle that would
    /// sink below `ground_z_m` stays on it, its downward speed stopped. Thrust can still lift
    /// it off.
    pub fn rest_on_ground(&mut self, ground_z_m: f64) {
        if self.values[idx::Z] < ground_z_m {
            self.values[idx::Z] = ground_z_m;
            self.values[idx::VZ] = self.values[idx::VZ].max(0.0);
        }
    }

    /// Within what any quadrotor can reach: finite, within [`ENVELOPE_POSITION_M`] of the
    /// origin and slower than [`ENVELOPE_SPEED_M_S`]. A state outside it has diverged even
    /// while it is still finite (a loop made unstable by a delay grows to 1e10 m before it
    /// overflows).
    pub fn within_envelope(&self) -> bool {
        let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        self.is_finite()
            && norm(self.position_m()) <= ENVELOPE_POSITION_M
            && norm(self.velocity_m_s()) <= ENVELOPE_SPEED_M_S
    }

    fn axpy(&self, scale: f64, rate: &[f64; PLANT_STATES]) -> PlantState {
        let mut values = self.values;
        for (v, r) in values.iter_mut().zip(rate) {
            *v += scale * r;
        }
        PlantState { values }
    }
}

/// The four actuator commands: total thrust u^{1} (N) and the roll, pitch and yaw torques
/// u^{2}, u^{3}, u^{4} (N m).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Actuation {
    pub thrust_n: f64,
    pub torque_n_m: [f64; 3],
}

/// Eq. 1-3: time derivative of the full state under a constant actuation.
pub fn state_rate(
    params: &VehicleParams,
    state: &PlantState,
    actuation: &Actuation,
) -> [f64; PLANT_STATES] {
    use idx::*;
    let s = &state.values;
    let [i_x, i_y, i_z] = params.inertia_kg_m2;
    let (sin_phi, cos_phi) = s[PHI].sin_cos();
    let (sin_theta, cos_theta) = s[THETA].sin_cos();
    let (sin_psi, cos_psi) = s[PSI].sin_cos();
    let thrust_per_mass = actuation.thrust_n / params.mass_kg;
    let [roll_torque, pitch_torque, yaw_torque] = actuation.torque_n_m;

    let mut rate = [0.0; PLANT_STATES];
    rate[X] = s[VX];
    rate[Y] = s[VY];
    rate[Z] = s[VZ];
    // Eq. 1 and 2: horizontal translation driven by the tilted thrust.
    rate[VX] = (cos_phi * sin_theta * cos_psi + sin_phi * sin_psi) * thrust_per_mass;
    rate[VY] = (cos_phi * sin_theta * sin_psi - sin_phi * cos_psi) * thrust_per_mass;
    // Eq. 3: altitude and attitude.
    rate[VZ] = -params.gravity_m_s2 + cos_phi * cos_theta * thrust_per_mass;
    rate[PHI] = s[PHI_RATE];
    rate[THETA] = s[THETA_RATE];
    rate[PSI] = s[PSI_RATE];
    rate[PHI_RATE] = s[THETA_RATE] * s[PSI_RATE] * (i_y - i_z) / i_x + roll_torque / i_x;
    rate[THETA_RATE] = s[PHI_RATE] * s[PSI_RATE] * (i_z - i_x) / i_y + pitch_torque / i_y;
    rate[PSI_RATE] = s[PHI_RATE] * s[THETA_RATE] * (i_x - i_y) / i_z + yaw_torque / i_z;
    rate
}

/// One classical fourth-order Runge-Kutta step of eq. 1-3, the actuation held constant.
pub fn rk4_step(
    params: &VehicleParams,
    state: &PlantState,
    actuation: &Actuation,
    dt_s: f64,
) -> PlantState {
    let k1 = state_rate(params, state, actuation);
    let k2 = state_rate(params, &state.axpy(0.5 * dt_s, &k1), actuation);
    let k3 = state_rate(params, &state.axpy(0.5 * dt_s, &k2), actuation);
    let k4 = state_rate(params, &state.axpy(dt_s, &k3), actuation);
    let mut next = *state;
    for i in 0..PLANT_STATES {
        next.values[i] += dt_s / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    next
}

/// The paper's virtual obstacle (Case 2): a blocked vehicle keeps its pose, and its rates and
/// accelerations are forced to zero.
pub fn hold_blocked(state: &PlantState) -> PlantState {
    use idx::*;
    let mut held = *state;
    for i in [VX, VY, VZ, PHI_RATE, THETA_RATE, PSI_RATE] {
        held.values[i] = 0.0;
    }
    held
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hover_thrust_balances_gravity() {
        let params = VehicleParams::default();
        let state = PlantState::default();
        let hover = Actuation {
            thrust_n: params.mass_kg * params.gravity_m_s2,
            torque_n_m: [0.0; 3],
        };
        let next = rk4_step(&params, &state, &hover, 0.01);
        assert!(next.values.iter().all(|v| v.abs() < 1e-12), "{next:?}");
    }

    #[test]
    fn free_fall_matches_closed_form() {
        let params = VehicleParams::default();
        let mut state = PlantState::new([0.0, 0.0, 100.0], [0.0; 3], [0.0; 3], [0.0; 3]);
        for _ in 0..1000 {
            state = rk4_step(&params, &state, &Actuation::default(), 0.001);
        }
        let expected = 100.0 - 0.5 * params.gravity_m_s2;
        assert!((state.values[idx::Z] - expected).abs() < 1e-9);
    }

    #[test]
    fn pitched_thrust_moves_along_x() {
        let params = VehicleParams::default();
        let state = PlantState::new([0.0; 3], [0.0; 3], [0.0, 0.2, 0.0], [0.0; 3]);
        let thrust = Actuation {
            thrust_n: 6.0,
            torque_n_m: [0.0; 3],
        };
        let rate = state_rate(&params, &state, &thrust);
        assert!((rate[idx::VX] - 0.2f64.sin() * 10.0).abs() < 1e-12);
        assert!(rate[idx::VY].abs() < 1e-12);
    }
}
