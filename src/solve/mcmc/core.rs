//! The red–blue sweep shared by the plain and the tempered ensemble, and the start-up checks.

use super::error::McmcError;
use super::moves::{Fitted, MoveSet};
use super::rng::{KeyPrefix, StreamRng, TAG_STEP, TAG_WALKER};
use nalgebra::DMatrix;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// What to do when the target returns NaN (or +∞) for a proposal.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum NanPolicy {
    /// Reject the proposal, count it, keep the first offending position, and report it as a
    /// [`crate::solve::mcmc::SamplerWarning::NanProposals`] (default).
    #[default]
    Reject,
    /// Stop with [`McmcError::NanLogDensity`]; the step is undone, so the state stays valid.
    Raise,
}

/// How walkers of one group are evaluated. Results are identical in every mode (each walker's
/// random numbers depend only on (seed, step, temperature, walker)), so this is a speed choice.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum Parallelism {
    /// Threads when one group's evaluations take ≳ 100 µs in total (timed on the initial
    /// walkers), otherwise serial: for cheap targets thread hand-off costs more than it saves.
    #[default]
    Auto,
    /// Always one thread.
    Serial,
    /// Always rayon's thread pool.
    Threads,
}

/// Log target at inverse temperature β from the log prior and log likelihood. Outside the prior's
/// support it is −∞; at β = 0 the likelihood does not enter (so `0·(−∞)` never arises).
#[inline]
pub(crate) fn tempered(lp: f64, ll: f64, beta: f64) -> f64 {
    if lp == f64::NEG_INFINITY {
        f64::NEG_INFINITY
    } else if beta == 0.0 {
        lp
    } else {
        lp + beta * ll
    }
}

/// A value a target may not return: NaN or +∞.
#[inline]
pub(crate) fn is_bad(v: f64) -> bool {
    v.is_nan() || v == f64::INFINITY
}

/// Reusable buffers for [`sweep`].
#[derive(Clone, Debug, Default)]
pub(crate) struct Scratch {
    groups: Vec<usize>,
    active: Vec<usize>,
    complement: Vec<usize>,
    buf: Vec<f64>,
    results: Vec<WalkerResult>,
    fitted: Fitted,
}

#[derive(Clone, Copy, Debug, Default)]
struct WalkerResult {
    accept: bool,
    bad: bool,
    lp: f64,
    ll: f64,
}

/// What one sweep did.
#[derive(Clone, Debug, Default)]
pub(crate) struct SweepOutcome {
    pub move_index: usize,
    pub accepted: usize,
    pub bad_count: usize,
    /// First walker whose proposal gave NaN/+∞, with the proposal.
    pub first_bad: Option<(usize, Vec<f64>)>,
}

/// The ensemble's walkers, borrowed for one sweep.
pub(crate) struct WalkersMut<'a> {
    pub dim: usize,
    pub pos: &'a mut [f64],
    pub lp: &'a mut [f64],
    pub ll: &'a mut [f64],
    pub accepted: &'a mut [u64],
}

