//! Marcum Q-function Q₁(a, b), its complement P₁ = 1 − Q₁, and the exponentially scaled
//! modified Bessel functions e^{−x}I₀(x), e^{−x}I₁(x).
//!
//! # Definition
//!
//! Q₁(a, b) = ∫_b^∞ x exp(−(x² + a²)/2) I₀(a x) dx, for a, b ≥ 0: the probability that a 2-D
//! Gaussian vector of unit variance per axis and mean at distance `a` from the origin lies
//! **outside** the disc of radius `b`. P₁ = 1 − Q₁ is the probability of lying inside; SPEC §4
//! uses it for the relevant roughness σrel² = σs²·P₁(√2 π lc sinθi/λ, √2 π lc/λ).
//!
//! # Method (positive-term Bessel series, no cancellation)
//!
//! With z = ab and the Skellam identity (Pr(K − J = d) for independent Poisson K, J),
//!
//! - Q₁(a, b) = e^{−(b−a)²/2} Σ_{d≥0} (a/b)^d · e^{−z} I_d(z),
//! - P₁(a, b) = e^{−(b−a)²/2} Σ_{d≥1} (b/a)^d · e^{−z} I_d(z),
//!
//! both valid for all a, b > 0 and both sums of positive terms. The one with the smaller value
//! is summed directly (Q₁ when b > a, unless that gives Q₁ > ½; P₁ otherwise) and the other is
//! 1 minus it, so each is returned to full relative precision, including tiny tails down to
//! the underflow threshold. The ratios r_d = I_d/I_{d−1} come from the backward recurrence
//! r_d = 1/(2d/z + r_{d+1}) (Miller's algorithm in ratio form, stable for the minimal solution
//! I_d), started at the Amos lower bound r̂ = z/(d + √(d² + z²)) at a depth N chosen so that the
//! start error is damped by e^{−45} and the neglected terms are below e^{−45} of the largest;
//! the sum is accumulated by Horner's rule in the same backward pass. The cost is O(N) with
//! N ≈ √(90 ab) for large ab (about 100 steps for typical roughness arguments).
//!
//! e^{−x}I₀ and e^{−x}I₁ are piecewise Chebyshev interpolants (four pieces, 12–29 terms)
//! whose coefficients were computed with mpmath (`validation/reference/roughness/
//! make_bessel_chebyshev.py`, which also checks that the block here is what it generates).
//!
//! # Accuracy
//!
//! At most 2.2e-15 relative for both Q₁ and P₁ over a 370-point grid with a, b from 0 to 1500
//! (tails down to 1e-300, the near-diagonal a ≈ b, a ≫ b, b ≫ a), against a 40-digit mpmath
//! evaluation (`validation/reference/roughness/`); SciPy's non-central χ² agrees to ~1e-14 in
//! the bulk and ~1e-10 in far tails. Results below ~1e-308 underflow to 0. Two roundings that
//! large arguments would otherwise amplify are compensated: the exponent −(b − a)²/2 is carried
//! in double-double, and the rounding of ρ = a/b (raised to powers d ~ 1000) is corrected to
//! first order. Like any function with a Gaussian tail, the *condition number* with respect to
//! the inputs grows as b·|b − a|: an input that is itself rounded carries that error along.
//!
//! # Derivatives
//!
//! ∂Q₁/∂a = b e^{−(a²+b²)/2} I₁(ab), ∂Q₁/∂b = −b e^{−(a²+b²)/2} I₀(ab) (and P₁ the negatives),
//! applied by the generic [`marcum_q1_t`] / [`marcum_p1_t`] through [`Real::chain`].
//!
//! References: J. I. Marcum, *IRE Trans. Inf. Theory* 6 (1960) 59; A. Gil, J. Segura,
//! N. M. Temme, "Computation of the Marcum Q-function", *ACM TOMS* 40 (2014) 20; D. E. Amos,
//! *Math. Comp.* 28 (1974) 239 (bounds on I_{ν+1}/I_ν); Abramowitz & Stegun 9.6.10, 9.7.1.

use crate::scalar::Real;

/// Exponent margin (e^{−45} ≈ 2.9e-20) for the series depth in [`marcum_q1_p1`].
const DEPTH_MARGIN: f64 = 45.0;
/// Below e^{−745.2} a double underflows to 0.
const LN_UNDERFLOW: f64 = -745.2;

/// Σ a_j y^j by second-order Horner (even and odd powers in y², two independent chains: half
/// the latency of plain Horner for the same operations). |y| ≤ 1 and the coefficients decay, so
/// it is as accurate as Horner.
#[inline]
fn poly(a: &[f64], y: f64) -> f64 {
    let y2 = y * y;
    let mut i = a.len();
    let (mut e, mut o) = (0.0, 0.0);
    if i % 2 == 1 {
        i -= 1;
        e = a[i];
    }
    while i >= 2 {
        i -= 2;
        o = o * y2 + a[i + 1];
        e = e * y2 + a[i];
    }
    e + y * o
}

/// Below this argument e^{−x}I_n is a Chebyshev series on the unit piece [⌊x⌋, ⌊x⌋ + 1]; above
/// it √x·e^{−x}I_n is one in t = `BESSEL_SPLIT`/x (must match the generator's `SPLIT`).
const BESSEL_SPLIT: f64 = 24.0;

/// Piecewise polynomial evaluation shared by e^{−x}I₀ and e^{−x}I₁ (x ≥ 0, finite): a unit piece
/// below [`BESSEL_SPLIT`] (picked by truncating x: no search), the 1/x form above it. Unit pieces
/// need 10–17 terms where the former [0, 4], [4, 10], [10, 25] Chebyshev pieces needed 25–29;
/// with Horner's rule instead of Clenshaw's e^{−x}I₀ costs a third of what it did (it dominates
/// the GHS renormalization K, SPEC §5).
#[inline]
fn scaled_bessel_pieces(x: f64, unit: &[&[f64]; 24], tail: &[f64]) -> f64 {
    if x < BESSEL_SPLIT {
        // 0 ≤ x < 24, so the truncation is the piece index.
        let k = x as usize;
        poly(unit[k], 2.0 * (x - k as f64) - 1.0)
    } else {
        poly(tail, 2.0 * BESSEL_SPLIT / x - 1.0) / x.sqrt()
    }
}

