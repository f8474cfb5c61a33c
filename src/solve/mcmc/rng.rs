//! Counter-based random streams: one independent generator per (seed, step, walker, …) key.
//!
//! Every random number the samplers draw comes from a [`StreamRng`] built from a key that names
//! *where* it is used (a domain tag, the run seed, the step number, the temperature and the
//! walker). A walker's update therefore depends only on its key and the positions it reads, not
//! on which thread ran it or in which order, so results are bit-identical for any thread count
//! and a run resumed from a saved state continues exactly as if it had never stopped; no RNG
//! state needs saving.
//!
//! The generator is xoshiro256++ (Blackman & Vigna 2018, public domain), seeded through
//! SplitMix64 from a hash of the key. It is implemented here rather than taken from `rand`
//! because `rand` documents `StdRng`/`SmallRng` as *not* reproducible across its versions, and
//! stored chains must stay reproducible. Normal deviates use the Marsaglia polar method for the
//! same reason.

/// Domain tags keep the streams of different uses apart even when the other key parts agree.
pub(crate) const TAG_STEP: u64 = 0x5354_4550; // "STEP": move choice, group shuffle
pub(crate) const TAG_WALKER: u64 = 0x5741_4c4b; // "WALK": one walker's proposal and accept
pub(crate) const TAG_SWAP: u64 = 0x5357_4150; // "SWAP": tempering swaps of one pair
pub(crate) const TAG_AM: u64 = 0x4144_4d45; // "ADME": adaptive Metropolis step

/// SplitMix64 finaliser (Steele, Lea & Flood 2014): a bijective 64-bit mixer.
#[inline]
pub(crate) fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The hashed leading part of a key: streams that share it (every walker of one sweep) hash it
/// once. `KeyPrefix::new(a).stream(b)` is exactly `StreamRng::new(a ++ b)`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct KeyPrefix(u64);

impl KeyPrefix {
    /// The prefix `key`.
    #[inline]
    pub(crate) fn new(key: &[u64]) -> Self {
        Self(0x6A09_E667_F3BC_C908).extend(key)
    }

    /// This prefix followed by `rest`.
    #[inline]
    fn extend(self, rest: &[u64]) -> Self {
        Self(
            rest.iter()
                .fold(self.0, |h, &k| splitmix64(h ^ splitmix64(k))),
        )
    }

    /// The stream of this prefix followed by `rest`.
    #[inline]
    pub(crate) fn stream(self, rest: &[u64]) -> StreamRng {
        StreamRng::from_hash(self.extend(rest).0)
    }
}

/// xoshiro256++ generator for one key.
#[derive(Clone, Debug)]
pub(crate) struct StreamRng {
    s: [u64; 4],
    /// A spare normal deviate from the polar method.
    spare: Option<f64>,
}

impl StreamRng {
    /// The stream for `key` (order matters: `[a, b]` and `[b, a]` are different streams).
    #[inline]
    pub(crate) fn new(key: &[u64]) -> Self {
        KeyPrefix::new(key).stream(&[])
    }

    /// The generator for a key whose hash `h` is complete.
    #[inline]
    fn from_hash(h: u64) -> Self {
        let mut s = [0u64; 4];
        for (i, si) in s.iter_mut().enumerate() {
            *si = splitmix64(h.wrapping_add((i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)));
        }
        if s == [0; 4] {
            s[0] = 1; // the one forbidden state; unreachable in practice
        }
        Self { s, spare: None }
    }

    /// Next 64 random bits.
    #[inline]
    pub(crate) fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform on the open interval (0, 1), so `ln u` is always finite.
    #[inline]
    pub(crate) fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) * (1.0 / 9_007_199_254_740_992.0)
    }

    /// Uniform integer in `0..n` (Lemire's multiply-shift; bias below n/2⁶⁴). `n` must be > 0.
    #[inline]
    pub(crate) fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }

    /// Standard normal deviate (Marsaglia polar method).
    #[inline]
    pub(crate) fn normal(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        loop {
            let u = 2.0 * self.uniform() - 1.0;
            let v = 2.0 * self.uniform() - 1.0;
            let s = u * u + v * v;
            if s < 1.0 && s > 0.0 {
                let f = (-2.0 * s.ln() / s).sqrt();
                self.spare = Some(v * f);
                return u * f;
            }
        }
    }

    /// Fisher–Yates shuffle.
    pub(crate) fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            let j = self.below(i + 1);
            v.swap(i, j);
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn mcmc_key_prefix_stream_equals_full_key_stream() {
        for split in 0..=5 {
            let key = [11u64, 0, u64::MAX, 7, 123_456_789];
            let mut a = StreamRng::new(&key);
            let mut b = KeyPrefix::new(&key[..split]).stream(&key[split..]);
            for _ in 0..16 {
                assert_eq!(a.next_u64(), b.next_u64(), "split {split}");
            }
        }
    }

    use super::*;

    #[test]
    fn stream_rng_reference_vector_xoshiro() {
        // xoshiro256++ reference: state [1, 2, 3, 4] gives 41943041, 58720359, 3588806011781223.
        let mut r = StreamRng {
            s: [1, 2, 3, 4],
            spare: None,
        };
        assert_eq!(r.next_u64(), 41_943_041);
        assert_eq!(r.next_u64(), 58_720_359);
        assert_eq!(r.next_u64(), 3_588_806_011_781_223);
    }

    #[test]
    fn stream_rng_keys_order_sensitive() {
        let a = StreamRng::new(&[1, 2]).next_u64();
        let b = StreamRng::new(&[2, 1]).next_u64();
        let c = StreamRng::new(&[1, 2]).next_u64();
        assert_ne!(a, b);
        assert_eq!(a, c);
    }

    #[test]
    fn stream_rng_uniform_and_normal_moments() {
        let mut r = StreamRng::new(&[7]);
        let n = 200_000;
        let (mut su, mut sz, mut szz) = (0.0, 0.0, 0.0);
        let mut hits = [0usize; 5];
        for _ in 0..n {
            let u = r.uniform();
            assert!(u > 0.0 && u < 1.0);
            su += u;
            let z = r.normal();
            sz += z;
            szz += z * z;
            hits[r.below(5)] += 1;
        }
        let nf = n as f64;
        // Tolerances are ~5 standard errors.
        assert!((su / nf - 0.5).abs() < 5.0 * (1.0 / 12.0f64 / nf).sqrt());
        assert!((sz / nf).abs() < 5.0 / nf.sqrt());
        assert!((szz / nf - 1.0).abs() < 5.0 * (2.0 / nf).sqrt());
        for h in hits {
            assert!((h as f64 / nf - 0.2).abs() < 5.0 * (0.16 / nf).sqrt());
        }
    }
}