/// One red–blue update of every walker at inverse temperature `beta`.
///
/// `eval(x)` returns `(log prior, log likelihood)`; the plain sampler returns `(ln p, 0)` and uses
/// β = 1. `key` is `[seed, step, temperature]`. With `stop_on_bad` the sweep returns right after
/// the group in which a NaN/+∞ appeared (the caller restores its snapshot).
#[allow(clippy::too_many_arguments)] // internal; the arguments are one sweep's inputs
pub(crate) fn sweep<E>(
    w: WalkersMut<'_>,
    beta: f64,
    eval: &E,
    moves: &MoveSet,
    key: [u64; 3],
    parallel: bool,
    stop_on_bad: bool,
    scratch: &mut Scratch,
) -> SweepOutcome
where
    E: Fn(&[f64]) -> (f64, f64) + Sync,
{
    let d = w.dim;
    let n = w.lp.len();
    let Scratch {
        groups,
        active,
        complement,
        buf,
        results,
        fitted,
    } = scratch;
    let mut srng = StreamRng::new(&[TAG_STEP, key[0], key[1], key[2]]);
    let move_index = moves.draw(&mut srng);
    let mv = &moves.entries()[move_index].0;
    let k = mv.n_groups();
    groups.clear();
    groups.extend((0..n).map(|i| i % k));
    srng.shuffle(groups);
    let mut out = SweepOutcome {
        move_index,
        ..Default::default()
    };
    for g in 0..k {
        active.clear();
        complement.clear();
        for (i, &gi) in groups.iter().enumerate() {
            if gi == g {
                active.push(i);
            } else {
                complement.push(i);
            }
        }
        buf.resize(active.len() * d, 0.0);
        let pos: &[f64] = w.pos;
        let (lp, ll): (&[f64], &[f64]) = (w.lp, w.ll);
        let comp: &[usize] = complement;
        mv.prepare(pos, comp, d, fitted);
        let fit: &Fitted = fitted;
        let walker_key = KeyPrefix::new(&[TAG_WALKER, key[0], key[1], key[2]]);
        let work = |(&i, q): (&usize, &mut [f64])| -> WalkerResult {
            let mut rng = walker_key.stream(&[i as u64]);
            let x = &pos[i * d..(i + 1) * d];
            let f = mv.propose(x, pos, comp, fit, &mut rng, q);
            // Drawn for every walker (the stream stays the same), its logarithm taken only
            // when the decision needs it: ln u < 0 ≤ a accepts without it (u ∈ (0, 1)).
            let u = rng.uniform();
            if f == f64::NEG_INFINITY {
                return WalkerResult::default();
            }
            let (lpn, lln) = eval(q);
            if is_bad(lpn) || (lpn != f64::NEG_INFINITY && is_bad(lln)) {
                return WalkerResult {
                    bad: true,
                    ..Default::default()
                };
            }
            let tn = tempered(lpn, lln, beta);
            let to = tempered(lp[i], ll[i], beta);
            let a = f + tn - to;
            WalkerResult {
                accept: a >= 0.0 || u.ln() < a,
                bad: false,
                lp: lpn,
                ll: lln,
            }
        };
        if parallel {
            active
                .par_iter()
                .zip(buf.par_chunks_mut(d))
                .map(work)
                .collect_into_vec(results);
        } else {
            results.clear();
            results.extend(active.iter().zip(buf.chunks_mut(d)).map(work));
        }
        for (slot, &i) in active.iter().enumerate() {
            let r = results[slot];
            if r.accept {
                w.pos[i * d..(i + 1) * d].copy_from_slice(&buf[slot * d..(slot + 1) * d]);
                w.lp[i] = r.lp;
                w.ll[i] = r.ll;
                w.accepted[i] += 1;
                out.accepted += 1;
            }
            if r.bad {
                out.bad_count += 1;
                if out.first_bad.is_none() {
                    out.first_bad = Some((i, buf[slot * d..(slot + 1) * d].to_vec()));
                }
            }
        }
        if stop_on_bad && out.bad_count > 0 {
            return out;
        }
    }
    out
}

/// Check the initial walkers' shape and coordinates and flatten them (row-major).
pub(crate) fn flatten_initial(
    initial: &[Vec<f64>],
    dim: usize,
    offset: usize,
) -> Result<Vec<f64>, McmcError> {
    let mut flat = Vec::with_capacity(initial.len() * dim);
    for (w, x) in initial.iter().enumerate() {
        if x.len() != dim {
            return Err(McmcError::DimensionMismatch {
                walker: offset + w,
                got: x.len(),
                dim,
            });
        }
        for (p, &v) in x.iter().enumerate() {
            if !v.is_finite() {
                return Err(McmcError::NonFiniteCoordinate {
                    walker: offset + w,
                    param: p,
                    value: v,
                });
            }
        }
        flat.extend_from_slice(x);
    }
    Ok(flat)
}

/// Walker-count rules: ≥ 2·dim unless `live_dangerously`, and enough for every move.
pub(crate) fn check_walker_count(
    n_walkers: usize,
    dim: usize,
    moves: &MoveSet,
    live_dangerously: bool,
) -> Result<(), McmcError> {
    if dim == 0 {
        return Err(super::error::invalid(
            "dim",
            0,
            "the target must have at least one dimension",
        ));
    }
    if !live_dangerously && n_walkers < 2 * dim {
        return Err(McmcError::TooFewWalkers {
            n_walkers,
            dim,
            needed: 2 * dim,
        });
    }
    moves.check_walkers(n_walkers, dim)
}

