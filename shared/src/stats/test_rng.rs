//! Random test data for the unit tests of `stats`: a ChaCha8 generator
//! (`rand_chacha`, the generator of the crate's own streams) seeded by a number, and
//! standard normals by `statrs` (ziggurat).
//!
//! Why library generators: the tests' data then come from code that is tested and
//! pinned elsewhere, not from a generator of the tests' own; and a test that needs
//! independent draws gets them by seed, in a fixed order.

use rand::SeedableRng;
use rand::distr::Distribution;
use rand_chacha::ChaCha8Rng;
use statrs::distribution::Normal;

/// A seeded stream of standard normal numbers.
pub struct TestRng {
    rng: ChaCha8Rng,
    normal: Normal,
}

impl TestRng {
    pub fn new(seed: u64) -> Self {
        TestRng {
            rng: ChaCha8Rng::seed_from_u64(seed),
            normal: Normal::standard(),
        }
    }

    /// The next standard normal number.
    pub fn normal(&mut self) -> f64 {
        self.normal.sample(&mut self.rng)
    }
}
