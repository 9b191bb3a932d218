//! The drill-string model: from named parameters to the reduced equations of motion
//! and one simulated realization.
//!
//! The path through this module: [`params`] → [`geometry`] (mesh) → [`element`] and
//! [`assembly`] (family matrices) → [`prestress`] (u_S, hook load) → [`modes`]
//! (reduced basis) → [`Model`] (reduced operators) → [`newmark`] (time integration,
//! with the bit law of [`bit_rock`]) → [`realization`] (observation of one (δ, i)).

pub mod assembly;
pub mod bit_rock;
pub mod element;
pub mod geometry;
pub mod modes;
pub mod newmark;
pub mod params;
pub mod prestress;
pub mod realization;

use nalgebra::{DMatrix, DVector};
use serde::Serialize;

use assembly::Family;
use bit_rock::TuckerWang;
use geometry::Mesh;
use modes::FamilyBasis;
use newmark::ReducedSystem;
use params::{ALL_MODES, ModelParams, ParamError, Preset};
use prestress::Prestress;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error(transparent)]
    Prestress(#[from] prestress::PrestressError),
    #[error(transparent)]
    Modes(#[from] modes::ModesError),
}

/// A built model: everything that does not depend on the realization, computed once
/// and shared by every realization of a job (and by every thread of a worker).
#[derive(Clone, Debug)]
pub struct Model {
    pub preset: Preset,
    pub params: ModelParams,
    pub mesh: Mesh,
    pub prestress: Prestress,
    pub axial: FamilyBasis,
    pub torsional: FamilyBasis,
    pub law: TuckerWang,
    /// The reduced equations: axial modes first, then torsional ones.
    pub system: ReducedSystem,
    /// Initial modal velocities (the uniform axial speed v0; θ̇ = Ω is the offset).
    pub initial_velocity: Vec<f64>,
    /// The axial speed at `x_observe` per unit modal velocity (the bit's own rows are
    /// `system.bit`, valid for displacements and velocities alike).
    pub observe_row: Vec<f64>,
    /// ΦᵀΦ, so that ‖U‖² = qᵀ(ΦᵀΦ)q without rebuilding U (the convergence integrand).
    pub gram: DMatrix<f64>,
}

/// Natural frequencies of the reduced basis by family, in Hz (`worker modes`).
#[derive(Clone, Debug, Serialize)]
pub struct ModeReport {
    pub preset: &'static str,
    pub axial: Vec<f64>,
    pub torsional: Vec<f64>,
    pub lateral: Vec<f64>,
    /// The rigid-body modes: the axial translation (in the basis) and the spin (the
    /// imposed rotation Ωt, Option B of §3.5).
    pub rigid: Vec<f64>,
    pub boundary_conditions: serde_json::Value,
}

fn mode_count(v: f64) -> Option<usize> {
    if v == ALL_MODES {
        None
    } else {
        Some(v as usize)
    }
}

impl Model {
    pub fn new(preset: Preset, params: ModelParams) -> Result<Model, ModelError> {
        params.validate()?;
        let mesh = Mesh::new(&params);
        let axial_fam = assembly::axial(&mesh, &params);
        let torsion_fam = assembly::torsional(&mesh, &params);
        let gravity = assembly::gravity_loads(&mesh, &params);
        let ea: Vec<f64> = mesh
            .sections
            .iter()
            .map(|s| params.young * s.area)
            .collect();
        let lengths: Vec<f64> = (0..mesh.n_elements())
            .map(|e| mesh.element_length(e))
            .collect();
        let prestress = prestress::solve(&axial_fam, &gravity, params.f_c, &ea, &lengths)?;
        let axial = modes::family_basis(&axial_fam, 1, mode_count(params.n_axial_modes))?;
        let torsional = modes::family_basis(&torsion_fam, 0, mode_count(params.n_torsional_modes))?;

        let bit_node = mesh.n_nodes() - 1;
        let obs_node = mesh.nearest_node(params.x_observe);
        let row = |b: &FamilyBasis, node: usize| -> Vec<f64> {
            match b.row_of(node) {
                Some(r) => b.shapes.row(r).iter().copied().collect(),
                None => vec![0.0; b.n_modes()],
            }
        };
        let (na, nt) = (axial.n_modes(), torsional.n_modes());
        let zeros = |n: usize| vec![0.0; n];
        let concat = |a: Vec<f64>, b: Vec<f64>| -> Vec<f64> { a.into_iter().chain(b).collect() };

        let omega2 = concat(axial.omega2.clone(), torsional.omega2.clone());
        let (alpha, beta) = (params.alpha_damping, params.beta_damping);
        let damping = omega2.iter().map(|w2| alpha + beta * w2).collect();
        // Constant loads: +f_c on the bit (it balances the static reaction, §3.4) and
        // the Rayleigh mass damping of the imposed spin, −αΩ M 1, on the torsional DOFs
        // (damping acts on the total velocity, as with Option A of §3.5).
        let bit_axial = row(&axial, bit_node);
        let axial_load: Vec<f64> = bit_axial.iter().map(|phi| phi * params.f_c).collect();
        let spin_drag =
            torsional.shapes.transpose() * &torsion_fam.mass_row_sums * (-alpha * params.omega);
        let load = concat(axial_load, spin_drag.iter().copied().collect());
        let bit_torsion = row(&torsional, bit_node);
        let system = ReducedSystem {
            stiffness: omega2,
            damping,
            load,
            bit: [concat(bit_axial, zeros(nt)), concat(zeros(na), bit_torsion)],
            bit_offset: [0.0, params.omega],
        };
        let v0 = DVector::from_element(axial_fam.nodes.len(), params.v0_axial);
        let qd_axial = axial.shapes.transpose() * &axial_fam.mass * v0;
        let initial_velocity = concat(qd_axial.iter().copied().collect(), zeros(nt));
        let gram = block_gram(&axial, &torsional);
        Ok(Model {
            preset,
            law: TuckerWang::from_params(&params),
            observe_row: concat(row(&axial, obs_node), zeros(nt)),
            params,
            mesh,
            prestress,
            axial,
            torsional,
            system,
            initial_velocity,
            gram,
        })
    }

    pub fn n_modes(&self) -> usize {
        self.system.n()
    }

    pub fn mode_report(&self) -> ModeReport {
        ModeReport {
            preset: self.preset.name(),
            axial: self.axial.flexible_hz(),
            torsional: self.torsional.flexible_hz(),
            lateral: vec![],
            rigid: vec![0.0, 0.0],
            boundary_conditions: serde_json::json!({
                "axial": "free-free (constant hook load at the top)",
                "torsional": "fixed-free (rotation Ωt imposed at the top)",
            }),
        }
    }
}

/// ΦᵀΦ of the block-diagonal basis [axial, torsional].
fn block_gram(axial: &FamilyBasis, torsional: &FamilyBasis) -> DMatrix<f64> {
    let (na, nt) = (axial.n_modes(), torsional.n_modes());
    let mut g = DMatrix::zeros(na + nt, na + nt);
    g.view_mut((0, 0), (na, na))
        .copy_from(&(axial.shapes.transpose() * &axial.shapes));
    g.view_mut((na, na), (nt, nt))
        .copy_from(&(torsional.shapes.transpose() * &torsional.shapes));
    g
}

impl Family {
    pub fn name(self) -> &'static str {
        match self {
            Family::Axial => "axial",
            Family::Torsional => "torsional",
        }
    }
}