/// emcee's `walkers_independent`: centre each parameter, scale it by its largest deviation and
/// then to unit norm, and require a condition number ≤ 10⁸.
pub(crate) fn check_independent(pos: &[f64], n: usize, dim: usize) -> Result<(), McmcError> {
    let mut m = DMatrix::<f64>::zeros(n, dim);
    for j in 0..dim {
        let mean = (0..n).map(|i| pos[i * dim + j]).sum::<f64>() / n as f64;
        let mut colmax: f64 = 0.0;
        for i in 0..n {
            let v = pos[i * dim + j] - mean;
            m[(i, j)] = v;
            colmax = colmax.max(v.abs());
        }
        if colmax == 0.0 || !colmax.is_finite() {
            return Err(McmcError::LinearlyDependentWalkers {
                condition: f64::INFINITY,
            });
        }
        let mut norm2 = 0.0;
        for i in 0..n {
            m[(i, j)] /= colmax;
            norm2 += m[(i, j)] * m[(i, j)];
        }
        let norm = norm2.sqrt();
        for i in 0..n {
            m[(i, j)] /= norm;
        }
    }
    let sv = m.singular_values();
    let (mut smax, mut smin) = (0.0f64, f64::INFINITY);
    for &s in sv.iter() {
        smax = smax.max(s);
        smin = smin.min(s);
    }
    // A matrix with fewer rows than columns has rank < dim: count the missing singular values.
    if n < dim {
        smin = 0.0;
    }
    let condition = if smin > 0.0 {
        smax / smin
    } else {
        f64::INFINITY
    };
    if condition.is_nan() || condition > 1e8 {
        return Err(McmcError::LinearlyDependentWalkers { condition });
    }
    Ok(())
}

/// Evaluate the initial walkers; return `(lp, ll, seconds per evaluation)`.
///
/// The first few are timed serially (for [`Parallelism::Auto`]); the rest run on the pool.
pub(crate) fn evaluate_initial<E>(pos: &[f64], dim: usize, eval: &E) -> (Vec<f64>, Vec<f64>, f64)
where
    E: Fn(&[f64]) -> (f64, f64) + Sync,
{
    let n = pos.len() / dim;
    let timed = n.min(4);
    let t0 = std::time::Instant::now();
    let mut res: Vec<(f64, f64)> = pos[..timed * dim].chunks(dim).map(eval).collect();
    let per_eval = t0.elapsed().as_secs_f64() / timed.max(1) as f64;
    let rest: Vec<(f64, f64)> = pos[timed * dim..].par_chunks(dim).map(eval).collect();
    res.extend(rest);
    let (lp, ll) = res.into_iter().unzip();
    (lp, ll, per_eval)
}

/// Decide whether a group update should use threads.
pub(crate) fn use_threads(p: Parallelism, seconds_per_eval: f64, group_size: usize) -> bool {
    match p {
        Parallelism::Serial => false,
        Parallelism::Threads => true,
        Parallelism::Auto => {
            rayon::current_num_threads() > 1 && seconds_per_eval * group_size as f64 > 1e-4
        }
    }
}

/// Serde helpers that store `f64` as its bit pattern: exact round trips in any format (JSON
/// cannot hold ±∞ or NaN, and text round-trips of floats are not guaranteed bit-exact).
pub(crate) mod f64_bits {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter().map(|x| x.to_bits()))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        let b: Vec<u64> = Vec::deserialize(d)?;
        Ok(b.into_iter().map(f64::from_bits).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_independent_flags_degenerate_walkers() {
        // 6 walkers in 2-D on a line.
        let line: Vec<f64> = (0..6)
            .flat_map(|i| [i as f64, 2.0 * i as f64 + 1.0])
            .collect();
        assert!(matches!(
            check_independent(&line, 6, 2),
            Err(McmcError::LinearlyDependentWalkers { .. })
        ));
        // A constant parameter.
        let flat: Vec<f64> = (0..6).flat_map(|i| [i as f64, 3.0]).collect();
        assert!(check_independent(&flat, 6, 2).is_err());
        // Scattered walkers pass.
        let ok: Vec<f64> = (0..6)
            .flat_map(|i| [i as f64, ((i * i) % 5) as f64])
            .collect();
        assert!(check_independent(&ok, 6, 2).is_ok());
    }

    #[test]
    fn tempered_handles_infinities() {
        assert_eq!(tempered(f64::NEG_INFINITY, 1.0, 0.5), f64::NEG_INFINITY);
        assert_eq!(tempered(-1.0, f64::NEG_INFINITY, 0.0), -1.0);
        assert_eq!(tempered(-1.0, -2.0, 0.5), -2.0);
    }
}
