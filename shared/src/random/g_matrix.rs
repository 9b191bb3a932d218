//! The random matrix G_b of the bit–rock law (docs/model.md §6 and §8): the law
//! f = −L_bᵀ G_b L_b ẋ takes a symmetric positive-definite 2×2 matrix, drawn once per
//! realization from the SG+ ensemble ([`super::sg_plus`]), G_b = I for the deterministic
//! model.
//!
//! Why the type lives in `random` and not beside the law: it is what the random draw
//! produces and what a realization records, on the wire and in the store; the law
//! (`model::bit_rock`) only reads it. Keeping it here lets `random` stand below `model`
//! with no import back.

use serde::{Deserialize, Serialize};

/// A symmetric 2×2 matrix G_b of the random law (G = I: deterministic).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct GMatrix {
    /// G₁₁, on the axial term of the law.
    pub g11: f64,
    /// G₁₂ = G₂₁, the axial–torsional coupling.
    pub g12: f64,
    /// G₂₂, on the torsional term.
    pub g22: f64,
}

impl GMatrix {
    /// G = I: the deterministic law.
    pub const IDENTITY: GMatrix = GMatrix {
        g11: 1.0,
        g12: 0.0,
        g22: 1.0,
    };

    /// Whether the matrix is positive definite.
    pub fn is_positive_definite(&self) -> bool {
        self.g11 > 0.0 && self.g11 * self.g22 - self.g12 * self.g12 > 0.0
    }
}
