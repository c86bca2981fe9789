//! Formation flight's outer loop: x and y reached through the attitude. The consensus law on a
//! position channel gives a desired horizontal acceleration; [`attitude_for_acceleration`]
//! inverts eq. 1-2 for the roll and pitch that produce it, and [`AttitudeTracking`] makes the
//! roll and pitch channels of eq. 13-14 follow those angles ([`crate::vehicle::step_agent`]
//! puts them together). The inner (attitude) loop must be faster than the outer (position)
//! one: [`bandwidth_ratio`] says by how much. [`FormationSchedule`] says where in the shape
//! each agent flies, and when the shape changes.

use nalgebra::Complex;

/// The position loop of one agent in formation flight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionLoop {
    /// The inner loop on roll and pitch.
    pub attitude: AttitudeTracking,
    /// The most the thrust may tilt from the vertical.
    pub max_tilt_rad: f64,
}

/// Every agent's formation offset [dx, dy, dz] over the run: the first shape from tick 0, each
/// later one from its start tick on. Every agent holds the whole schedule, so that it knows
/// its neighbours' offsets without their saying them.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FormationSchedule {
    /// By start tick; the first starts at tick 0.
    shapes: Vec<Shape>,
}

/// A formation's shape from its start tick on: (start tick, [dx, dy, dz] per agent).
pub type Shape = (u64, Vec<[f64; 3]>);

impl FormationSchedule {
    /// `initial` from tick 0, then each of `changes` (start tick, offsets), which must come
    /// in order of start tick and give one offset per agent.
    pub fn new(initial: Vec<[f64; 3]>, changes: Vec<Shape>) -> Self {
        let mut shapes = vec![(0, initial)];
        shapes.extend(changes);
        Self { shapes }
    }

    /// Agent `agent`'s offset at `tick` (zero for an agent the schedule does not know).
    pub fn offset_at(&self, agent: usize, tick: u64) -> [f64; 3] {
        self.shapes
            .iter()
            .rev()
            .find(|(start, _)| *start <= tick)
            .and_then(|(_, offsets)| offsets.get(agent).copied())
            .unwrap_or([0.0; 3])
    }

    /// The shapes with their start ticks.
    pub fn shapes(&self) -> &[(u64, Vec<[f64; 3]>)] {
        &self.shapes
    }
}

/// Roll and pitch references for the inner loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeCommand {
    pub roll_rad: f64,
    pub pitch_rad: f64,
    /// The desired acceleration asked for more tilt than allowed and was scaled down to it.
    pub saturated: bool,
}

/// Eq. 1-2 inverted: the roll and pitch that give the horizontal acceleration
/// (`accel_x`, `accel_y`) at yaw `yaw_rad`, with the thrust of the feedback linearization
/// (eq. 7: U1 cos(phi) cos(theta) / m = g + v_z, the `vertical_specific_force`).
///
/// Rotated into the yaw frame, eq. 1-2 under that thrust read a_forward = f tan(theta) and
/// a_left = -f tan(phi) / cos(theta), with a_forward = a_x cos(psi) + a_y sin(psi) and
/// a_left = -a_x sin(psi) + a_y cos(psi); solved exactly (for small angles this is the usual
/// theta = a_forward / g, phi = -a_left / g). A request beyond `max_tilt_rad` (the angle
/// between the thrust and the vertical) keeps its direction and is scaled down to it.
pub fn attitude_for_acceleration(
    accel_x: f64,
    accel_y: f64,
    yaw_rad: f64,
    vertical_specific_force: f64,
    max_tilt_rad: f64,
) -> AttitudeCommand {
    let (sin_psi, cos_psi) = yaw_rad.sin_cos();
    let mut forward = accel_x * cos_psi + accel_y * sin_psi;
    let mut left = -accel_x * sin_psi + accel_y * cos_psi;
    // A thrust tilted by t from the vertical gives |a_horizontal| = f tan(t).
    let force = vertical_specific_force.max(f64::EPSILON);
    let limit = force * max_tilt_rad.tan();
    let asked = forward.hypot(left);
    let saturated = asked > limit;
    if saturated {
        forward *= limit / asked;
        left *= limit / asked;
    }
    let pitch_rad = (forward / force).atan();
    let roll_rad = (-left * pitch_rad.cos() / force).atan();
    AttitudeCommand {
        roll_rad,
        pitch_rad,
        saturated,
    }
}

