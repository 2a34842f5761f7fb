//! The plant the firmware controls: the continuous cart-pole (force 30*a, explicit Euler at
//! dt = 0.02), in f32 as a Cortex-M4F computes it, with libm's `sinf`/`cosf`.
//!
//! The host test compiles this same file to replay the episode and compare bit for bit.

pub const STEPS: usize = 1000;

/// `[x, x', theta, theta']` after one step with action `a` (clipped to [-1, 1] by the policy).
pub fn step(s: [f32; 4], a: f32) -> [f32; 4] {
    let (g, m_cart, m_pole, l, tau) = (9.8f32, 1.0f32, 0.1f32, 0.5f32, 0.02f32);
    let total = m_pole + m_cart;
    let pml = m_pole * l;
    let force = 30.0 * a;
    let [x, x_dot, theta, theta_dot] = s;
    let (sin, cos) = (libm::sinf(theta), libm::cosf(theta));
    let temp = (force + pml * theta_dot * theta_dot * sin) / total;
    let theta_acc = (g * sin - cos * temp) / (l * (4.0 / 3.0 - m_pole * cos * cos / total));
    let x_acc = temp - pml * theta_acc * cos / total;
    [x + tau * x_dot, x_dot + tau * x_acc, theta + tau * theta_dot, theta_dot + tau * theta_acc]
}

/// Whether the pole fell or the cart left the track.
pub fn failed(s: [f32; 4]) -> bool {
    let limit = 12.0 * 2.0 * core::f32::consts::PI / 360.0;
    s[0].abs() > 2.4 || s[2].abs() > limit
}

/// Fixed observations at which both policy forms are printed.
pub const PROBES: [[f32; 4]; 8] = [
    [0.0, 0.0, 0.0, 0.0],
    [0.01, -0.02, 0.03, -0.04],
    [-0.5, 0.3, -0.1, 0.2],
    [1.2, -0.7, 0.15, -0.9],
    [0.0, 0.0, 1e-7, -1e-7],
    [2.0, 1.0, -0.2, 0.19],
    [-0.003, 0.004, -0.05, 0.05],
    [0.25, -0.25, 0.0625, -0.0625],
];

/// Where the closed-loop episode starts.
pub const START: [f32; 4] = [0.02, -0.03, 0.04, -0.01];
