//! The unit tests' numbers: one linear congruential generator (Knuth's MMIX constants),
//! uniform in [0, 1), so each test's data is fixed by its seed.

/// The next number of the sequence `seed` holds.
pub(crate) fn uniform(seed: &mut u64) -> f64 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (*seed >> 11) as f64 / (1u64 << 53) as f64
}