/// The inner loop on one attitude channel of eq. 13-14 (a double integrator after the
/// linearization): v = k_p (angle_ref - angle) - k_d rate, the reference held over the tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeTracking {
    pub k_p: f64,
    pub k_d: f64,
}

impl AttitudeTracking {
    /// The gains whose closed loop s^2 + k_d s + k_p has `poles` (two, in the left half-plane,
    /// a conjugate pair or two real ones).
    pub fn from_poles(poles: [Complex<f64>; 2]) -> Self {
        // (s - p1)(s - p2) = s^2 - (p1 + p2) s + p1 p2.
        let sum = poles[0] + poles[1];
        let product = poles[0] * poles[1];
        Self {
            k_p: product.re,
            k_d: -sum.re,
        }
    }

    /// v of eq. 13 or 14 for the attitude `angle_rad` and its rate.
    pub fn input(&self, reference_rad: f64, angle_rad: f64, rate_rad_s: f64) -> f64 {
        self.k_p * (reference_rad - angle_rad) - self.k_d * rate_rad_s
    }

    /// The loop's natural frequency sqrt(k_p), rad/s: its bandwidth for the ratio.
    pub fn natural_frequency(&self) -> f64 {
        self.k_p.max(0.0).sqrt()
    }
}

/// How much faster the inner loop is than the outer one: its slowest pole's modulus over the
/// outer loop's fastest (a cascade is usually asked for 5 or more, so that the position loop
/// sees the attitude as following at once). `None` without poles on either side.
pub fn bandwidth_ratio(inner_poles: &[Complex<f64>], outer_poles: &[Complex<f64>]) -> Option<f64> {
    let slowest_inner = inner_poles.iter().map(|p| p.norm()).reduce(f64::min)?;
    let fastest_outer = outer_poles.iter().map(|p| p.norm()).reduce(f64::max)?;
    (fastest_outer > 0.0).then(|| slowest_inner / fastest_outer)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{idx, rk4_step, state_rate, Actuation, PlantState, VehicleParams};

    /// The thrust of eq. 7 for vertical specific force `force` at the state's attitude.
    fn thrust(params: &VehicleParams, state: &PlantState, force: f64) -> Actuation {
        let s = &state.values;
        Actuation {
            thrust_n: params.mass_kg * force / (s[idx::PHI].cos() * s[idx::THETA].cos()),
            torque_n_m: [0.0; 3],
        }
    }

    #[test]
    fn the_angles_give_back_the_acceleration_asked_for_at_any_yaw() {
        let params = VehicleParams::default();
        let force = params.gravity_m_s2 + 0.3;
        for yaw in [0.0, 0.4, -1.2, 2.9] {
            for (accel_x, accel_y) in [(1.0, 0.0), (0.0, -2.0), (1.5, 0.7), (-0.2, 0.05)] {
                let command = attitude_for_acceleration(accel_x, accel_y, yaw, force, 0.6);
                assert!(!command.saturated);
                let state = PlantState::new(
                    [0.0; 3],
                    [0.0; 3],
                    [command.roll_rad, command.pitch_rad, yaw],
                    [0.0; 3],
                );
                let rate = state_rate(&params, &state, &thrust(&params, &state, force));
                let got = (rate[idx::VX], rate[idx::VY], rate[idx::VZ]);
                let want = (accel_x, accel_y, force - params.gravity_m_s2);
                for (g, w) in [(got.0, want.0), (got.1, want.1), (got.2, want.2)] {
                    assert!(
                        (g - w).abs() < 1e-12,
                        "yaw {yaw}: got {got:?}, want {want:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_request_beyond_the_tilt_keeps_its_direction_at_the_tilt() {
        let params = VehicleParams::default();
        let force = params.gravity_m_s2;
        let max_tilt = 20f64.to_radians();
        let command = attitude_for_acceleration(30.0, 40.0, 0.3, force, max_tilt);
        assert!(command.saturated);
        let state = PlantState::new(
            [0.0; 3],
            [0.0; 3],
            [command.roll_rad, command.pitch_rad, 0.3],
            [0.0; 3],
        );
        // The thrust's angle from the vertical: cos(tilt) = cos(phi) cos(theta).
        let tilt = (command.roll_rad.cos() * command.pitch_rad.cos()).acos();
        assert!((tilt - max_tilt).abs() < 1e-9, "tilt {tilt}");
        let rate = state_rate(&params, &state, &thrust(&params, &state, force));
        let direction = rate[idx::VY].atan2(rate[idx::VX]);
        assert!((direction - 40f64.atan2(30.0)).abs() < 1e-9, "{direction}");
    }

    #[test]
    fn pole_placement_gives_the_closed_loop_asked_for() {
        let tracking =
            AttitudeTracking::from_poles([Complex::new(-4.0, 3.0), Complex::new(-4.0, -3.0)]);
        assert_eq!((tracking.k_p, tracking.k_d), (25.0, 8.0));
        assert_eq!(tracking.natural_frequency(), 5.0);
        let real = AttitudeTracking::from_poles([Complex::new(-2.0, 0.0), Complex::new(-6.0, 0.0)]);
        assert_eq!((real.k_p, real.k_d), (12.0, 8.0));
        let outer = [Complex::new(-0.5, 0.5), Complex::new(-0.5, -0.5)];
        let ratio = bandwidth_ratio(&[Complex::new(-4.0, 3.0)], &outer).expect("poles");
        assert!((ratio - 5.0 / 0.5f64.hypot(0.5)).abs() < 1e-12);
        assert_eq!(bandwidth_ratio(&[], &outer), None);
    }

    /// One vehicle, a 5 m step in x: an outer PD loop on x (poles -0.8 +- 0.6i, settling to 2 %
    /// in about 4 / 0.8 = 5 s) through the inverted eq. 1-2 and an inner loop ten times faster;
    /// the vehicle settles on time, holds its altitude, and tilts no more than allowed.
    #[test]
    fn a_step_in_x_through_the_attitude_settles_within_the_outer_loops_time() {
        let params = VehicleParams::default();
        let outer =
            AttitudeTracking::from_poles([Complex::new(-0.8, 0.6), Complex::new(-0.8, -0.6)]);
        let inner =
            AttitudeTracking::from_poles([Complex::new(-8.0, 6.0), Complex::new(-8.0, -6.0)]);
        let max_tilt = 25f64.to_radians();
        let dt_s = 0.001;
        let mut state = PlantState::default();
        let mut settled_at = None;
        let mut peak_tilt: f64 = 0.0;
        for tick in 0..15_000 {
            let s = state.values;
            let accel_x = outer.input(5.0, s[idx::X], s[idx::VX]);
            let accel_y = outer.input(0.0, s[idx::Y], s[idx::VY]);
            // Altitude held by its own PD (v_z of eq. 12).
            let v_z = outer.input(0.0, s[idx::Z], s[idx::VZ]);
            let force = params.gravity_m_s2 + v_z;
            let command = attitude_for_acceleration(accel_x, accel_y, s[idx::PSI], force, max_tilt);
            let v_phi = inner.input(command.roll_rad, s[idx::PHI], s[idx::PHI_RATE]);
            let v_theta = inner.input(command.pitch_rad, s[idx::THETA], s[idx::THETA_RATE]);
            let linearized = crate::linearization::feedback_linearize(
                &params,
                &state,
                &[v_z, v_phi, v_theta, 0.0],
            );
            state = rk4_step(&params, &state, &linearized.actuation, dt_s);
            let s = state.values;
            peak_tilt = peak_tilt.max((s[idx::PHI].cos() * s[idx::THETA].cos()).acos());
            let within = (s[idx::X] - 5.0).abs() < 0.1;
            match (within, settled_at) {
                (true, None) => settled_at = Some(tick),
                (false, Some(_)) => settled_at = None,
                _ => {}
            }
        }
        let settled_s = settled_at.expect("settled") as f64 * dt_s;
        assert!(settled_s < 6.0, "settled to 2 % at {settled_s} s");
        assert!(state.values[idx::Z].abs() < 0.01, "{:?}", state.values);
        assert!(
            peak_tilt <= max_tilt + 1e-3,
            "peak tilt {}",
            peak_tilt.to_degrees()
        );
    }
}
