//! Named model parameters: every number of the drill-string model has a name, a unit,
//! a default and a one-line meaning, so that a job can override any of them by name
//! (`--param f_c=90000`, `"params": {"f_c": 90000}`) and a realization can record the
//! values it actually used (docs/model.md §1 and decisions D1–D15).
//!
//! The table is written once, in the `parameters!` invocation below; the struct, the
//! lookup by name and the documentation table are generated from it so they cannot
//! drift apart.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// What the user may give for one parameter: a number, or the word `all` for a
/// count of modes (meaning: keep every mode of that family, i.e. no reduction).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ParamValue {
    /// A value in the parameter's unit.
    Number(f64),
    /// A word: only `all`, and only for a count of modes, is accepted.
    Word(String),
}

/// Errors of parameter handling; each names the parameter at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// No parameter has this name.
    #[error("unknown model parameter '{0}' (`worker params` lists them all)")]
    Unknown(String),
    /// The value given is not admissible.
    #[error("model parameter '{name}': {reason}")]
    Invalid {
        /// The parameter.
        name: String,
        /// Why its value is refused.
        reason: String,
    },
    /// No preset has this name.
    #[error("unknown preset '{0}' (known: {known})", known = Preset::known_names())]
    UnknownPreset(String),
}

/// The error of a parameter `name` that is not admissible, and why.
fn invalid(name: &str, reason: &str) -> Result<(), ParamError> {
    Err(ParamError::Invalid {
        name: name.into(),
        reason: reason.into(),
    })
}

/// One row of the parameter table.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct ParamInfo {
    /// The parameter's name, as a job or `--param` gives it.
    pub name: &'static str,
    /// Its unit (`1` for a number without one, a switch or a count).
    pub unit: &'static str,
    /// Its default value, in that unit.
    pub default: f64,
    /// What it is, in one line.
    pub meaning: &'static str,
}

/// Value meaning "every mode of the family" for the mode-count parameters.
pub const ALL_MODES: f64 = -1.0;

