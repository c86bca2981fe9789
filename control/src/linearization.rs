//! Static feedback linearization (section 2.2): turns altitude, roll, pitch and yaw into four
//! decoupled double integrators p_z'' = v1, phi'' = v2, theta'' = v3, psi'' = v4 (eq. 12-15).

use crate::plant::{idx, Actuation, PlantState, VehicleParams};

/// The actuation that realises the virtual inputs, and whether the thrust had to be saturated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Linearized {
    pub actuation: Actuation,
    /// True when c(phi) c(theta) fell below [`VehicleParams::min_tilt_cos`] and the thrust
    /// denominator of eq. 8 was held at that bound (the vehicle is near the singular attitude,
    /// and p_z'' = v1 no longer holds exactly).
    pub thrust_saturated: bool,
}

/// Eq. 7-11: u = beta(w)^-1 (v - alpha(w)), with `virtual_input` = [v1, v2, v3, v4].
///
/// Eq. 9 and 10 are used with the yaw *rate* psi' where the paper prints psi: only then do they
/// cancel the gyroscopic terms of eq. 3.
pub fn feedback_linearize(
    params: &VehicleParams,
    state: &PlantState,
    virtual_input: &[f64; 4],
) -> Linearized {
    let s = &state.values;
    let [i_x, i_y, i_z] = params.inertia_kg_m2;
    let [v_altitude, v_roll, v_pitch, v_yaw] = *virtual_input;

    // Eq. 8, guarded: beta is singular at |phi| or |theta| = 90 deg.
    let tilt_cos = s[idx::PHI].cos() * s[idx::THETA].cos();
    let thrust_saturated = tilt_cos < params.min_tilt_cos;
    let tilt_cos = tilt_cos.max(params.min_tilt_cos);
    let thrust_n = params.mass_kg * (v_altitude + params.gravity_m_s2) / tilt_cos;

    // Eq. 9-11.
    let roll_torque = i_x * v_roll - s[idx::THETA_RATE] * s[idx::PSI_RATE] * (i_y - i_z);
    let pitch_torque = i_y * v_pitch - s[idx::PHI_RATE] * s[idx::PSI_RATE] * (i_z - i_x);
    let yaw_torque = i_z * v_yaw - s[idx::PHI_RATE] * s[idx::THETA_RATE] * (i_x - i_y);

    Linearized {
        actuation: Actuation {
            thrust_n,
            torque_n_m: [roll_torque, pitch_torque, yaw_torque],
        },
        thrust_saturated,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{rk4_step, state_rate};

    fn arbitrary_state() -> PlantState {
        PlantState::new(
            [1.0, -2.0, 3.0],
            [0.3, -0.1, 0.7],
            [0.3, -0.4, 1.1],
            [0.8, -1.3, 2.1],
        )
    }

    /// The closed loop of eq. 3 and eq. 8-11 has exactly the accelerations v (eq. 12-15),
    /// even with large, coupled attitude rates.
    #[test]
    fn produces_double_integrators_on_the_nonlinear_plant() {
        let params = VehicleParams::default();
        let state = arbitrary_state();
        let v = [0.7, -1.5, 2.5, -0.9];
        let lin = feedback_linearize(&params, &state, &v);
        assert!(!lin.thrust_saturated);
        let rate = state_rate(&params, &state, &lin.actuation);
        let accel = [
            rate[idx::VZ],
            rate[idx::PHI_RATE],
            rate[idx::THETA_RATE],
            rate[idx::PSI_RATE],
        ];
        for (a, want) in accel.iter().zip(v) {
            assert!((a - want).abs() < 1e-12, "{accel:?} vs {v:?}");
        }
    }

    /// Over a trajectory (re-linearising every 1 ms step) the nonlinear plant follows the
    /// double integrator's closed form to within the step's discretisation error.
    #[test]
    fn trajectory_follows_double_integrator() {
        let params = VehicleParams::default();
        let start = PlantState::new([0.0; 3], [0.0; 3], [0.1, -0.1, 0.0], [0.0; 3]);
        let v = [0.5, 0.2, -0.3, 0.4];
        let dt = 0.001;
        let mut state = start;
        for _ in 0..1000 {
            let lin = feedback_linearize(&params, &state, &v);
            state = rk4_step(&params, &state, &lin.actuation, dt);
        }
        let s = &state.values;
        let closed_form = |x0: f64, a: f64| x0 + 0.5 * a;
        assert!(
            (s[idx::Z] - closed_form(0.0, v[0])).abs() < 1e-3,
            "z = {}",
            s[idx::Z]
        );
        assert!((s[idx::PHI] - closed_form(0.1, v[1])).abs() < 1e-3);
        assert!((s[idx::THETA] - closed_form(-0.1, v[2])).abs() < 1e-3);
        assert!((s[idx::PSI] - closed_form(0.0, v[3])).abs() < 1e-3);
    }

    /// With the paper's misprinted psi (angle instead of rate) the cancellation fails: this is
    /// what the test above would catch if eq. 9-10 were copied literally.
    #[test]
    fn misprinted_yaw_angle_would_not_cancel() {
        let params = VehicleParams::default();
        let state = arbitrary_state();
        let [i_x, i_y, i_z] = params.inertia_kg_m2;
        let s = &state.values;
        let misprinted_roll_torque = i_x * 1.0 - s[idx::THETA_RATE] * s[idx::PSI] * (i_y - i_z);
        let lin = feedback_linearize(&params, &state, &[0.0, 1.0, 0.0, 0.0]);
        assert!((lin.actuation.torque_n_m[0] - misprinted_roll_torque).abs() > 1e-6);
    }

    #[test]
    fn thrust_saturates_near_singular_attitude() {
        let params = VehicleParams::default();
        let state = PlantState::new([0.0; 3], [0.0; 3], [1.5, 0.0, 0.0], [0.0; 3]);
        let lin = feedback_linearize(&params, &state, &[0.0; 4]);
        assert!(lin.thrust_saturated);
        let bound = params.mass_kg * params.gravity_m_s2 / params.min_tilt_cos;
        assert!((lin.actuation.thrust_n - bound).abs() < 1e-12);
    }
}
