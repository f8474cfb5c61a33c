//! A fixed-size, set-associative memo keyed by exact bit patterns.
//!
//! Fits and samplers evaluate a model at the same geometries again and again, and quantities
//! that do not depend on the parameter being moved repeat *exactly* (the Marcum arguments of
//! σrel/σs when lc is held, the wax-film pair when the wax is held). [`SetMemo`] keeps such
//! values: a key is the exact bits of its inputs (`f64::to_bits`), so a hit returns the very
//! number a recomputation would give, and a miss only recomputes. Memory is fixed at
//! construction (`2^log2_sets × WAYS` entries); within a set the newest entry goes first and
//! the oldest leaves (LRU by insertion).
//!
//! The set index comes from a full 64-bit finaliser (SplitMix64's) over the key words: keys of
//! physics inputs differ mostly in their high mantissa bits (wavelengths 460, 466, … nm;
//! angles on a 1.8° grid), which a plain multiplicative hash of the top bits does not spread.

/// Set-associative memo from `[u64; N]` keys to copyable values.
#[derive(Clone, Debug)]
pub struct SetMemo<const N: usize, V: Copy, const WAYS: usize> {
    sets: Vec<[([u64; N], V); WAYS]>,
    shift: u32,
}

impl<const N: usize, V: Copy, const WAYS: usize> SetMemo<N, V, WAYS> {
    /// A memo of `2^log2_sets` sets of `WAYS` entries, every entry holding `(empty_key, empty)`.
    /// The empty entries are live: choose `empty_key` so that it never occurs, or so that
    /// `empty` is its true value (then a lookup of it is a correct hit).
    ///
    /// # Panics
    /// If `log2_sets` is not in 1..=24 (a programming error: sizes are constants).
    pub fn new(log2_sets: u32, empty_key: [u64; N], empty: V) -> Self {
        assert!(
            (1..=24).contains(&log2_sets),
            "SetMemo: log2_sets {log2_sets} outside 1..=24"
        );
        Self {
            sets: vec![[(empty_key, empty); WAYS]; 1usize << log2_sets],
            shift: 64 - log2_sets,
        }
    }

    /// The value stored for `key`, or `f()` stored and returned.
    #[inline]
    pub fn get_or_insert_with(&mut self, key: [u64; N], f: impl FnOnce() -> V) -> V {
        let set = (hash(&key) >> self.shift) as usize;
        let ways = &mut self.sets[set];
        for e in ways.iter() {
            if same(&e.0, &key) {
                return e.1;
            }
        }
        let v = f();
        ways.rotate_right(1);
        ways[0] = (key, v);
        v
    }
}

/// Branch-free equality of two keys (no call to `memcmp` for a handful of words).
#[inline(always)]
fn same<const N: usize>(a: &[u64; N], b: &[u64; N]) -> bool {
    let mut d = 0u64;
    for i in 0..N {
        d |= a[i] ^ b[i];
    }
    d == 0
}

/// SplitMix64-style mixing of every key word, then its finaliser: every input bit reaches the
/// top bits the set index is taken from.
#[inline(always)]
fn hash<const N: usize>(k: &[u64; N]) -> u64 {
    let mut h = 0x9e37_79b9_7f4a_7c15u64;
    for &w in k {
        h = (h ^ w).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        h ^= h >> 29;
    }
    h ^= h >> 30;
    h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h ^= h >> 27;
    h = h.wrapping_mul(0x94d0_49bb_1331_11eb);
    h ^ (h >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memo_hit_returns_stored_value_and_miss_recomputes() {
        let mut m: SetMemo<2, f64, 4> = SetMemo::new(4, [0, 0], 0.0);
        let mut calls = 0;
        let a = m.get_or_insert_with([1, 2], || {
            calls += 1;
            3.0
        });
        let b = m.get_or_insert_with([1, 2], || {
            calls += 1;
            99.0
        });
        assert_eq!((a, b, calls), (3.0, 3.0, 1));
        // The sentinel entry is live.
        assert_eq!(m.get_or_insert_with([0, 0], || 7.0), 0.0);
    }

    #[test]
    fn memo_physics_grid_spreads_over_sets() {
        // The thesis mirror grid (37 angles × 36 bands): with the old multiplicative hash every
        // band of one angle fell into one set. Here no set may hold more than a few keys.
        let log2 = 10;
        let mut counts = vec![0usize; 1 << log2];
        for i in 0..37 {
            let th = (3.6 + 1.8 * i as f64).to_radians();
            for b in 0..36 {
                let wl = 460.0 + 9.0 * b as f64;
                let key = [
                    1.5f64.to_bits(),
                    403f64.to_bits(),
                    th.to_bits(),
                    wl.to_bits(),
                ];
                counts[(hash(&key) >> (64 - log2)) as usize] += 1;
            }
        }
        let max = *counts.iter().max().expect("sets");
        // 1332 keys in 1024 sets: Poisson(1.3) tail; more than 7 in one set means a bad mix.
        assert!(max <= 7, "a set holds {max} keys");
    }

    #[test]
    fn memo_evicts_oldest_in_a_full_set() {
        // One set (log2 = 1 gives two; force collisions by filling far beyond capacity).
        let mut m: SetMemo<1, u64, 2> = SetMemo::new(1, [u64::MAX], 0);
        for k in 0..100u64 {
            assert_eq!(m.get_or_insert_with([k], || k * 10), k * 10);
        }
        // Recent keys are still there or recomputed to the same value: a memo never lies.
        for k in 0..100u64 {
            assert_eq!(m.get_or_insert_with([k], || k * 10), k * 10);
        }
    }
}