macro_rules! parameters {
    ($( $name:ident [$unit:literal] = $default:expr ; $meaning:literal )*) => {
        /// The resolved parameters of one model. Serialized as a flat name → value map.
        #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
        #[serde(deny_unknown_fields)]
        pub struct ModelParams { $( #[doc = $meaning] #[doc = concat!("Unit: ", $unit)] pub $name: f64, )* }

        impl Default for ModelParams {
            fn default() -> Self { Self { $( $name: $default, )* } }
        }

        impl ModelParams {
            /// The table of every parameter: name, unit, default, meaning.
            pub const TABLE: &'static [ParamInfo] = &[
                $( ParamInfo { name: stringify!($name), unit: $unit, default: $default, meaning: $meaning }, )*
            ];

            /// The value of a parameter by name.
            pub fn get(&self, name: &str) -> Option<f64> {
                match name { $( stringify!($name) => Some(self.$name), )* _ => None }
            }

            fn slot(&mut self, name: &str) -> Option<&mut f64> {
                match name { $( stringify!($name) => Some(&mut self.$name), )* _ => None }
            }
        }
    };
}

parameters! {
    l_dp [ "m" ] = 1400.0; "length of the drill pipe"
    l_dc [ "m" ] = 200.0; "length of the drill collar (bottom-hole assembly)"
    d_o_dp [ "m" ] = 0.127; "outside diameter of the drill pipe"
    d_i_dp [ "m" ] = 0.095; "inside diameter of the drill pipe"
    d_o_dc [ "m" ] = 0.2286; "outside diameter of the drill collar"
    d_i_dc [ "m" ] = 0.0762; "inside diameter of the drill collar"
    d_ch [ "m" ] = 0.3; "diameter of the borehole"
    element_length [ "m" ] = 10.0; "finite-element length (D5)"
    young [ "Pa" ] = 210e9; "elasticity modulus E"
    rho [ "kg/m^3" ] = 7850.0; "density of steel"
    poisson [ "1" ] = 0.29; "Poisson coefficient (G = E/(2(1+nu)))"
    k_s [ "1" ] = 6.0 / 7.0; "shear correction factor (not applied to torsion, D3)"
    gravity [ "m/s^2" ] = 9.81; "gravity acceleration"
    f_c [ "N" ] = 100e3; "initial (static) reaction of the rock on the bit, the mean weight on bit (D1)"
    omega [ "rad/s" ] = 5.24; "imposed rotational speed at the top"
    v0_axial [ "m/s" ] = 4.2e-3; "initial axial velocity of every node"
    a1 [ "m/s" ] = 3.429e-3; "bit-rock constant a1"
    a2 [ "m/(N s)" ] = 5.672e-8; "bit-rock constant a2"
    a3 [ "m/rad" ] = 1.374e-4; "bit-rock constant a3"
    a4 [ "N rad" ] = 9.537e6; "bit-rock constant a4"
    a5 [ "N m" ] = 1.475e3; "bit-rock constant a5"
    e_reg [ "rad/s" ] = 2.0; "regularization speed e of Z(w) = w/sqrt(w^2 + e^2)"
    u_contact [ "m/s" ] = 1e-5; "axial bit speed over which the bit-rock contact engages (D8 made continuous)"
    alpha_damping [ "1/s" ] = 0.01; "Rayleigh mass coefficient alpha of C = alpha M + beta K"
    beta_damping [ "s" ] = 3e-4; "Rayleigh stiffness coefficient beta of C = alpha M + beta K"
    n_axial_modes [ "1" ] = 3.0; "flexible free-free axial modes kept besides the rigid one (-1 or \"all\": no reduction)"
    n_torsional_modes [ "1" ] = 4.0; "fixed-free torsional modes kept (-1 or \"all\": no reduction)"
    dt [ "s" ] = 5e-5; "Newmark time step"
    t_end [ "s" ] = 250.0; "simulated time (from 0)"
    newmark_beta [ "1" ] = 0.25; "Newmark beta (average acceleration, D13)"
    newmark_gamma [ "1" ] = 0.5; "Newmark gamma (D13)"
    max_halvings [ "1" ] = 10.0; "how many times a step may be halved when its implicit solve fails (D13)"
    max_refinements [ "1" ] = 5.0; "how many times a realization whose solve fails is re-run from t = 0 at half the step (dt/2, dt/4, ...) before it is reported failed"
    x_observe [ "m" ] = 700.0; "depth at which the axial speed is observed (seed figure 1b)"
    n_lateral_modes [ "1" ] = 79.0; "lateral modes kept per bending plane, seed preset (0: bending planes off; -1 or \"all\": no reduction)"
    k_stab [ "N/m" ] = 17.5e6; "lateral stiffness of the stabilizer, on u_y and u_z, always active (part of K)"
    x_stab [ "m" ] = 1400.0; "depth of the stabilizer (must be a node)"
    fluid [ "1" ] = 1.0; "fluid-structure terms of section 4 in the seed preset (added mass, flow stiffness, axial flow load): 1 on, 0 off"
    rho_f [ "kg/m^3" ] = 1200.0; "density of the drilling fluid"
    u_i [ "m/s" ] = 4.0; "inlet fluid velocity down the drill pipe (the volume flow is conserved: 6.22 m/s in the collars, D7)"
    c_f [ "1" ] = 0.0125; "fluid friction coefficient C_f of the annular flow"
    k_fluid [ "N s/m^2" ] = 0.0; "extra linear viscous lateral damping k in c_v = rho_f D_o U_o C_f / 2 + k"
    buoyancy [ "1" ] = 0.0; "count buoyancy (rho - rho_f) A g in the prestress (D6): 1 on, 0 off"
    strain_axial_torsion [ "1" ] = 1.0; "finite-strain axial-torsion group E J u_x' theta_x'^2 of section 3.3, seed preset (D2); linearized it is the torsional geometric stiffness (N J/A)/l: 1 on, 0 off"
    strain_axial_lateral [ "1" ] = 1.0; "finite-strain axial-lateral group E A u_x' b^2 + E A b^4/4 of section 3.3 beyond K_g, seed preset (D2): 1 on, 0 off"
    strain_torsion_bending [ "1" ] = 1.0; "finite-strain torsion-bending group -2 E I theta_x'(theta_y' u_y' + theta_z' u_z') + E I theta_x'^2 b^2 of section 3.3, seed preset (D2): 1 on, 0 off"
    strain_form [ "1" ] = 0.0; "form of the finite strains (D2): 0 spin-invariant (v' = u_y', w' = u_z'; a rigid spin adds no strain energy), 1 the cos/sin form of section 3.3 with the whole angle theta_x (as S4; the torsion-bending group and the shear change)"
    k_ip [ "N/m" ] = 1e8; "stiffness of the borehole wall in an impact"
    mu_ip [ "1" ] = 5e-4; "rubbing friction coefficient against the borehole wall"
    rub_eps [ "rad/s" ] = 1e-3; "regularization speed of the rubbing torque sign, tanh(theta_x_dot / rub_eps) (D11)"
    v0_lateral [ "m/s" ] = 1e-3; "initial lateral velocity in y of the bottom-assembly nodes x >= l_dp, seed preset (D9)"
    impacts [ "1" ] = 1.0; "borehole impacts and rubbing torque of section 5, seed preset: 1 on, 0 off"
    gyroscopic [ "1" ] = 1.0; "gyroscopic/inertial coupling f_KE of section 3.2, seed preset: 1 on, 0 off"
    fixed_point_tol [ "1" ] = 1e-6; "relative tolerance of the Newmark fixed point on the modal accelerations (D13)"
    fixed_point_max_iter [ "1" ] = 50.0; "fixed-point iterations per step before the step is halved (D13)"
}

/// The model families a preset switches on. Its names are its serde names (kebab-case):
/// `Preset::parse`, a job's `model.preset` and the command line's `--preset` all read
/// them through serde, so there is one spelling of each.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// The axial–torsional bar model of docs/model.md §11.
    AxialTorsional,
    /// The full model of the seed.
    Seed,
}

