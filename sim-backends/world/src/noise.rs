//! Seeded noise for the simulated devices: one ChaCha8 stream per device, derived from the
//! world seed and the order the device was added, so that a run is the same bit for bit for a
//! seed, on every platform.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// A device's noise source.
#[derive(Clone, Debug)]
pub struct Noise {
    rng: ChaCha8Rng,
}

impl Noise {
    /// The noise stream `stream` of world seed `seed`.
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        Noise { rng }
    }

    /// A normal sample of mean 0 and standard deviation `std` (0 when `std` is 0, without
    /// drawing, so that enabling noise on one quantity does not shift another's samples).
    pub fn gaussian(&mut self, std: f64) -> f64 {
        if std > 0.0 {
            let z: f64 = StandardNormal.sample(&mut self.rng);
            std * z
        } else {
            0.0
        }
    }
}
