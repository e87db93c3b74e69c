//! Smooth velocity saturation against joint limits (docs/design.md §3.6), in degrees.
//!
//! `lo = −vmax·tanh(K·(q − qmin))`, `hi = vmax·tanh(K·(qmax − q))`,
//! `v = min(max(v, lo), hi)`: full speed away from a limit, fading to zero
//! at it, and pushing back from beyond it.

/// One joint's saturated velocity. Non-finite `v` or `q` give zero: nothing
/// that cannot be trusted moves the robot.
pub fn saturate_deg_s(
    v_deg_s: f64,
    q_deg: f64,
    limits_deg: [f64; 2],
    max_velocity_deg_s: f64,
    gain_per_deg: f64,
) -> f64 {
    if !v_deg_s.is_finite() || !q_deg.is_finite() {
        return 0.0;
    }
    let [q_min, q_max] = limits_deg;
    let lo = -max_velocity_deg_s * (gain_per_deg * (q_deg - q_min)).tanh();
    let hi = max_velocity_deg_s * (gain_per_deg * (q_max - q_deg)).tanh();
    v_deg_s.max(lo).min(hi)
}