impl Preset {
    /// Every preset, in the order an error lists them.
    pub const ALL: [Preset; 2] = [Preset::AxialTorsional, Preset::Seed];

    /// The preset of a name (its serde name); an unknown name is an error that lists
    /// the known ones.
    pub fn parse(name: &str) -> Result<Self, ParamError> {
        use serde::de::IntoDeserializer;
        use serde::de::value::{Error, StrDeserializer};
        let de: StrDeserializer<Error> = name.into_deserializer();
        Preset::deserialize(de).map_err(|_| ParamError::UnknownPreset(name.to_string()))
    }

    /// The name of the preset (its serde name; a test checks the two agree).
    pub fn name(self) -> &'static str {
        match self {
            Preset::AxialTorsional => "axial-torsional",
            Preset::Seed => "seed",
        }
    }

    /// "axial-torsional, seed": the names of [`Preset::ALL`], for messages.
    pub fn known_names() -> String {
        Preset::ALL.map(Preset::name).join(", ")
    }
}

impl std::str::FromStr for Preset {
    type Err = ParamError;

    fn from_str(name: &str) -> Result<Self, ParamError> {
        Preset::parse(name)
    }
}

impl ModelParams {
    /// The parameters of a preset with the user's overrides applied, checked.
    pub fn for_preset(
        preset: Preset,
        overrides: &BTreeMap<String, ParamValue>,
    ) -> Result<Self, ParamError> {
        let _ = preset; // Both presets share the table; the preset picks the families.
        let mut p = ModelParams::default();
        for (name, value) in overrides {
            p.set(name, value)?;
        }
        p.validate()?;
        Ok(p)
    }

    /// Set one parameter from a user value.
    pub fn set(&mut self, name: &str, value: &ParamValue) -> Result<(), ParamError> {
        let is_count = name.starts_with("n_") && name.ends_with("_modes");
        let v = match value {
            ParamValue::Number(v) => *v,
            ParamValue::Word(w) if is_count && w == "all" => ALL_MODES,
            ParamValue::Word(w) => {
                return Err(ParamError::Invalid {
                    name: name.into(),
                    reason: format!("expected a number, got '{w}'"),
                });
            }
        };
        let slot = self
            .slot(name)
            .ok_or_else(|| ParamError::Unknown(name.into()))?;
        *slot = v;
        Ok(())
    }