/// e^{−|x|} I₀(x), the exponentially scaled modified Bessel function of order 0 (even in x).
///
/// Piecewise Chebyshev interpolants (unit pieces [k, k + 1] below 24 in x and [24, ∞) in
/// 24/x for √x e^{−x}I₀), re-expanded in powers for Horner's rule; coefficients computed with
/// mpmath by
/// `validation/reference/roughness/make_bessel_chebyshev.py`; about 2 ulp against SciPy.
/// Never panics; NaN in gives NaN out; ±∞ gives 0.
pub fn bessel_i0e(x: f64) -> f64 {
    let x = x.abs();
    if x.is_nan() {
        return f64::NAN;
    }
    if x.is_infinite() {
        return 0.0;
    }
    if x == 0.0 {
        return 1.0;
    }
    scaled_bessel_pieces(x, &POLY_I0E_UNIT, &POLY_I0E_TAIL)
}

/// e^{−|x|} I₁(x), the exponentially scaled modified Bessel function of order 1 (odd in x).
///
/// As [`bessel_i0e`]; on [0, 1] the interpolant is of e^{−x}I₁(x)/x (½ at 0), so small
/// arguments keep full relative precision. Never panics; NaN in gives NaN out; ±∞ gives ±0.
pub fn bessel_i1e(x: f64) -> f64 {
    let s = if x < 0.0 { -1.0 } else { 1.0 };
    let x = x.abs();
    if x.is_nan() {
        return f64::NAN;
    }
    if x.is_infinite() {
        return s * 0.0;
    }
    let v = if x < 1.0 {
        x * poly(POLY_I1E_UNIT[0], 2.0 * x - 1.0)
    } else {
        scaled_bessel_pieces(x, &POLY_I1E_UNIT, &POLY_I1E_TAIL)
    };
    s * v
}

