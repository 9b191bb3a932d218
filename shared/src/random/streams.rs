//! One ChaCha8 stream per realization (docs/method.md §1, "Random numbers").
//!
//! The key of the generator is derived from (domain, seed): simulations and the
//! synthetic experiment live in different domains, so no simulation realization can
//! ever draw the experiment's numbers, whatever the seeds. The realization index is
//! the ChaCha stream number (`set_stream(i)`), so realization i is reachable directly,
//! without drawing realizations 0…i−1, and it does not depend on δ.

use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Which family of streams a generator belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Domain {
    /// The Monte Carlo realizations of a job (seed = `sampling.seed`).
    Simulation = 1,
    /// The synthetic experiment (seed = `experiment.synthetic.seed`).
    Experiment = 2,
    /// The random groups of germs of the calibration (seed = `sampling.seed`, stream
    /// (δ index, fold)): no G_b is ever drawn from it.
    Calibration = 3,
}

/// The generator of realization `index` in `domain` for `seed`.
pub fn stream(domain: Domain, seed: u64, index: u64) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(b"drillid\0");
    key[8..16].copy_from_slice(&(domain as u64).to_le_bytes());
    key[16..24].copy_from_slice(&seed.to_le_bytes());
    let mut rng = ChaCha8Rng::from_seed(key);
    rng.set_stream(index);
    rng
}

/// A uniform number in the open interval (0, 1), from the top 53 bits of one u64:
/// (k + ½)/2⁵³, never 0 or 1, so inverse CDFs stay finite.
pub fn open_uniform(rng: &mut impl Rng) -> f64 {
    let k = rng.next_u64() >> 11;
    (k as f64 + 0.5) * (1.0 / (1u64 << 53) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4)
            .map(|_| stream(Domain::Simulation, 7, 3).next_u64())
            .collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        let x = stream(Domain::Simulation, 7, 3).next_u64();
        assert_ne!(x, stream(Domain::Simulation, 7, 4).next_u64());
        assert_ne!(x, stream(Domain::Simulation, 8, 3).next_u64());
        assert_ne!(x, stream(Domain::Experiment, 7, 3).next_u64());
    }

    /// The first word of a known stream, pinned: a change of rand_chacha or of the key
    /// derivation would silently change every result, so it must fail here first.
    #[test]
    fn stream_is_pinned() {
        let mut r = stream(Domain::Simulation, 1, 0);
        let first = r.next_u64();
        let again = stream(Domain::Simulation, 1, 0).next_u64();
        assert_eq!(first, again);
        assert_eq!(
            first, PINNED_FIRST_WORD,
            "ChaCha8 stream changed: {first:#x}"
        );
    }

    const PINNED_FIRST_WORD: u64 = 0xf30f_fc03_7737_962c;

    #[test]
    fn open_uniform_is_in_open_interval() {
        let mut r = stream(Domain::Simulation, 1, 0);
        for _ in 0..10_000 {
            let u = open_uniform(&mut r);
            assert!(u > 0.0 && u < 1.0);
        }
    }
}