    /// Parse `KEY=VALUE` as given on the command line.
    pub fn parse_assignment(text: &str) -> Result<(String, ParamValue), ParamError> {
        let (k, v) = text.split_once('=').ok_or_else(|| ParamError::Invalid {
            name: text.into(),
            reason: "expected KEY=VALUE".into(),
        })?;
        let k = k.trim().to_string();
        let v = v.trim();
        let value = match v.parse::<f64>() {
            Ok(x) => ParamValue::Number(x),
            Err(_) => ParamValue::Word(v.to_string()),
        };
        Ok((k, value))
    }

    /// Physical and numerical admissibility of every parameter, checked in a fixed order
    /// (the first fault is the one reported): finite numbers, signs, the geometry of the
    /// string and its mesh, the switches, the stabilizer's node, the mode counts, the
    /// solver's settings and the observation point.
    pub fn validate(&self) -> Result<(), ParamError> {
        self.check_finite()?;
        self.check_signs()?;
        self.check_geometry()?;
        self.check_switches()?;
        self.check_stabilizer()?;
        self.check_mode_counts()?;
        self.check_solver()?;
        self.check_observation()
    }

    /// Every parameter is a finite number.
    fn check_finite(&self) -> Result<(), ParamError> {
        for info in Self::TABLE {
            let v = self.get(info.name).unwrap_or(f64::NAN);
            if !v.is_finite() {
                return invalid(info.name, "must be a finite number");
            }
        }
        Ok(())
    }

    /// Lengths, material constants, the bit law's constants and the time step are > 0;
    /// loads, damping, inner diameters, the stabilizer, the fluid and the wall are ≥ 0.
    fn check_signs(&self) -> Result<(), ParamError> {
        let positive = [
            "l_dp",
            "l_dc",
            "d_o_dp",
            "d_o_dc",
            "d_ch",
            "element_length",
            "young",
            "rho",
            "k_s",
            "omega",
            "a1",
            "a2",
            "a3",
            "a4",
            "a5",
            "e_reg",
            "u_contact",
            "dt",
            "t_end",
            "newmark_gamma",
            "newmark_beta",
        ];
        for name in positive {
            if self.get(name).unwrap_or(0.0) <= 0.0 {
                return invalid(name, "must be > 0");
            }
        }
        for name in [
            "f_c",
            "gravity",
            "alpha_damping",
            "beta_damping",
            "d_i_dp",
            "d_i_dc",
            "k_stab",
            "rho_f",
            "u_i",
            "c_f",
            "k_fluid",
            "k_ip",
            "mu_ip",
        ] {
            if self.get(name).unwrap_or(-1.0) < 0.0 {
                return invalid(name, "must be >= 0");
            }
        }
        Ok(())
    }

    /// Hollow sections inside the borehole, an admissible Poisson coefficient, and each
    /// section a whole number of elements.
    fn check_geometry(&self) -> Result<(), ParamError> {
        if self.d_i_dp >= self.d_o_dp {
            return invalid("d_i_dp", "must be smaller than d_o_dp");
        }
        if self.d_i_dc >= self.d_o_dc {
            return invalid("d_i_dc", "must be smaller than d_o_dc");
        }
        if self.d_o_dc >= self.d_ch || self.d_o_dp >= self.d_ch {
            return invalid("d_ch", "the borehole must be wider than the string");
        }
        if !(-1.0 < self.poisson && self.poisson < 0.5) {
            return invalid("poisson", "must lie in (-1, 0.5)");
        }
        for (name, len) in [("l_dp", self.l_dp), ("l_dc", self.l_dc)] {
            let n = len / self.element_length;
            if (n - n.round()).abs() > 1e-9 * n.max(1.0) || n.round() < 1.0 {
                return invalid(name, "must be a whole number (>= 1) of element_length");
            }
        }
        Ok(())
    }