// BEGIN GENERATED CHEBYSHEV
// generated by validation/reference/roughness/make_bessel_chebyshev.py; do not edit
/// Power-series coefficients in y = 2(x - k) - 1 of the Chebyshev interpolant of e^{-x} I0(x) on [k, k + 1], k = 0 .. 23.
const POLY_I0E_UNIT: [&[f64]; 24] = [
    &[
        0.6450352704491501,
        -0.24430723363213916,
        0.08304841601985166,
        -0.021971607611816876,
        0.004669854274347775,
        -0.0008248229422797964,
        0.00012434480112765301,
        -1.633227297212497e-05,
        1.8993942696612778e-06,
        -1.9811583453404922e-07,
        1.872859845047027e-08,
        -1.6185955611610936e-09,
        1.2881973966747852e-10,
        -9.499117181653414e-12,
        6.526309580574465e-13,
        -4.2588656043883594e-14,
        2.571539272566679e-15,
    ],
    &[
        0.36743360905415834,
        -0.07419711081661634,
        0.01884527312323103,
        -0.004286503611521432,
        0.0008345522833140864,
        -0.000139411688207834,
        2.023313614913222e-05,
        -2.585913229363394e-06,
        2.9463417217491207e-07,
        -3.0247490735624335e-08,
        2.8234780984089934e-09,
        -2.415174938605398e-10,
        1.9056111429556828e-11,
        -1.395321773480485e-12,
        9.676655950848603e-14,
        -6.184138275703728e-15,
    ],
    &[
        0.27004644161220276,
        -0.03173089604046809,
        0.005536215543670719,
        -0.0009970224516895974,
        0.0001681333330228879,
        -2.5632214079104803e-05,
        3.50007136905052e-06,
        -4.287025377172094e-07,
        4.7359104394011994e-08,
        -4.750216207253291e-09,
        4.3549997500367613e-10,
        -3.672347122674613e-11,
        2.8641651919719253e-12,
        -2.0772298086882867e-13,
        1.4287971717198806e-14,
        -9.069546803989396e-16,
    ],
    &[
        0.22280243801077915,
        -0.01770123070386459,
        0.002157759044680509,
        -0.0002925670654393353,
        4.0269218469986544e-05,
        -5.341863454633557e-06,
        6.633348769580546e-07,
        -7.605398412460562e-08,
        8.014320814076536e-09,
        -7.76416484842484e-10,
        6.933681145020245e-11,
        -5.728205559992488e-12,
        4.396647912828002e-13,
        -3.197833561384715e-14,
        2.141200502496684e-15,
    ],
    &[
        0.1941982776283823,
        -0.011619727665445086,
        0.0010610076577922064,
        -0.00010949216617149764,
        1.1937026274939018e-05,
        -1.319459914988552e-06,
        1.4313176226540417e-07,
        -1.4880500153257986e-08,
        1.4608324700247818e-09,
        -1.3436654537995405e-10,
        1.1543574712150047e-11,
        -9.259432047399703e-13,
        6.945784787644157e-14,
        -4.958744353743404e-15,
        3.272181365553407e-16,
    ],
    &[
        0.17448325638192988,
        -0.00839112368258668,
        0.0006114480000034191,
        -5.016609812437702e-05,
        4.381485766792312e-06,
        -3.9685364805402144e-07,
        3.645941174027972e-08,
        -3.3250323304643514e-09,
        2.9540259920360393e-10,
        -2.520636070955293e-11,
        2.0464426792887685e-12,
        -1.5729177704773457e-13,
        1.1596285164525065e-14,
        -7.938971522839253e-16,
    ],
    &[
        0.15980484901763226,
        -0.006433101646933978,
        0.00039080763647152144,
        -2.659713620185485e-05,
        1.9207913237851198e-06,
        -1.4432243581090562e-07,
        1.1142200672329828e-08,
        -8.72596117764099e-10,
        6.832303854189262e-11,
        -5.271150639290601e-12,
        3.9563675344861095e-13,
        -2.8619402907335673e-14,
        2.0113403358142985e-15,
        -1.3279601167614388e-16,
    ],
    &[
        0.14831583007739552,
        -0.00513730926442065,
        0.0002679677730677551,
        -1.5610448751920942e-05,
        9.61359999634884e-07,
        -6.142263111831576e-08,
        4.03587358758801e-09,
        -2.70945455739953e-10,
        1.8443353499953853e-11,
        -1.2605394701301497e-12,
        8.556996879911442e-14,
        -5.78414946310008e-15,
        3.756235268726693e-16,
    ],
    &[
        0.1390018430548476,
        -0.004226243980125871,
        0.00019327853278946697,
        -9.855081135401762e-06,
        5.299438046589425e-07,
        -2.9477928283378993e-08,
        1.6820097851154246e-09,
        -9.802346313449731e-11,
        5.813946594550015e-12,
        -3.4933889225581987e-13,
        2.113016517473727e-14,
        -1.290894136117351e-15,
        7.719674386405291e-17,
    ],
    &[
        0.13125126081426788,
        -0.003556506579693051,
        0.0001448552943875547,
        -6.571600831032718e-06,
        3.1397990736521624e-07,
        -1.5488285707172277e-08,
        7.819029855537012e-10,
        -4.0225411421894095e-11,
        2.1039992720018894e-12,
        -1.1167245025036768e-13,
        5.998845307793899e-15,
        -3.2789907500375535e-16,
        1.7798341270383248e-17,
    ],
    &[
        0.12466966945908617,
        -0.0030470022889088964,
        0.0001118860863441107,
        -4.573464590997955e-06,
        1.9672315353609036e-07,
        -8.726641155330042e-09,
        3.955701022420917e-10,
        -1.8237901793999897e-11,
        8.532352165876776e-13,
        -4.0455385648248396e-14,
        1.956000266153602e-15,
        -9.498963212788017e-17,
    ],
    &[
        0.1189895130094226,
        -0.0026486739406234236,
        8.855256674458413e-05,
        -3.294329176043981e-06,
        1.288994886587478e-07,
        -5.197810128329662e-09,
        2.1397930530862623e-10,
        -8.948698906674804e-12,
        3.791578467142173e-13,
        -1.6254010775289116e-14,
        7.086252729472821e-16,
        -3.1058089807981726e-17,
    ],
    &[
        0.1140219294622889,
        -0.0023302492358190053,
        7.15103080029937e-05,
        -2.4412185228876788e-06,
        8.762195305008272e-08,
        -3.23976344743552e-09,
        1.2222097198188825e-10,
        -4.68038259732807e-12,
        1.8140516924794447e-13,
        -7.104647093231355e-15,
        2.822865993504521e-16,
        -1.127068625656936e-17,
    ],
    &[
        0.10962924801942035,
        -0.002070936364331335,
        5.87332257697631e-05,
        -1.8526083219089916e-06,
        6.1424952306727e-08,
        -2.0973425173309402e-09,
        7.30401452182839e-11,
        -2.5807450332694056e-12,
        9.223249420059787e-14,
        -3.327992789666606e-15,
        1.2160382665129672e-16,
        -4.462522933136432e-18,
    ],
    &[
        0.105708407377795,
        -0.0018564239951560351,
        4.893993389281996e-05,
        -1.4347121185098498e-06,
        4.420266851990106e-08,
        -1.4021721227061944e-09,
        4.5353163483804706e-11,
        -1.4878581998699578e-12,
        4.9350778312743904e-14,
        -1.6569977915754522e-15,
        5.591335030007847e-17,
    ],
    &[
        0.1021805065232921,
        -0.0016765704051441637,
        4.129031778979347e-05,
        -1.1306740129574653e-06,
        3.253482485804427e-08,
        -9.637361861570219e-10,
        2.9103012371385867e-11,
        -8.911802150861022e-13,
        2.7583424796282767e-14,
        -8.635576685997613e-16,
        2.7168262175157212e-17,
    ],
    &[
        0.09898397306486703,
        -0.0015240079917202853,
        3.521644221297241e-05,
        -9.047422592304229e-07,
        2.4421864809247898e-08,
        -6.785425527098175e-10,
        1.921686191982335e-11,
        -5.517749519744364e-13,
        1.601061893757851e-14,
        -4.696359423525617e-16,
        1.3843264061367562e-17,
    ],
    &[
        0.09606995511180381,
        -0.0013932684558858094,
        3.0324097942674702e-05,
        -7.337169710914509e-07,
        1.8651166304149222e-08,
        -4.879607782857971e-10,
        1.3011340237821407e-11,
        -3.5170380157760123e-13,
        9.605782586346858e-15,
        -2.6509236396087534e-16,
        7.351890199636306e-18,
    ],
    &[
        0.0933991284499885,
        -0.0012802165174327022,
        2.6333289695249045e-05,
        -6.021253156773287e-07,
        1.4463544241349268e-08,
        -3.575441227103423e-10,
        9.007492487964577e-12,
        -2.300128255638275e-13,
        5.934034597220161e-15,
        -1.546313864458587e-16,
        4.04951647414347e-18,
    ],
    &[
        0.09093943209515648,
        -0.0011816730004208156,
        2.304107652890225e-05,
        -4.993964732425567e-07,
        1.1370222876726084e-08,
        -2.663983057716842e-10,
        6.360362660035514e-12,
        -1.5391146362032292e-13,
        3.762442429364416e-15,
        -9.287266141802743e-17,
        2.3040241594988216e-18,
    ],
    &[
        0.08866442901574524,
        -0.0010951577608290014,
        2.0297700572505243e-05,
        -4.181528780160463e-07,
        9.048635095235256e-09,
        -2.0148688307043222e-10,
        4.571646480025559e-12,
        -1.0512560915166923e-13,
        2.4418668120211754e-15,
        -5.725929891091384e-17,
        1.3495053736748397e-18,
    ],
    &[
        0.08655209768366086,
        -0.001018710522667649,
        1.7990862273792152e-05,
        -3.5314659162723396e-07,
        7.281151086056661e-09,
        -1.5446899230595606e-10,
        3.3390511434956606e-12,
        -7.314618456509426e-14,
        1.6205229604724143e-15,
        -3.614514253229057e-17,
    ],
    &[
        0.08458392667483063,
        -0.0009507635834498803,
        1.6035127791990753e-05,
        -3.0058013804560836e-07,
        5.9180007385215065e-09,
        -1.1988629058417553e-10,
        2.4744947012317367e-12,
        -5.175717394902828e-14,
        1.0946604507720724e-15,
        -2.3309774562000477e-17,
    ],
    &[
        0.08274422638165628,
        -0.0008900497958336695,
        1.4364649033914859e-05,
        -2.5766280699700135e-07,
        4.854252597343281e-09,
        -9.40933035380571e-11,
        1.8582420298607975e-12,
        -3.7187426263836436e-14,
        7.524097793704425e-16,
        -1.5327793197524698e-17,
    ],
];
/// Power-series coefficients in y = 2t - 1 of the Chebyshev interpolant of sqrt(x) e^{-x} I0(x), t = 24/x on [24, inf).
const POLY_I0E_TAIL: [f64; 12] = [
    0.3999936403552845,
    0.0010640899331539845,
    1.3021813826707873e-05,
    3.0189908623092055e-07,
    1.0534738737573185e-08,
    4.982119061989967e-10,
    3.008888367680425e-11,
    2.234135437813691e-12,
    1.984881695396846e-13,
    2.0726389429766982e-14,
    2.695932115151003e-15,
    3.855079028290661e-16,
];
/// Power-series coefficients in y = 2(x - k) - 1 of the Chebyshev interpolant of e^{-x} I1(x) on [k, k + 1], k = 0 .. 23 (on [0, 1]: of e^{-x} I1(x) / x).
const POLY_I1E_UNIT: [&[f64]; 24] = [
    &[
        0.3128416063697434,
        -0.13706874547520842,
        0.039506286173109285,
        -0.008731833007178641,
        0.0015750827102777294,
        -0.00024045336777365749,
        3.183932681414974e-05,
        -3.7232561291835253e-06,
        3.898746052673843e-07,
        -3.696233649248832e-08,
        3.2013748227181296e-09,
        -2.552181575247416e-10,
        1.8844988439899645e-11,
        -1.2961136811416168e-12,
        8.458180205717064e-14,
        -5.111247660707664e-15,
    ],
    &[
        0.21903938742092569,
        0.0011839816763077762,
        -0.006873748545897566,
        0.0023899146549915032,
        -0.0005595645987642315,
        0.00010338594557882298,
        -1.596964906210243e-05,
        2.1282335407809008e-06,
        -2.4982066060391925e-07,
        2.6222030310683007e-08,
        -2.4899075063735426e-09,
        2.1588721510440551e-10,
        -1.7221671768294062e-11,
        1.2724759861857887e-12,
        -8.89369464985395e-14,
        5.720406458963413e-15,
    ],
    &[
        0.20658464953126657,
        -0.009586033865785217,
        -0.00044591916646686587,
        0.0003480442124935414,
        -8.818880776815693e-05,
        1.636864234907427e-05,
        -2.5017641590117564e-06,
        3.290431348244892e-07,
        -3.8144787269464524e-08,
        3.95977732613588e-09,
        -3.7241649931708994e-10,
        3.2024955223842855e-11,
        -2.536547745734884e-12,
        1.8626505769073756e-13,
        -1.2946688658688415e-14,
        8.288080401725707e-16,
    ],
    &[
        0.18739997660305,
        -0.009070194525142553,
        0.0004023566520444694,
        2.9586682320553568e-05,
        -1.3149416075851287e-05,
        2.6181550688945822e-06,
        -4.0142090410471635e-07,
        5.217514878067612e-08,
        -5.961165484169473e-09,
        6.103199640567647e-10,
        -5.6700397139555604e-11,
        4.8235575222567576e-12,
        -3.7862517655583143e-13,
        2.8039247968713183e-14,
        -1.90395584254772e-15,
    ],
    &[
        0.17095882229749212,
        -0.00737569703427626,
        0.00040405466076321627,
        -1.3995955971986026e-05,
        -1.257572874871343e-06,
        3.9812123220100514e-07,
        -6.519524038126685e-08,
        8.492819349206689e-09,
        -9.57763772057025e-10,
        9.650498173806483e-11,
        -8.829695403915211e-12,
        7.410164533699049e-13,
        -5.748435664107472e-14,
        4.2129271113802874e-15,
        -2.8359684184842667e-16,
    ],
    &[
        0.15770100901675652,
        -0.005945331682573002,
        0.0003104514112571574,
        -1.5114211990117207e-05,
        4.129492862456544e-07,
        4.065929353750326e-08,
        -1.0091040855290465e-08,
        1.4014065590103969e-09,
        -1.5831195984849235e-10,
        1.5727438811565596e-11,
        -1.4139116085098761e-12,
        1.1670261423775136e-13,
        -9.068607068135344e-15,
        6.449204020879461e-16,
    ],
    &[
        0.14693864572376428,
        -0.004869871101047891,
        0.0002312248192603924,
        -1.1230805611586685e-05,
        4.775669656750397e-07,
        -1.06160276278293e-08,
        -1.0741449714525643e-09,
        2.2057206035999843e-10,
        -2.6557683497467516e-11,
        2.6423884310201243e-12,
        -2.3397981243076823e-13,
        1.895109125678413e-14,
        -1.4451007248583788e-15,
        1.0109528679830962e-16,
    ],
    &[
        0.1380412115485542,
        -0.00406543817214963,
        0.00017430508055624197,
        -7.919568754840504e-06,
        3.471336882839261e-07,
        -1.2992148075988698e-08,
        2.426380126710188e-10,
        2.4148222705461547e-11,
        -4.2480829102838105e-12,
        4.508349656821662e-13,
        -3.9993725891789854e-14,
        3.240791249832902e-15,
        -2.380468357809654e-16,
    ],
    &[
        0.13054935509459586,
        -0.0034531298489680028,
        0.0001341480459770588,
        -5.615530698129974e-06,
        2.3516452179291155e-07,
        -9.293810863582754e-09,
        3.096814559892784e-10,
        -5.00031353606609e-12,
        -4.744850878036967e-13,
        7.325987164895512e-14,
        -6.945253443089593e-15,
        5.636435526081121e-16,
        -4.0713211319532e-17,
    ],
    &[
        0.12413824765488178,
        -0.0029770854021428325,
        0.00010542568940135863,
        -4.05976157211094e-06,
        1.590970502896131e-07,
        -6.105449880842245e-09,
        2.1874724585121176e-10,
        -6.5614222614541725e-12,
        9.384916775397776e-14,
        8.303557672520518e-15,
        -1.1677925009194364e-15,
        9.962040868135894e-17,
    ],
    &[
        0.11857566488126838,
        -0.0025994579435324548,
        8.444529879812289e-05,
        -2.9996793626939607e-06,
        1.094567419836033e-07,
        -3.97980002616234e-09,
        1.4023947452331943e-10,
        -4.585887003855892e-12,
        1.2504162134254748e-13,
        -1.6146300375830676e-15,
        -1.3525893992246463e-16,
        1.6710252834803956e-17,
    ],
    &[
        0.11369216512817576,
        -0.0022944636736450873,
        6.878659168832024e-05,
        -2.2631332667699044e-06,
        7.692138737566932e-08,
        -2.6300584911619435e-09,
        8.869751991712567e-11,
        -2.8821044538328898e-12,
        8.658655025611045e-14,
        -2.158662897047999e-15,
        2.49484095729233e-17,
    ],
    &[
        0.10936143099065089,
        -0.0020442080038070307,
        5.686299686566763e-05,
        -1.7402428984854473e-06,
        5.522431857579315e-08,
        -1.773111793635276e-09,
        5.669561540928014e-11,
        -1.7778743465994798e-12,
        5.352179158922284e-14,
        -1.4871836805644033e-15,
        3.421149306470212e-17,
    ],
    &[
        0.10548737529075769,
        -0.0018360034612522828,
        4.7617575838309146e-05,
        -1.3612087034545265e-06,
        4.0451527133439475e-08,
        -1.2208607787802473e-09,
        3.690971468250644e-11,
        -1.105014835468369e-12,
        3.2328713994038626e-14,
        -9.071975214091413e-16,
        2.3388318815771445e-17,
    ],
    &[
        0.10199555938748292,
        -0.0016606642595847554,
        4.0331661181758416e-05,
        -1.0810907703507632e-06,
        3.018094731570845e-08,
        -8.579341603883827e-10,
        2.4523075503741552e-11,
        -6.98246527293179e-13,
        1.9618909057773547e-14,
        -5.383405720120049e-16,
        1.4095131016621632e-17,
    ],
    &[
        0.09882736571300377,
        -0.0015114091339849898,
        3.4506273712047566e-05,
        -8.703954140931627e-07,
        2.28974630068279e-08,
        -6.145000374844928e-10,
        1.6626456227868013e-11,
        -4.498457473341418e-13,
        1.2081985448884514e-14,
        -3.2002793081467236e-16,
        8.235512220735261e-18,
    ],
    &[
        0.09593595708142647,
        -0.0013831422228683956,
        2.9787988657589347e-05,
        -7.093673407564626e-07,
        1.7636439287090552e-08,
        -4.479402095754942e-10,
        1.1491996781523228e-11,
        -2.9560519593416363e-13,
        7.577499964108701e-15,
        -1.926971806335215e-16,
        4.808602338566717e-18,
    ],
    &[
        0.09328341820003219,
        -0.0012719720641151105,
        2.5921796116125732e-05,
        -5.845076406582679e-07,
        1.3771558523759315e-08,
        -3.318246953866409e-10,
        8.087479117935896e-12,
        -1.980113492236434e-13,
        4.844274348174015e-15,
        -1.1802004617220967e-16,
        2.838862145008225e-18,
    ],
    &[
        0.0908386954151231,
        -0.001174883358651706,
        2.2720537801184932e-05,
        -4.864169617465399e-07,
        1.0888103015529268e-08,
        -2.4945421283253297e-10,
        5.787308823114089e-12,
        -1.3506830588938329e-13,
        3.1559500143553578e-15,
        -7.362411642379778e-17,
        1.7026839582976414e-18,
    ],
    &[
        0.08857608609431485,
        -0.0010895086943052065,
        2.004469768944683e-05,
        -4.0843469022875075e-07,
        8.706239819700877e-09,
        -1.9007395383991074e-10,
        4.205599956120283e-12,
        -9.371240204160023e-14,
        2.0935801061813843e-15,
        -4.678353267407526e-17,
        1.039320896627223e-18,
    ],
    &[
        0.08647411349408725,
        -0.0010139669585389802,
        1.7788783304408864e-05,
        -3.457637972541656e-07,
        7.0337662654203194e-09,
        -1.4662712530412924e-10,
        3.099885307701565e-12,
        -6.6055749296499e-14,
        1.4143972851273679e-15,
        -3.02646228531248e-17,
    ],
    &[
        0.08451467663832556,
        -0.0009467470735724801,
        1.5871982724028768e-05,
        -2.9489738294385247e-07,
        5.736461162902673e-09,
        -1.1440035728243125e-10,
        2.315004735847924e-12,
        -4.725027674327003e-14,
        9.698096728435834e-16,
        -1.991536966509348e-17,
    ],
    &[
        0.08268239950793088,
        -0.000886623072281917,
        1.423164696371711e-05,
        -2.5323613214055867e-07,
        4.719137832624261e-09,
        -9.019234105552345e-11,
        1.7498943695283657e-12,
        -3.426258977856232e-14,
        6.750253183562069e-16,
        -1.3318253618401262e-17,
    ],
    &[
        0.08096412678998893,
        -0.00083259119969801,
        1.2818672191932856e-05,
        -2.1882878622021922e-07,
        3.9133195619293185e-09,
        -7.179439093053202e-11,
        1.3376181244959043e-12,
        -2.5161439996602666e-14,
        4.764738853483053e-16,
        -9.042691850868534e-18,
    ],
];
/// Power-series coefficients in y = 2t - 1 of the Chebyshev interpolant of sqrt(x) e^{-x} I1(x), t = 24/x on [24, inf).
const POLY_I1E_TAIL: [f64; 12] = [
    0.39580487139464293,
    -0.003158474413474779,
    -2.1470660323501718e-05,
    -4.180804467360356e-07,
    -1.3396159977553376e-08,
    -6.021647890124066e-10,
    -3.5159548026333025e-11,
    -2.548446465795823e-12,
    -2.2236049522058888e-13,
    -2.2894534115789564e-14,
    -2.9406647952974947e-15,
    -4.165022858455529e-16,
];
// END GENERATED CHEBYSHEV

