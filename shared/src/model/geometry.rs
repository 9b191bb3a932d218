//! The string's geometry: two tubular sections (drill pipe over drill collar) cut into
//! equal finite elements (docs/model.md §1, decision D5). Axis x points down,
//! x = 0 at the top, x = L at the bit.
//!
//! Why equal elements of 10 m: the low modes are converged at that size and each bending
//! plane keeps at least the paper's 79 modes (D5); every length the model places on the
//! mesh (l_dp, l_dc, x_stab) must then be a whole number of elements, which
//! `ModelParams::validate` checks.

use super::params::ModelParams;
use std::f64::consts::PI;

/// Section properties of one tube (docs/model.md §1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Section {
    /// Outside diameter D_o, m.
    pub d_o: f64,
    /// Inside diameter D_i, m.
    pub d_i: f64,
    /// Cross-section area A.
    pub area: f64,
    /// Second moment of area I.
    pub inertia: f64,
    /// Polar moment J = 2I.
    pub polar: f64,
}

impl Section {
    /// The section of a tube of outside and inside diameters `d_o`, `d_i` (m).
    pub fn tube(d_o: f64, d_i: f64) -> Self {
        let area = PI * (d_o * d_o - d_i * d_i) / 4.0;
        let inertia = PI * (d_o.powi(4) - d_i.powi(4)) / 64.0;
        Section {
            d_o,
            d_i,
            area,
            inertia,
            polar: 2.0 * inertia,
        }
    }
}

/// The finite-element mesh: node positions and the section of each element.
#[derive(Clone, Debug)]
pub struct Mesh {
    /// x of every node, top (0) to bit (L).
    pub x: Vec<f64>,
    /// Section of element e, between nodes e and e + 1.
    pub sections: Vec<Section>,
}

impl Mesh {
    /// The mesh of `p`: `l_dp` of pipe over `l_dc` of collar in elements of
    /// `element_length`.
    pub fn new(p: &ModelParams) -> Self {
        let pipe = Section::tube(p.d_o_dp, p.d_i_dp);
        let collar = Section::tube(p.d_o_dc, p.d_i_dc);
        let n_pipe = (p.l_dp / p.element_length).round() as usize;
        let n_collar = (p.l_dc / p.element_length).round() as usize;
        let n_el = n_pipe + n_collar;
        let x = (0..=n_el).map(|i| i as f64 * p.element_length).collect();
        let sections = (0..n_el)
            .map(|e| if e < n_pipe { pipe } else { collar })
            .collect();
        Mesh { x, sections }
    }

    /// The number of nodes (161 by default).
    pub fn n_nodes(&self) -> usize {
        self.x.len()
    }

    /// The number of elements (160 by default).
    pub fn n_elements(&self) -> usize {
        self.sections.len()
    }

    /// The length of element e, m.
    pub fn element_length(&self, e: usize) -> f64 {
        self.x[e + 1] - self.x[e]
    }

    /// The node nearest to depth x.
    pub fn nearest_node(&self, x: f64) -> usize {
        let mut best = 0;
        for (i, xi) in self.x.iter().enumerate() {
            if (xi - x).abs() < (self.x[best] - x).abs() {
                best = i;
            }
        }
        best
    }

    /// The string's weight in air, W = Σ ρ A l g.
    pub fn weight(&self, p: &ModelParams) -> f64 {
        (0..self.n_elements())
            .map(|e| p.rho * self.sections[e].area * self.element_length(e) * p.gravity)
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: f64, b: f64) -> f64 {
        ((a - b) / b).abs()
    }

    /// Section table of docs/model.md §1 (values computed independently there).
    #[test]
    fn section_properties_match_the_spec_table() {
        let p = ModelParams::default();
        let pipe = Section::tube(p.d_o_dp, p.d_i_dp);
        let collar = Section::tube(p.d_o_dc, p.d_i_dc);
        assert!(rel(pipe.area, 5.5795e-3) < 1e-4);
        assert!(rel(pipe.inertia, 8.7716e-6) < 1e-4);
        assert!(rel(collar.area, 3.6483e-2) < 1e-4);
        assert!(rel(collar.polar, 2.6479e-4) < 1e-4);
        assert!(rel(p.rho * pipe.area, 43.80) < 1e-3);
        assert!(rel(p.shear_modulus() * pipe.polar, 1.4279e6) < 1e-4);
    }

    #[test]
    fn mesh_and_weight() {
        let p = ModelParams::default();
        let m = Mesh::new(&p);
        assert_eq!(m.n_elements(), 160);
        assert_eq!(m.n_nodes(), 161);
        assert_eq!(m.nearest_node(700.0), 70);
        assert!(rel(m.weight(&p), 1.16343e6) < 1e-4, "{}", m.weight(&p));
    }
}