    /// The on/off switches are 0 or 1, and `strain_form` one of its two forms.
    fn check_switches(&self) -> Result<(), ParamError> {
        for name in [
            "fluid",
            "buoyancy",
            "strain_axial_torsion",
            "strain_axial_lateral",
            "strain_torsion_bending",
            "impacts",
            "gyroscopic",
        ] {
            let v = self.get(name).unwrap_or(-1.0);
            if v != 0.0 && v != 1.0 {
                return invalid(name, "is a switch: 0 (off) or 1 (on)");
            }
        }
        if self.strain_form != 0.0 && self.strain_form != 1.0 {
            return invalid(
                "strain_form",
                "is 0 (spin-invariant, the default) or 1 (the cos/sin form of section 3.3)",
            );
        }
        Ok(())
    }

    /// The stabilizer sits on an interior node of the mesh.
    fn check_stabilizer(&self) -> Result<(), ParamError> {
        let stab_elements = self.x_stab / self.element_length;
        if !(self.x_stab > 0.0 && self.x_stab < self.length())
            || (stab_elements - stab_elements.round()).abs() > 1e-9 * stab_elements.max(1.0)
        {
            return invalid(
                "x_stab",
                "must be an interior node of the mesh (a whole number of element_length in (0, L))",
            );
        }
        Ok(())
    }

    /// Mode counts are whole numbers (≥ 1, or ≥ 0 for the lateral planes), or "all".
    fn check_mode_counts(&self) -> Result<(), ParamError> {
        for name in ["n_axial_modes", "n_torsional_modes", "n_lateral_modes"] {
            let v = self.get(name).unwrap_or(0.0);
            // n_lateral_modes = 0 switches the bending planes off in the seed preset.
            let least = if name == "n_lateral_modes" { 0.0 } else { 1.0 };
            if v != ALL_MODES && (v < least || v.fract() != 0.0) {
                let msg = if least == 0.0 {
                    "must be a whole number >= 0, or \"all\""
                } else {
                    "must be a whole number >= 1, or \"all\""
                };
                return invalid(name, msg);
            }
        }
        Ok(())
    }

    /// The fixed point, the rubbing regularization, the halvings and re-runs, Newmark's
    /// unconditional stability (D13) and the time step.
    fn check_solver(&self) -> Result<(), ParamError> {
        if !(self.fixed_point_tol > 0.0 && self.fixed_point_tol < 1.0) {
            return invalid("fixed_point_tol", "must lie in (0, 1)");
        }
        if self.fixed_point_max_iter < 1.0 || self.fixed_point_max_iter.fract() != 0.0 {
            return invalid("fixed_point_max_iter", "must be a whole number >= 1");
        }
        if self.rub_eps.is_nan() || self.rub_eps <= 0.0 {
            return invalid("rub_eps", "must be > 0");
        }
        if self.max_halvings < 0.0 || self.max_halvings > 30.0 || self.max_halvings.fract() != 0.0 {
            return invalid("max_halvings", "must be a whole number in 0..=30");
        }
        if self.max_refinements < 0.0
            || self.max_refinements > 10.0
            || self.max_refinements.fract() != 0.0
        {
            return invalid("max_refinements", "must be a whole number in 0..=10");
        }
        if self.newmark_gamma < 0.5
            || self.newmark_beta < 0.25 * (0.5 + self.newmark_gamma).powi(2) - 1e-12
        {
            return invalid(
                "newmark_beta",
                "Newmark is unconditionally stable only for gamma >= 1/2 and beta >= (gamma + 1/2)^2/4",
            );
        }
        if self.dt > 0.1 || self.dt * 1e9 < self.t_end {
            return invalid("dt", "must lie in (t_end/1e9, 0.1] s");
        }
        Ok(())
    }

    /// The observation point lies on the string.
    fn check_observation(&self) -> Result<(), ParamError> {
        if !(0.0..=self.l_dp + self.l_dc).contains(&self.x_observe) {
            return invalid("x_observe", "must lie on the string, in [0, l_dp + l_dc]");
        }
        Ok(())
    }

    /// Rigidity modulus G = E / (2(1 + ν)).
    pub fn shear_modulus(&self) -> f64 {
        self.young / (2.0 * (1.0 + self.poisson))
    }

    /// Total length of the string.
    pub fn length(&self) -> f64 {
        self.l_dp + self.l_dc
    }