/// ∫ asinh(t/z) dt from 0 to n, i.e. z·G(n/z) with G(u) = u asinh u − √(1+u²) + 1 (a lower
/// bound of Σ_{k=1}^{n} asinh(k/z) = −Σ ln r̂_k).
fn asinh_integral(n: f64, z: f64) -> f64 {
    let u = n / z;
    let g = if u < 1e-3 {
        // Series, avoiding the cancellation of the closed form: u²/2 − u⁴/24 + u⁶/80.
        let u2 = u * u;
        u2 * (0.5 - u2 * (1.0 / 24.0 - u2 / 80.0))
    } else {
        u * u.asinh() - (1.0 + u * u).sqrt() + 1.0
    };
    z * g
}

/// Depth N of the backward recurrence for Σ_{d≥start} ρ^d I_d(z)/I₀(z): the start error is
/// damped by at least e^{−45} down to d = 1 and the neglected terms beyond N are below e^{−45}
/// of the largest term.
fn series_depth(z: f64, rho: f64, start: usize) -> usize {
    let ln_rho = rho.ln();
    // Index of the largest term: ln ρ = asinh(d/z) ⇒ d = z sinh(ln ρ) = z(ρ − 1/ρ)/2.
    let peak = if rho > 1.0 {
        (0.5 * z * (rho - 1.0 / rho)).floor()
    } else {
        0.0
    };
    let m = peak.max(start as f64);
    let ok = |n: f64| {
        asinh_integral(n, z) >= DEPTH_MARGIN
            && asinh_integral(n, z) - asinh_integral(m, z) - (n - m) * ln_rho >= DEPTH_MARGIN
    };
    let mut lo = m.max(1.0);
    let mut hi = lo + 8.0;
    while !ok(hi) {
        lo = hi;
        hi *= 2.0;
        if hi > 1e9 {
            break;
        }
    }
    // Bisect to the smallest integer depth that passes.
    while hi - lo > 1.0 {
        let mid = (0.5 * (lo + hi)).floor();
        if ok(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    hi as usize + 2
}

/// Σ_{d≥start} ρ^d I_d(z)/I₀(z) for z > 0, ρ = num/den > 0, `start` ∈ {0, 1}, by backward
/// recurrence of the ratios r_d = I_d/I_{d−1} with Horner accumulation.
///
/// The rounding of ρ = num/den (relative δ ≤ ε/2) would be raised to the power d, i.e.
/// amplified by the mean index of the sum (~1000 for ab ~ 1e6); it is removed to first order by
/// carrying ∂h/∂ln ρ along the Horner pass and adding δ·∂h/∂ln ρ, with δ from an FMA residual.
fn bessel_ratio_series(z: f64, num: f64, den: f64, start: usize) -> f64 {
    let rho = num / den;
    // num − ρ·den = res exactly (FMA), so ρ_true = ρ + res/den and δ = res/(ρ·den) ≈ res/num.
    let delta = (-rho).mul_add(den, num) / num;
    let n = series_depth(z, rho, start);
    // Backward recurrence r_d = 1/(c_d + r_{d+1}), c_d = 2d/z. The ratios grow as d falls;
    // once r > ½ the recurrence switches to the complements s_d = 1 − r_d,
    //   s_d = (c_d − s_{d+1})/(1 + c_d − s_{d+1}),
    // where c_d − s_{d+1} = 1/r_d − 1 > 0 never cancels by more than a factor ~4. For large z
    // the ratios are close to 1, and this keeps their rounding at ε·s_d instead of ε, which
    // would otherwise be carried (undamped, as r_d² ≈ 1) through the whole recurrence.
    // Start: Amos lower bound r̂_{n+1} = z/(n+1 + √((n+1)² + z²)) = 1/(t + √(t²+1)),
    // t = (n+1)/z, and its complement (t + √(t²+1) − 1)/(t + √(t²+1)) with
    // √(t²+1) − 1 = t²/(√(t²+1) + 1).
    let t = (n as f64 + 1.0) / z;
    let root = (t * t + 1.0).sqrt();
    let mut r = 1.0 / (t + root);
    let mut h = 0.0;
    let mut g = 0.0; // ∂h/∂ln ρ
    let two_over_z = 2.0 / z;
    let mut d = n;
    while d >= 1 && r < 0.5 {
        r = 1.0 / (d as f64 * two_over_z + r);
        let f = rho * r;
        h = f * (1.0 + h);
        g = h + f * g;
        d -= 1;
    }
    if d >= 1 {
        let mut s = if d == n {
            (t + t * t / (root + 1.0)) / (t + root)
        } else {
            1.0 - r // exact for r in [½, 1]
        };
        while d >= 1 {
            let c = d as f64 * two_over_z - s;
            s = c / (1.0 + c);
            let f = rho * (1.0 - s);
            h = f * (1.0 + h);
            g = h + f * g;
            d -= 1;
        }
    }
    h += delta * g;
    if start == 0 {
        1.0 + h
    } else {
        h
    }
}

/// exp(−(x − y)²/2) for x ≥ y ≥ 0, with the exponent carried in double-double so that a large
/// exponent does not amplify its own rounding (for (x − y)²/2 = 72 a plain evaluation loses
/// 72·ε ≈ 1.6e-14 relative). Exact difference by Fast2Sum, exact square by FMA, then
/// exp(hi)·(1 + lo) with |lo| ≲ 1e-13.
fn exp_neg_half_sq_diff(x: f64, y: f64) -> f64 {
    let d = x - y;
    let d_err = (x - d) - y; // x − y = d + d_err exactly (|x| ≥ |y|)
    let sq = d * d;
    let sq_err = d.mul_add(d, -sq); // d² = sq + sq_err exactly
    let hi = -0.5 * sq; // exact
    let lo = -0.5 * (sq_err + 2.0 * d * d_err);
    hi.exp() * (1.0 + lo)
}

/// (Q₁(a, b), P₁(a, b)) = (Q₁, 1 − Q₁), each to full relative precision.
///
/// Defined for a, b ≥ 0 (either may be +∞ when the other is finite). Invalid input (negative,
/// NaN, or both infinite) gives (NaN, NaN); never panics.
pub fn marcum_q1_p1(a: f64, b: f64) -> (f64, f64) {
    if a.is_nan() || b.is_nan() || a < 0.0 || b < 0.0 || (a.is_infinite() && b.is_infinite()) {
        return (f64::NAN, f64::NAN);
    }
    if b == 0.0 || a.is_infinite() {
        return (1.0, 0.0);
    }
    if b.is_infinite() {
        return (0.0, 1.0);
    }
    if a == 0.0 {
        let q = exp_neg_half_sq_diff(b, 0.0);
        return (q, -(-0.5 * b * b).exp_m1());
    }
    let z = a * b;
    let d = b - a;
    let ln_pre = -0.5 * d * d;
    // Both sums times e^{−z}I₀(z) are ≤ 1, so e^{ln_pre} bounds the directly summed one.
    if b > a {
        if ln_pre < LN_UNDERFLOW {
            return (0.0, 1.0);
        }
        let scale = exp_neg_half_sq_diff(b, a) * bessel_i0e(z);
        let q = scale * bessel_ratio_series(z, a, b, 0);
        if q <= 0.5 {
            return (q, 1.0 - q);
        }
        let p = scale * bessel_ratio_series(z, b, a, 1);
        (1.0 - p, p)
    } else {
        if ln_pre < LN_UNDERFLOW {
            return (1.0, 0.0);
        }
        let p = exp_neg_half_sq_diff(a, b) * bessel_i0e(z) * bessel_ratio_series(z, b, a, 1);
        (1.0 - p, p)
    }
}

/// Marcum Q-function Q₁(a, b), a, b ≥ 0 (see the module doc). NaN for invalid input.
pub fn marcum_q1(a: f64, b: f64) -> f64 {
    marcum_q1_p1(a, b).0
}

/// P₁(a, b) = 1 − Q₁(a, b), computed without cancellation (accurate when Q₁ ≈ 1).
pub fn marcum_p1(a: f64, b: f64) -> f64 {
    marcum_q1_p1(a, b).1
}

/// (∂Q₁/∂a, ∂Q₁/∂b) = (b e^{−(a²+b²)/2} I₁(ab), −b e^{−(a²+b²)/2} I₀(ab)), evaluated as
/// b e^{−(b−a)²/2}·e^{−ab}I_n(ab) so that nothing overflows.
pub fn marcum_q1_grad(a: f64, b: f64) -> (f64, f64) {
    if b.is_infinite() || a.is_infinite() {
        return (0.0, 0.0);
    }
    let z = a * b;
    let w = b * (-0.5 * (b - a) * (b - a)).exp();
    (w * bessel_i1e(z), -w * bessel_i0e(z))
}

/// True when the scalar carries a derivative (always false for `f64`).
#[inline]
fn has_eps<T: Real>(x: T) -> bool {
    x.eps() != 0.0
}

/// [`marcum_q1_p1`] through a per-thread, 4-way set-associative [`crate::memo::SetMemo`] keyed
/// by the exact bits of (a, b): the same numbers, computed once. A fit or a sampler
/// re-evaluates a model at the same geometries many times, and where lc is held the Marcum
/// arguments repeat exactly (σrel/σs depends on lc, θi and λ only, SPEC §4), so the ~1 µs
/// series becomes a lookup. With 8192 entries the ~3000 argument pairs of a thesis mirror fit
/// (37 angles × 36 bands) fit; a miss only recomputes. Memory is fixed: 256 KiB per thread.
pub fn marcum_q1_p1_memo(a: f64, b: f64) -> (f64, f64) {
    use crate::memo::SetMemo;
    use std::cell::RefCell;
    thread_local! {
        // The initial entries hold (0, 0) ↦ (1, 0), a true value.
        static MEMO: RefCell<SetMemo<2, (f64, f64), 4>> =
            RefCell::new(SetMemo::new(11, [0, 0], (1.0, 0.0)));
    }
    MEMO.with(|m| {
        m.borrow_mut()
            .get_or_insert_with([a.to_bits(), b.to_bits()], || marcum_q1_p1(a, b))
    })
}

/// Q₁(a, b) for any [`Real`] (values and exact derivatives in both arguments).
pub fn marcum_q1_t<T: Real>(a: T, b: T) -> T {
    let (q, _) = marcum_q1_p1_memo(a.re(), b.re());
    if !(has_eps(a) || has_eps(b)) {
        return T::cst(q);
    }
    let (da, db) = marcum_q1_grad(a.re(), b.re());
    a.chain(q, da) + b.chain(0.0, db)
}

/// P₁(a, b) = 1 − Q₁(a, b) for any [`Real`], without cancellation.
pub fn marcum_p1_t<T: Real>(a: T, b: T) -> T {
    let (_, p) = marcum_q1_p1_memo(a.re(), b.re());
    if !(has_eps(a) || has_eps(b)) {
        return T::cst(p);
    }
    let (da, db) = marcum_q1_grad(a.re(), b.re());
    a.chain(p, -da) + b.chain(0.0, -db)
}

/// e^{−|x|}I₀(x) for any [`Real`]; d/dx = e^{−x}(I₁ − I₀) for x ≥ 0.
pub fn bessel_i0e_t<T: Real>(x: T) -> T {
    let v = x.re();
    let f = bessel_i0e(v);
    x.chain_lazy(f, || bessel_i1e(v) - v.signum() * f)
}

/// e^{−|x|}I₁(x) for any [`Real`]; d/dx = e^{−|x|}(I₀ − I₁/x) − sign(x) e^{−|x|}I₁, ½ at 0.
pub fn bessel_i1e_t<T: Real>(x: T) -> T {
    let v = x.re();
    let f = bessel_i1e(v);
    x.chain_lazy(f, || {
        if v == 0.0 {
            0.5
        } else {
            bessel_i0e(v) - f / v - v.signum() * f
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scalar::Dual;

    const GOLDEN: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../validation/reference/roughness/marcum_golden.csv"
    );
    const GOLDEN_BESSEL: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../validation/reference/roughness/bessel_golden.csv"
    );

    fn read_csv(path: &str) -> Vec<Vec<f64>> {
        let text = std::fs::read_to_string(path).expect("golden file is committed");
        text.lines()
            .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
            .skip(1)
            .map(|l| {
                l.split(',')
                    .map(|v| v.trim().parse::<f64>().expect("number"))
                    .collect()
            })
            .collect()
    }

    fn rel(x: f64, y: f64) -> f64 {
        if x == y {
            0.0
        } else {
            (x - y).abs() / y.abs()
        }
    }

    #[test]
    fn marcum_golden_matches_mpmath_and_scipy() {
        let rows = read_csv(GOLDEN);
        assert!(rows.len() > 300, "golden grid too small: {}", rows.len());
        let (mut wm, mut ws) = (0.0f64, 0.0f64);
        for r in &rows {
            let (a, b) = (r[0], r[1]);
            let (q, p) = marcum_q1_p1(a, b);
            // 40-digit mpmath reference: the algorithm is good to a few ulps (max seen 2.2e-15).
            let em = rel(q, r[2]).max(rel(p, r[3]));
            assert!(
                em <= 4e-15,
                "Q1/P1({a}, {b}) = {q:e}/{p:e}, mpmath {:e}/{:e}, rel {em:e}",
                r[2],
                r[3]
            );
            // SciPy (Boost ncx2) is itself only good to ~1e-14 in the bulk and ~1e-10 in the
            // far tails, growing with b·|b − a|.
            let es = rel(q, r[4]).max(rel(p, r[5]));
            let tol = 5e-14 * (1.0 + b * (b - a).abs()).min(1e4);
            assert!(es <= tol, "Q1/P1({a}, {b}) vs scipy: rel {es:e} > {tol:e}");
            wm = wm.max(em);
            ws = ws.max(es);
        }
        eprintln!("marcum golden: max rel err vs mpmath {wm:e}, vs scipy {ws:e}");
    }

    #[test]
    fn marcum_memo_returns_the_computed_values_bit_for_bit() {
        // Many distinct pairs (more than the 4096 entries: evictions) and repeats, NaN and edge
        // inputs.
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut u = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut pairs: Vec<(f64, f64)> = (0..6000).map(|_| (30.0 * u(), 30.0 * u())).collect();
        pairs.extend([
            (0.0, 0.0),
            (3.0, 0.0),
            (f64::NAN, 1.0),
            (1.0, f64::INFINITY),
        ]);
        for round in 0..2 {
            for &(a, b) in &pairs {
                let (m, d) = (marcum_q1_p1_memo(a, b), marcum_q1_p1(a, b));
                assert!(
                    m.0.to_bits() == d.0.to_bits() && m.1.to_bits() == d.1.to_bits(),
                    "round {round}: ({a}, {b}): {m:?} vs {d:?}"
                );
            }
        }
    }

    #[test]
    fn bessel_scaled_golden_matches_scipy() {
        let rows = read_csv(GOLDEN_BESSEL);
        assert!(rows.len() > 50);
        for r in &rows {
            let (x, i0e, i1e) = (r[0], r[1], r[2]);
            assert!(rel(bessel_i0e(x), i0e) < 2e-15, "i0e({x})");
            assert!(rel(bessel_i1e(x), i1e) < 2e-15, "i1e({x})");
        }
    }

    #[test]
    fn marcum_closed_forms_edges() {
        // a = 0: Q1 = exp(-b²/2).
        for b in [1e-8, 0.1, 1.0, 5.0, 30.0] {
            assert!(rel(marcum_q1(0.0, b), (-0.5 * b * b).exp()) < 1e-15);
            assert!(rel(marcum_p1(0.0, b), -(-0.5 * b * b).exp_m1()) < 1e-15);
        }
        // a = b: Q1 = (1 + e^{-a²} I0(a²))/2.
        for a in [1e-3f64, 0.3, 1.0, 4.0, 20.0, 300.0] {
            let z = a * a;
            let expect = 0.5 * (1.0 + bessel_i0e(z));
            assert!(rel(marcum_q1(a, a), expect) < 1e-14, "a = b = {a}");
            // 1 − e^{−z}I₀(z) without cancellation for small z: −expm1(−z) − e^{−z}(z²/4 + z⁴/64).
            let one_minus = if z < 0.01 {
                -(-z).exp_m1() - (-z).exp() * (z * z / 4.0 + z.powi(4) / 64.0)
            } else {
                1.0 - bessel_i0e(z)
            };
            assert!(rel(marcum_p1(a, a), 0.5 * one_minus) < 1e-14, "a = b = {a}");
        }
        assert_eq!(marcum_q1_p1(3.0, 0.0), (1.0, 0.0));
        assert_eq!(marcum_q1_p1(0.0, 0.0), (1.0, 0.0));
        assert_eq!(marcum_q1_p1(1.0, f64::INFINITY), (0.0, 1.0));
        assert!(marcum_q1(-1.0, 1.0).is_nan() && marcum_p1(1.0, f64::NAN).is_nan());
        // Deep tails underflow to exactly 0 and the complement is exactly 1.
        assert_eq!(marcum_q1_p1(1.0, 60.0), (0.0, 1.0));
        assert_eq!(marcum_q1_p1(60.0, 1.0), (1.0, 0.0));
    }

    #[test]
    fn marcum_small_arguments_complement_accurate() {
        // For a, b → 0, P1 ≈ (b²/2)·e^{-a²/2}(1 + …): check against the double series
        // P1 = Σ_k e^{-x} x^k/k! · P(k+1, y), x = a²/2, y = b²/2, summed in f64 (positive terms).
        for &(a, b) in &[(1e-4, 2e-4), (1e-3, 5e-4), (0.02, 0.03), (0.3, 0.1)] {
            let (x, y) = (0.5 * a * a, 0.5 * b * b);
            let mut p = 0.0;
            let mut wk = (-x).exp();
            for k in 0..60 {
                // P(k+1, y) = Σ_{j>k} e^{-y} y^j / j!
                let mut t = (-y).exp();
                for j in 1..=k + 1 {
                    t *= y / j as f64;
                }
                let mut tail: f64 = 0.0;
                let mut j = k + 1;
                while t > 1e-40 * tail.max(1e-300) {
                    tail += t;
                    j += 1;
                    t *= y / j as f64;
                }
                p += wk * tail;
                wk *= x / (k + 1) as f64;
            }
            assert!(rel(marcum_p1(a, b), p) < 1e-14, "P1({a},{b})");
        }
    }

    #[test]
    fn marcum_monotone_in_both_arguments() {
        let bs: Vec<f64> = (0..200).map(|i| 0.05 * i as f64).collect();
        for a in [0.0, 0.5, 2.0, 6.0] {
            let mut prev = 1.0 + 1e-15;
            for &b in &bs {
                let q = marcum_q1(a, b);
                assert!(q <= prev, "Q1 not decreasing in b at a={a}, b={b}");
                prev = q;
            }
        }
        for b in [0.3, 2.0, 7.0] {
            let mut prev = 0.0;
            for i in 0..100 {
                let q = marcum_q1(0.1 * i as f64, b);
                assert!(q >= prev, "Q1 not increasing in a");
                prev = q;
            }
        }
    }

    #[test]
    fn marcum_q_plus_p_is_one() {
        for i in 0..40 {
            for j in 0..40 {
                let (a, b) = (0.37 * i as f64, 0.41 * j as f64);
                let (q, p) = marcum_q1_p1(a, b);
                assert!((q + p - 1.0).abs() < 2e-16, "Q+P at ({a},{b})");
            }
        }
    }

    #[test]
    fn marcum_derivatives_match_finite_differences() {
        for &(a, b) in &[
            (0.3f64, 1.2f64),
            (2.0, 1.5),
            (5.0, 6.0),
            (10.0, 10.5),
            (0.0, 2.0),
        ] {
            let ha = 1e-6 * a.max(1.0);
            let hb = 1e-6 * b;
            let fa = if a > 0.0 {
                (marcum_q1(a + ha, b) - marcum_q1(a - ha, b)) / (2.0 * ha)
            } else {
                0.0
            };
            let fb = (marcum_q1(a, b + hb) - marcum_q1(a, b - hb)) / (2.0 * hb);
            let qa = marcum_q1_t(Dual::var(a), Dual::cst(b)).eps;
            let qb = marcum_q1_t(Dual::cst(a), Dual::var(b)).eps;
            let pb = marcum_p1_t(Dual::cst(a), Dual::var(b)).eps;
            assert!((qa - fa).abs() < 1e-7 * (1.0 + fa.abs()), "dQ/da ({a},{b})");
            assert!((qb - fb).abs() < 1e-7 * (1.0 + fb.abs()), "dQ/db ({a},{b})");
            assert!((pb + qb).abs() < 1e-18, "dP/db = -dQ/db");
        }
        let g = bessel_i0e_t(Dual::var(3.0)).eps;
        let fd = (bessel_i0e(3.0 + 1e-6) - bessel_i0e(3.0 - 1e-6)) / 2e-6;
        assert!((g - fd).abs() < 1e-8);
        let g = bessel_i1e_t(Dual::var(30.0)).eps;
        let fd = (bessel_i1e(30.0 + 1e-5) - bessel_i1e(30.0 - 1e-5)) / 2e-5;
        assert!((g - fd).abs() < 1e-9);
    }

    #[test]
    fn marcum_large_arguments_consistent() {
        // Large z: the direct sum and the complement of the other sum must agree.
        for &(a, b) in &[(200.0, 201.0), (1000.0, 1000.5), (1500.0, 1490.0)] {
            let (q, p) = marcum_q1_p1(a, b);
            assert!(q > 0.0 && p > 0.0 && (q + p - 1.0).abs() < 1e-15);
        }
        // Q1(a, a + t) → Φc(t − 1/(2a))-like normal limit: check it is near erfc(t/√2)/2.
        let (q, _) = marcum_q1_p1(1000.0, 1001.0);
        assert!((q - 0.158_655).abs() < 2e-3, "Q1(1000, 1001) = {q}");
    }
}
