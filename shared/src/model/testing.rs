//! What the model's tests share: the `seed` preset with a few parameters changed, and
//! a bit that is not there.

use std::collections::BTreeMap;

use super::Model;
use super::bit_rock::BitLoad;
use super::newmark::PointLaw;
use super::params::{ModelParams, ParamValue, Preset};

/// The `seed` preset with `overrides` (name, value).
pub fn seed(overrides: &[(&str, f64)]) -> Model {
    let o: BTreeMap<String, ParamValue> = overrides
        .iter()
        .map(|(k, v)| (k.to_string(), ParamValue::Number(*v)))
        .collect();
    Model::new(
        Preset::Seed,
        ModelParams::for_preset(Preset::Seed, &o).unwrap(),
    )
    .unwrap()
}

/// No bit: the bit carries no load.
pub struct Free;

impl PointLaw for Free {
    fn load(&self, _v: [f64; 2]) -> BitLoad {
        BitLoad {
            f_x: 0.0,
            t_x: 0.0,
            jacobian: [[0.0; 2]; 2],
            on_bottom: false,
        }
    }
}