    /// The parameters as a name → value map (what a result records).
    pub fn to_map(&self) -> BTreeMap<String, f64> {
        Self::TABLE
            .iter()
            .map(|i| (i.name.to_string(), self.get(i.name).unwrap_or(f64::NAN)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_overrides_apply() {
        let mut o = BTreeMap::new();
        o.insert("f_c".to_string(), ParamValue::Number(90e3));
        o.insert(
            "n_torsional_modes".to_string(),
            ParamValue::Word("all".into()),
        );
        let p = ModelParams::for_preset(Preset::AxialTorsional, &o).unwrap();
        assert_eq!(p.f_c, 90e3);
        assert_eq!(p.n_torsional_modes, ALL_MODES);
    }

    #[test]
    fn unknown_and_bad_parameters_are_named() {
        let mut o = BTreeMap::new();
        o.insert("f_cc".to_string(), ParamValue::Number(1.0));
        let e = ModelParams::for_preset(Preset::AxialTorsional, &o).unwrap_err();
        assert!(e.to_string().contains("f_cc"), "{e}");
        let mut o = BTreeMap::new();
        o.insert("dt".to_string(), ParamValue::Number(-1.0));
        let e = ModelParams::for_preset(Preset::AxialTorsional, &o).unwrap_err();
        assert!(e.to_string().contains("dt"), "{e}");
        let mut o = BTreeMap::new();
        o.insert("f_c".to_string(), ParamValue::Word("all".into()));
        let e = ModelParams::for_preset(Preset::AxialTorsional, &o).unwrap_err();
        assert!(e.to_string().contains("f_c"), "{e}");
        assert!(
            Preset::parse("nope")
                .unwrap_err()
                .to_string()
                .contains("nope")
        );
    }

    /// The seed preset resolves (its modes exist); switches are 0 or 1 and the
    /// stabilizer sits on an interior node.
    #[test]
    fn seed_preset_and_new_parameters() {
        let p = ModelParams::for_preset(Preset::Seed, &BTreeMap::new()).unwrap();
        assert_eq!(p.n_lateral_modes, 79.0);
        assert_eq!(
            (p.k_stab, p.x_stab, p.rho_f, p.u_i),
            (17.5e6, 1400.0, 1200.0, 4.0)
        );
        for (name, v) in [
            ("fluid", 0.5),
            ("buoyancy", 2.0),
            ("x_stab", 1405.0),
            ("x_stab", 1600.0),
            ("k_stab", -1.0),
            ("n_lateral_modes", 0.5),
            ("impacts", 0.5),
            ("rub_eps", 0.0),
            ("fixed_point_max_iter", 0.0),
        ] {
            let mut o = BTreeMap::new();
            o.insert(name.to_string(), ParamValue::Number(v));
            let e = ModelParams::for_preset(Preset::Seed, &o).unwrap_err();
            assert!(e.to_string().contains(name), "{e}");
        }
        let mut o = BTreeMap::new();
        o.insert(
            "n_lateral_modes".to_string(),
            ParamValue::Word("all".into()),
        );
        let p = ModelParams::for_preset(Preset::Seed, &o).unwrap();
        assert_eq!(p.n_lateral_modes, ALL_MODES);
    }

    /// Each preset's name is its serde name and parses back; nothing else parses, and the
    /// error lists the names.
    #[test]
    fn preset_names_are_the_serde_names() {
        for p in Preset::ALL {
            assert_eq!(
                serde_json::to_string(&p).unwrap(),
                format!("\"{}\"", p.name())
            );
            assert_eq!(Preset::parse(p.name()), Ok(p));
            assert_eq!(p.name().parse::<Preset>(), Ok(p));
        }
        for bad in [
            "cubic",
            "Seed",
            "axial_torsional",
            "AxialTorsional",
            "",
            " seed",
        ] {
            assert_eq!(
                Preset::parse(bad).unwrap_err().to_string(),
                format!("unknown preset '{bad}' (known: axial-torsional, seed)")
            );
        }
    }

    #[test]
    fn every_parameter_has_a_unit_and_meaning() {
        for i in ModelParams::TABLE {
            assert!(!i.unit.is_empty() && !i.meaning.is_empty(), "{}", i.name);
        }
        let p = ModelParams::default();
        assert_eq!(p.to_map().len(), ModelParams::TABLE.len());
    }
}
