//! The reference trajectory xd(t) = A·sin(ω·t) and its derivatives.

use serde::{Deserialize, Serialize};

use crate::cart::CartReference;

/// xd(t) = amplitude·sin(angular-frequency·t).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct Reference {
    /// A (rad).
    pub amplitude_rad: f64,
    /// ω (rad/s): 1 in the book's code, π as the paper prints it.
    pub angular_frequency_rad_s: f64,
    /// The cart's target x3d(t), for the cart's outer loop (`[reference.cart]`).
    pub cart: CartReference,
}

impl Default for Reference {
    fn default() -> Self {
        Self {
            amplitude_rad: 0.1,
            angular_frequency_rad_s: 1.0,
            cart: CartReference::default(),
        }
    }
}

/// xd, xd' and xd'' at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReferencePoint {
    pub xd: f64,
    pub xd_dot: f64,
    pub xd_ddot: f64,
}

impl Reference {
    /// The reference and its first two derivatives at t (s).
    pub fn at(&self, t: f64) -> ReferencePoint {
        let a = self.amplitude_rad;
        let w = self.angular_frequency_rad_s;
        let (sin, cos) = (w * t).sin_cos();
        ReferencePoint {
            xd: a * sin,
            xd_dot: a * w * cos,
            xd_ddot: -a * w * w * sin,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derivatives_of_the_book_reference() {
        let r = Reference::default();
        let p = r.at(0.0);
        assert_eq!((p.xd, p.xd_dot, p.xd_ddot), (0.0, 0.1, -0.0));
        let p = r.at(1.0);
        assert!((p.xd - 0.1 * 1f64.sin()).abs() < 1e-17);
        assert!((p.xd_ddot + 0.1 * 1f64.sin()).abs() < 1e-17);
    }
}
