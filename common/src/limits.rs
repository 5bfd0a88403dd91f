//! What a valid state sample is, and when the pendulum has fallen: both sides of the wire
//! apply the same limits, so both are part of the contract.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

/// The physical limits of a state sample (the configuration's `[limits]` table).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct StateLimits {
    /// |x1| beyond this: the pendulum fell, the run fails.
    pub fallen_angle_rad: f64,
    /// A state sample with |x1| or |x2| beyond these is rejected.
    pub max_angle_rad: f64,
    pub max_rate_rad_s: f64,
    /// The cart's soft limit (m), inside the track's end: beyond |x3| > this the
    /// controller sets the angle's reference aside and brings the cart back to the centre
    /// (flag CART_LIMIT); 0: none.
    pub cart_position_m: f64,
}

impl Default for StateLimits {
    fn default() -> Self {
        Self {
            fallen_angle_rad: PI / 3.0,
            max_angle_rad: PI / 3.0,
            max_rate_rad_s: 20.0,
            cart_position_m: 0.0,
        }
    }
}

impl StateLimits {
    /// A state sample the controller may use: finite and within the physical limits.
    pub fn accepts(&self, x1: f64, x2: f64) -> bool {
        x1.is_finite()
            && x2.is_finite()
            && x1.abs() <= self.max_angle_rad
            && x2.abs() <= self.max_rate_rad_s
    }

    /// The pendulum fell (or the state is not finite).
    pub fn fallen(&self, x1: f64) -> bool {
        !(x1.abs() <= self.fallen_angle_rad)
    }
}
