//! The Python module `cuticle` (feature `python`, built with maturin): models, the objective,
//! the LM fit, the argmin solvers and the ensemble sampler on numpy arrays, so that
//! `validation/crosscheck/` can run scipy, nlopt and emcee on exactly the objective the Rust
//! solvers see.
//!
//! Build: `maturin build --release -m Cargo.toml --features python` (or
//! `python3 validation/crosscheck/build_module.py`, which also installs the wheel).
//!
//! ```python
//! import cuticle, numpy as np
//! cuticle.eval("fresnel", {"n": 1.5}, theta_i_deg=[0, 45], wavelength_nm=550)["r_s"]
//! obj = cuticle.Objective("leaf_mirror", value=y, sigma=s, output=["brf_s", ...],
//!                         theta_i_deg=t, theta_r_deg=t, phi_deg=180, wavelength_nm=w,
//!                         roles={"sigma_nm": ("free", 50.0), "k_l": ("per_band", 0.1)},
//!                         bounds={"sigma_nm": (10, 250)},
//!                         priors={"n_w": ("normal", 1.5, 0.05)}, loss=("huber", 1.0))
//! obj.chi2(x); obj.residuals(x); obj.log_prob(x)          # x: 1-D (or 2-D for log_prob)
//! fit = obj.fit()                                          # dict: x, stderr, covariance, …
//! run = obj.sample(n_walkers=32, n_steps=5000, moves=[("stretch", 1.0)], seed=1)
//! run["chain"].shape                                       # (steps, walkers, dim)
//! ```
//!
//! Conventions: angles in degrees at this boundary (radians inside), wavelengths in nm; every
//! error is a `ValueError` (bad input) or `RuntimeError` (a failed run) naming the field, the
//! value and the fix. The GIL is released while Rust computes (fits, sampling, NIST timing).

use crate::models::model::{Geometry, Model};
use crate::problem::{FitProblem, Loss, Noise, Objective, Observation, Prior, Role, Tie};
use crate::registry::Registry;
use crate::solve::lm::{self, nist, LeastSquaresProblem, LmSettings};
use crate::solve::mcmc::{
    targets, EnsembleConfig, EnsembleSampler, LogDensity, Move, MoveSet, Parallelism,
};
use crate::solve::other::{self, OtherSettings, OtherSolver};
use numpy::ndarray::{Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use std::sync::{Arc, OnceLock};

/// A 1-D float array handed to Python.
type Vector<'py> = Bound<'py, PyArray1<f64>>;
/// A 2-D float array handed to Python.
type Matrix<'py> = Bound<'py, PyArray2<f64>>;
/// Optional map from the sampled coordinates to x (for unconstrained sampling).
type MapX<'a> = Option<&'a (dyn Fn(&[f64]) -> Vec<f64> + Sync)>;

fn value_err(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

fn runtime_err(msg: impl Into<String>) -> PyErr {
    PyRuntimeError::new_err(msg.into())
}

fn registry() -> PyResult<&'static Registry> {
    static REG: OnceLock<Result<Registry, String>> = OnceLock::new();
    REG.get_or_init(|| Registry::builtin().map_err(|e| e.to_string()))
        .as_ref()
        .map_err(|e| runtime_err(format!("the built-in model registry failed to load: {e}")))
}

fn model(id: &str) -> PyResult<Arc<dyn Model>> {
    registry()?.get(id).map_err(|e| value_err(e.to_string()))
}

/// A float vector from a number, a sequence or a 1-D array.
fn floats(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Vec<f64>> {
    if let Ok(v) = obj.extract::<f64>() {
        return Ok(vec![v]);
    }
    if let Ok(a) = obj.cast::<PyArray1<f64>>() {
        return Ok(a.readonly().as_array().to_vec());
    }
    let np = obj.py().import("numpy")?;
    let arr = np
        .call_method1("asarray", (obj, "float64"))
        .map_err(|e| value_err(format!("`{what}`: not convertible to floats ({e})")))?;
    let flat = arr.call_method0("ravel")?;
    let a = flat
        .cast::<PyArray1<f64>>()
        .map_err(|e| value_err(format!("`{what}`: {e}")))?;
    Ok(a.readonly().as_array().to_vec())
}

/// A 1-D float vector of exactly `n` values.
fn vector(obj: &Bound<'_, PyAny>, n: usize, what: &str) -> PyResult<Vec<f64>> {
    let v = floats(obj, what)?;
    if v.len() != n {
        return Err(value_err(format!(
            "`{what}` has {} values, need {n}",
            v.len()
        )));
    }
    Ok(v)
}

/// Rows of a 2-D array (or one row for a 1-D input), each of length `d`; `true` if 2-D.
fn rows(obj: &Bound<'_, PyAny>, d: usize, what: &str) -> PyResult<(Vec<Vec<f64>>, bool)> {
    let np = obj.py().import("numpy")?;
    let arr = np.call_method1("asarray", (obj, "float64"))?;
    let ndim: usize = arr.getattr("ndim")?.extract()?;
    let flat = floats(&arr, what)?;
    match ndim {
        0 | 1 => {
            if flat.len() != d {
                return Err(value_err(format!(
                    "`{what}` has {} values, need {d}",
                    flat.len()
                )));
            }
            Ok((vec![flat], false))
        }
        2 => {
            if d == 0 || flat.len() % d != 0 {
                return Err(value_err(format!(
                    "`{what}` has rows of the wrong length (need {d} columns)"
                )));
            }
            let shape: (usize, usize) = arr.getattr("shape")?.extract()?;
            if shape.1 != d {
                return Err(value_err(format!(
                    "`{what}` has {} columns, need {d}",
                    shape.1
                )));
            }
            Ok((flat.chunks(d).map(|c| c.to_vec()).collect(), true))
        }
        _ => Err(value_err(format!(
            "`{what}` must be 1-D or 2-D, got {ndim}-D"
        ))),
    }
}

/// Broadcast optional geometry columns to a common length; degrees → radians.
fn geometry(
    n_hint: usize,
    ti: Option<&Bound<'_, PyAny>>,
    tr: Option<&Bound<'_, PyAny>>,
    ph: Option<&Bound<'_, PyAny>>,
    wl: Option<&Bound<'_, PyAny>>,
) -> PyResult<Vec<Geometry>> {
    let cols: Vec<(&str, Vec<f64>)> = [
        ("theta_i_deg", ti),
        ("theta_r_deg", tr),
        ("phi_deg", ph),
        ("wavelength_nm", wl),
    ]
    .into_iter()
    .map(|(n, o)| Ok((n, o.map(|v| floats(v, n)).transpose()?.unwrap_or_default())))
    .collect::<PyResult<_>>()?;
    let n = cols
        .iter()
        .map(|(_, v)| v.len())
        .max()
        .unwrap_or(0)
        .max(n_hint)
        .max(1);
    for (name, v) in &cols {
        if !(v.is_empty() || v.len() == 1 || v.len() == n) {
            return Err(value_err(format!(
                "`{name}` has {} values; give 1 or {n} (every geometry column is broadcast to \
                 the longest)",
                v.len()
            )));
        }
    }
    let at = |v: &Vec<f64>, i: usize, default: f64| match v.len() {
        0 => default,
        1 => v[0],
        _ => v[i],
    };
    Ok((0..n)
        .map(|i| {
            Geometry::from_deg(
                at(&cols[0].1, i, 0.0),
                at(&cols[1].1, i, 0.0),
                at(&cols[2].1, i, 0.0),
                at(&cols[3].1, i, 550.0),
            )
        })
        .collect())
}

/// Model parameters from a dict (others at their defaults) or a sequence in model order.
fn model_params(m: &dyn Model, params: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
    let specs = m.params();
    if let Ok(d) = params.cast::<PyDict>() {
        let mut p: Vec<f64> = specs.iter().map(|s| s.default).collect();
        for (k, v) in d.iter() {
            let name: String = k.extract()?;
            let i = specs.iter().position(|s| s.name == name).ok_or_else(|| {
                value_err(format!(
                    "model `{}` has no parameter `{name}` (parameters: {})",
                    m.id(),
                    specs.iter().map(|s| s.name).collect::<Vec<_>>().join(", ")
                ))
            })?;
            p[i] = v.extract()?;
        }
        return Ok(p);
    }
    vector(params, specs.len(), "params")
}

/// Model ids of the registry.
#[pyfunction]
fn models() -> PyResult<Vec<String>> {
    Ok(registry()?.ids().map(String::from).collect())
}

/// Parameter and output table of one model, as a dict.
#[pyfunction]
fn model_info<'py>(py: Python<'py>, model_id: &str) -> PyResult<Bound<'py, PyDict>> {
    let m = model(model_id)?;
    let d = PyDict::new(py);
    let params = PyList::empty(py);
    for s in m.params() {
        let p = PyDict::new(py);
        p.set_item("name", s.name)?;
        p.set_item("unit", s.unit)?;
        p.set_item("default", s.default)?;
        p.set_item("min", s.min)?;
        p.set_item("max", s.max)?;
        p.set_item("per_band", s.per_band)?;
        p.set_item("doc", s.doc)?;
        params.append(p)?;
    }
    d.set_item("id", m.id())?;
    d.set_item("summary", m.summary())?;
    d.set_item("params", params)?;
    d.set_item(
        "outputs",
        m.outputs().iter().map(|o| o.name).collect::<Vec<_>>(),
    )?;
    d.set_item(
        "inputs",
        m.inputs().iter().map(|i| i.column()).collect::<Vec<_>>(),
    )?;
    Ok(d)
}

/// Evaluate a model: `params` (dict or sequence), geometry columns (numbers or arrays,
/// broadcast; degrees, nm) → dict output name → array.
#[pyfunction]
#[pyo3(signature = (model_id, params, theta_i_deg=None, theta_r_deg=None, phi_deg=None, wavelength_nm=None))]
fn eval<'py>(
    py: Python<'py>,
    model_id: &str,
    params: &Bound<'py, PyAny>,
    theta_i_deg: Option<&Bound<'py, PyAny>>,
    theta_r_deg: Option<&Bound<'py, PyAny>>,
    phi_deg: Option<&Bound<'py, PyAny>>,
    wavelength_nm: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let m = model(model_id)?;
    let p = model_params(m.as_ref(), params)?;
    m.check_params(&p).map_err(|e| value_err(e.to_string()))?;
    let g = geometry(0, theta_i_deg, theta_r_deg, phi_deg, wavelength_nm)?;
    for gi in &g {
        m.check_geometry(gi).map_err(|e| value_err(e.to_string()))?;
    }
    let n_out = m.outputs().len();
    let mut out = vec![0.0; g.len() * n_out];
    let mm = m.clone();
    py.detach(|| mm.eval(&p, &g, &mut out))
        .map_err(|e| value_err(e.to_string()))?;
    let d = PyDict::new(py);
    for (k, o) in m.outputs().iter().enumerate() {
        let col: Vec<f64> = (0..g.len()).map(|i| out[i * n_out + k]).collect();
        d.set_item(o.name, PyArray1::from_vec(py, col))?;
    }
    Ok(d)
}

fn parse_prior(spec: &Bound<'_, PyAny>, what: &str) -> PyResult<Prior> {
    let t = spec.cast::<PyTuple>().map_err(|_| {
        value_err(format!(
            "{what}: a prior is a tuple, e.g. (\"normal\", mean, sd), (\"log_normal\", mu, \
             sigma), (\"uniform\", lo, hi), (\"half_cauchy\", scale), (\"truncated_normal\", \
             mean, sd, lo, hi)"
        ))
    })?;
    let kind: String = t.get_item(0)?.extract()?;
    let a: Vec<f64> = (1..t.len())
        .map(|i| t.get_item(i)?.extract::<f64>())
        .collect::<PyResult<_>>()?;
    let need = |n: usize| -> PyResult<()> {
        if a.len() == n {
            Ok(())
        } else {
            Err(value_err(format!(
                "{what}: prior `{kind}` takes {n} numbers, got {}",
                a.len()
            )))
        }
    };
    let p = match kind.as_str() {
        "normal" => {
            need(2)?;
            Prior::normal(a[0], a[1])
        }
        "log_normal" => {
            need(2)?;
            Prior::log_normal(a[0], a[1])
        }
        "uniform" => {
            need(2)?;
            Prior::uniform(a[0], a[1])
        }
        "half_cauchy" => {
            need(1)?;
            Prior::half_cauchy(a[0])
        }
        "truncated_normal" => {
            need(4)?;
            Prior::truncated_normal(a[0], a[1], a[2], a[3])
        }
        other => {
            return Err(value_err(format!(
                "{what}: unknown prior `{other}` (normal, log_normal, uniform, half_cauchy, \
                 truncated_normal)"
            )))
        }
    };
    p.map_err(|e| value_err(format!("{what}: {e}")))
}

fn parse_loss(spec: &Bound<'_, PyAny>) -> PyResult<Loss> {
    let (kind, scale): (String, f64) = if let Ok(s) = spec.extract::<String>() {
        (s, 1.0)
    } else {
        spec.extract()
            .map_err(|_| value_err("loss: a name or (name, scale), e.g. (\"huber\", 1.0)"))?
    };
    Ok(match kind.as_str() {
        "linear" => Loss::Linear,
        "huber" => Loss::huber(scale),
        "cauchy" => Loss::cauchy(scale),
        "soft_l1" => Loss::soft_l1(scale),
        other => {
            return Err(value_err(format!(
                "loss: unknown `{other}` (linear, huber, cauchy, soft_l1)"
            )))
        }
    })
}

fn parse_role(m: &dyn Model, name: &str, spec: &Bound<'_, PyAny>) -> PyResult<Role> {
    if let Ok(v) = spec.extract::<f64>() {
        return Ok(Role::Fixed(v));
    }
    let t = spec.cast::<PyTuple>().map_err(|_| {
        value_err(format!(
            "role of `{name}`: a number (fixed) or a tuple (\"fixed\", v), (\"free\", start), \
             (\"per_band\", start), (\"tied\", other, factor)"
        ))
    })?;
    let kind: String = t.get_item(0)?.extract()?;
    let num = |i: usize| -> PyResult<f64> {
        t.get_item(i)
            .and_then(|v| v.extract::<f64>())
            .map_err(|_| value_err(format!("role of `{name}`: `{kind}` needs a number at {i}")))
    };
    Ok(match kind.as_str() {
        "fixed" => Role::Fixed(num(1)?),
        "free" => Role::Free(num(1)?),
        "per_band" => Role::PerBand(num(1)?),
        "tied" => {
            let other: String = t.get_item(1)?.extract()?;
            let of = FitProblem::param_index(m, &other).ok_or_else(|| {
                value_err(format!(
                    "role of `{name}`: tied to unknown parameter `{other}`"
                ))
            })?;
            let factor = if t.len() > 2 { num(2)? } else { 1.0 };
            if factor == 1.0 {
                Role::Tied(Tie::EqualTo(of))
            } else {
                Role::Tied(Tie::ScaleOf { of, factor })
            }
        }
        other => {
            return Err(value_err(format!(
                "role of `{name}`: unknown `{other}` (fixed, free, per_band, tied)"
            )))
        }
    })
}

/// A serialisable report as Python objects (dicts, lists, floats, ints, strings, None), as
/// `json.loads` of its JSON would give (non-finite floats become None), built directly from
/// the `serde_json` tree: no JSON text is written or parsed (that round trip was ~12 % of a
/// small fit's `Objective.fit` call).
fn json_to_py<'py>(py: Python<'py>, v: &impl serde::Serialize) -> PyResult<Bound<'py, PyAny>> {
    let tree = serde_json::to_value(v).map_err(|e| runtime_err(e.to_string()))?;
    value_to_py(py, &tree)
}

fn value_to_py<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    use serde_json::Value;
    Ok(match v {
        Value::Null => py.None().into_bound(py),
        Value::Bool(b) => b.into_pyobject(py)?.to_owned().into_any(),
        Value::Number(n) => {
            if let Some(i) = n.as_i64() {
                i.into_pyobject(py)?.into_any()
            } else if let Some(u) = n.as_u64() {
                u.into_pyobject(py)?.into_any()
            } else {
                n.as_f64().unwrap_or(f64::NAN).into_pyobject(py)?.into_any()
            }
        }
        Value::String(s) => s.into_pyobject(py)?.into_any(),
        Value::Array(a) => {
            let items = a
                .iter()
                .map(|x| value_to_py(py, x))
                .collect::<PyResult<Vec<_>>>()?;
            PyList::new(py, items)?.into_any()
        }
        Value::Object(m) => {
            let d = PyDict::new(py);
            for (k, x) in m {
                d.set_item(k, value_to_py(py, x)?)?;
            }
            d.into_any()
        }
    })
}

fn parse_moves(spec: Option<&Bound<'_, PyAny>>) -> PyResult<MoveSet> {
    let Some(spec) = spec else {
        return Ok(MoveSet::default());
    };
    let list: Vec<(String, f64)> = if let Ok(s) = spec.extract::<String>() {
        vec![(s, 1.0)]
    } else {
        spec.extract().map_err(|_| {
            value_err("moves: a name or a list of (name, weight): stretch, de, snooker, t")
        })?
    };
    let entries = list
        .into_iter()
        .map(|(name, w)| Move::from_name(&name).map(|m| (m, w)))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| value_err(e.to_string()))?;
    MoveSet::new(entries).map_err(|e| value_err(e.to_string()))
}

fn parse_parallel(s: &str) -> PyResult<Parallelism> {
    Ok(match s {
        "auto" => Parallelism::Auto,
        "serial" => Parallelism::Serial,
        "threads" => Parallelism::Threads,
        other => {
            return Err(value_err(format!(
                "parallel: unknown `{other}` (auto, serial, threads)"
            )))
        }
    })
}

/// Run the ensemble sampler on any density and package the result.
#[allow(clippy::too_many_arguments)]
fn run_ensemble<'py, D: LogDensity + Send>(
    py: Python<'py>,
    density: D,
    initial: Vec<Vec<f64>>,
    n_steps: u64,
    moves: MoveSet,
    seed: u64,
    store_every: u64,
    parallel: Parallelism,
    map_x: MapX<'_>,
) -> PyResult<Bound<'py, PyDict>> {
    let cfg = EnsembleConfig::default()
        .with_moves(moves)
        .with_store_every(store_every)
        .with_parallelism(parallel);
    let mut s =
        EnsembleSampler::new(density, cfg, &initial, seed).map_err(|e| value_err(e.to_string()))?;
    let t0 = std::time::Instant::now();
    let res = py.detach(|| s.run_to(n_steps));
    let seconds = t0.elapsed().as_secs_f64();
    res.map_err(|e| runtime_err(e.to_string()))?;
    let chain = s.chain();
    let (ns, nw, d) = (chain.n_steps(), chain.n_walkers(), chain.dim());
    let draws = chain
        .chain(0, 1, false)
        .map_err(|e| runtime_err(e.to_string()))?;
    let lp = chain
        .log_prob(0, 1, false)
        .map_err(|e| runtime_err(e.to_string()))?;
    let out = PyDict::new(py);
    let raw = Array3::from_shape_vec((ns, nw, d), draws.as_slice().to_vec())
        .map_err(|e| runtime_err(e.to_string()))?;
    if let Some(f) = map_x {
        let mut xs = Vec::with_capacity(ns * nw * d);
        for row in draws.as_slice().chunks(d) {
            xs.extend(f(row));
        }
        let xa = Array3::from_shape_vec((ns, nw, d), xs).map_err(|e| runtime_err(e.to_string()))?;
        out.set_item("chain", xa.into_pyarray(py))?;
        out.set_item("chain_u", raw.into_pyarray(py))?;
    } else {
        out.set_item("chain", raw.into_pyarray(py))?;
    }
    let lpa = Array2::from_shape_vec((ns, nw), lp.as_slice().to_vec())
        .map_err(|e| runtime_err(e.to_string()))?;
    out.set_item("log_prob", lpa.into_pyarray(py))?;
    out.set_item(
        "acceptance",
        PyArray1::from_vec(py, s.acceptance_fraction()),
    )?;
    out.set_item("seconds", seconds)?;
    out.set_item("n_steps", n_steps)?;
    out.set_item("store_every", store_every)?;
    out.set_item("threads", s.uses_threads())?;
    out.set_item("nan_count", s.state().nan_count())?;
    Ok(out)
}

/// The objective over one registered model (see the module docs and `problem::Objective`).
#[pyclass(name = "Objective", module = "cuticle", frozen)]
struct PyObjective {
    inner: Objective,
}

impl PyObjective {
    fn x_or_start(&self, x: Option<&Bound<'_, PyAny>>) -> PyResult<Vec<f64>> {
        match x {
            Some(v) => vector(v, self.inner.dim(), "x"),
            None => Ok(self.inner.start().to_vec()),
        }
    }
    /// f over rows: a float for 1-D input, an array for 2-D.
    fn map_rows<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        f: impl Fn(&[f64]) -> f64 + Sync,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (r, two_d) = rows(x, self.inner.dim(), "x")?;
        let vals: Vec<f64> = py.detach(|| r.iter().map(|row| f(row)).collect());
        if two_d {
            Ok(PyArray1::from_vec(py, vals).into_any())
        } else {
            Ok(vals[0].into_pyobject(py)?.into_any())
        }
    }
}

#[pymethods]
impl PyObjective {
    /// Build from a model id, observations (value, sigma, output per point; geometry columns,
    /// broadcast) and roles/bounds/priors/loss/noise (see the module docs).
    #[new]
    #[pyo3(signature = (model, value, sigma, output, *, theta_i_deg=None, theta_r_deg=None, phi_deg=None, wavelength_nm=None, roles=None, bounds=None, priors=None, loss=None, noise=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        model: &str,
        value: &Bound<'_, PyAny>,
        sigma: &Bound<'_, PyAny>,
        output: &Bound<'_, PyAny>,
        theta_i_deg: Option<&Bound<'_, PyAny>>,
        theta_r_deg: Option<&Bound<'_, PyAny>>,
        phi_deg: Option<&Bound<'_, PyAny>>,
        wavelength_nm: Option<&Bound<'_, PyAny>>,
        roles: Option<&Bound<'_, PyDict>>,
        bounds: Option<&Bound<'_, PyDict>>,
        priors: Option<&Bound<'_, PyDict>>,
        loss: Option<&Bound<'_, PyAny>>,
        noise: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let m = self::model(model)?;
        let values = floats(value, "value")?;
        let n = values.len();
        let sig = floats(sigma, "sigma")?;
        if !(sig.len() == 1 || sig.len() == n) {
            return Err(value_err(format!(
                "`sigma` has {} values; give 1 or {n}",
                sig.len()
            )));
        }
        // Outputs: names or indices, one or n.
        let outs: Vec<usize> = {
            let names: Vec<String> = if let Ok(s) = output.extract::<String>() {
                vec![s]
            } else {
                output.extract::<Vec<String>>().unwrap_or_default()
            };
            if !names.is_empty() {
                names
                    .iter()
                    .map(|s| {
                        m.outputs().iter().position(|o| o.name == s).ok_or_else(|| {
                            value_err(format!(
                                "model `{model}` has no output `{s}` (outputs: {})",
                                m.outputs()
                                    .iter()
                                    .map(|o| o.name)
                                    .collect::<Vec<_>>()
                                    .join(", ")
                            ))
                        })
                    })
                    .collect::<PyResult<_>>()?
            } else {
                floats(output, "output")?
                    .into_iter()
                    .map(|v| v as usize)
                    .collect()
            }
        };
        if !(outs.len() == 1 || outs.len() == n) {
            return Err(value_err(format!(
                "`output` has {} entries; give 1 or {n}",
                outs.len()
            )));
        }
        let g = geometry(n, theta_i_deg, theta_r_deg, phi_deg, wavelength_nm)?;
        if g.len() != n {
            return Err(value_err(format!(
                "geometry columns have {} rows but there are {n} values",
                g.len()
            )));
        }
        let obs: Vec<Observation> = (0..n)
            .map(|i| Observation {
                geom: g[i],
                output: if outs.len() == 1 { outs[0] } else { outs[i] },
                value: values[i],
                sigma: if sig.len() == 1 { sig[0] } else { sig[i] },
            })
            .collect();
        let specs = m.params();
        let mut role_v: Vec<Role> = specs.iter().map(|s| Role::Fixed(s.default)).collect();
        if let Some(r) = roles {
            for (k, v) in r.iter() {
                let name: String = k.extract()?;
                let i = FitProblem::param_index(m.as_ref(), &name).ok_or_else(|| {
                    value_err(format!(
                        "roles: model `{model}` has no parameter `{name}` (parameters: {})",
                        specs.iter().map(|s| s.name).collect::<Vec<_>>().join(", ")
                    ))
                })?;
                role_v[i] = parse_role(m.as_ref(), &name, &v)?;
            }
        }
        let mut prob =
            FitProblem::new(m.clone(), obs, role_v).map_err(|e| value_err(e.to_string()))?;
        if let Some(b) = bounds {
            for (k, v) in b.iter() {
                let name: String = k.extract()?;
                let (lo, hi): (f64, f64) = v
                    .extract()
                    .map_err(|_| value_err(format!("bounds of `{name}`: give (lower, upper)")))?;
                prob.set_bounds(&name, lo, hi)
                    .map_err(|e| value_err(e.to_string()))?;
            }
        }
        let mut obj = Objective::new(prob);
        if let Some(l) = loss {
            obj = obj
                .with_loss(parse_loss(l)?)
                .map_err(|e| value_err(e.to_string()))?;
        }
        if let Some(p) = priors {
            for (k, v) in p.iter() {
                let name: String = k.extract()?;
                let pr = parse_prior(&v, &format!("prior of `{name}`"))?;
                obj = obj
                    .with_prior(&name, pr)
                    .map_err(|e| value_err(e.to_string()))?;
            }
        }
        if let Some(nz) = noise {
            let t = nz.cast::<PyTuple>().map_err(|_| {
                value_err("noise: (prior, start), e.g. ((\"half_cauchy\", 1.0), 1.0)")
            })?;
            let pr = parse_prior(&t.get_item(0)?, "noise prior")?;
            let start: f64 = t.get_item(1)?.extract()?;
            obj = obj
                .with_noise(Noise::Scale { prior: pr, start })
                .map_err(|e| value_err(e.to_string()))?;
        }
        Ok(PyObjective { inner: obj })
    }

    /// Number of parameters.
    #[getter]
    fn dim(&self) -> usize {
        self.inner.dim()
    }
    /// Parameter names.
    #[getter]
    fn names(&self) -> Vec<String> {
        self.inner.names().to_vec()
    }
    /// Lower ends of the boxes.
    #[getter]
    fn lower<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.lower())
    }
    /// Upper ends of the boxes.
    #[getter]
    fn upper<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.upper())
    }
    /// Start vector.
    #[getter]
    fn start<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.start())
    }
    /// Number of observations.
    #[getter]
    fn n_observations(&self) -> usize {
        self.inner.n_observations()
    }
    /// Number of least-squares rows (observations + prior rows).
    #[getter]
    fn n_lsq_rows(&self) -> usize {
        LeastSquaresProblem::n_residuals(&self.inner)
    }

    /// χ² = Σ rᵢ² at x.
    fn chi2(&self, py: Python<'_>, x: &Bound<'_, PyAny>) -> PyResult<f64> {
        let x = vector(x, self.inner.dim(), "x")?;
        py.detach(|| self.inner.chi2(&x))
            .map_err(|e| value_err(e.to_string()))
    }
    /// Weighted residuals rᵢ = (modelᵢ − yᵢ)/σᵢ.
    fn residuals<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let x = vector(x, self.inner.dim(), "x")?;
        let mut r = vec![0.0; self.inner.n_observations()];
        py.detach(|| self.inner.residuals(&x, &mut r))
            .map_err(|e| value_err(e.to_string()))?;
        Ok(PyArray1::from_vec(py, r))
    }
    /// The LM's rows (robust residuals, prior rows) and their Jacobian: (r, J).
    fn lsq_jacobian<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<(Vector<'py>, Matrix<'py>)> {
        let n = self.inner.dim();
        let x = vector(x, n, "x")?;
        let m = LeastSquaresProblem::n_residuals(&self.inner);
        let (mut r, mut j) = (vec![0.0; m], vec![0.0; m * n]);
        py.detach(|| LeastSquaresProblem::jacobian(&self.inner, &x, &mut r, &mut j))
            .map_err(|e| value_err(e.to_string()))?;
        let ja = Array2::from_shape_vec((m, n), j).map_err(|e| runtime_err(e.to_string()))?;
        Ok((PyArray1::from_vec(py, r), ja.into_pyarray(py)))
    }
    /// The LM's rows at x.
    fn lsq_residuals<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let x = vector(x, self.inner.dim(), "x")?;
        let mut r = vec![0.0; LeastSquaresProblem::n_residuals(&self.inner)];
        py.detach(|| LeastSquaresProblem::residuals(&self.inner, &x, &mut r))
            .map_err(|e| value_err(e.to_string()))?;
        Ok(PyArray1::from_vec(py, r))
    }
    /// Log posterior (x 1-D → float; 2-D, one row per walker → array, for emcee's
    /// `vectorize=True`). −inf outside the boxes.
    fn log_prob<'py>(&self, py: Python<'py>, x: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        self.map_rows(py, x, |r| self.inner.log_posterior(r))
    }
    /// Log prior.
    fn log_prior<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        self.map_rows(py, x, |r| self.inner.log_prior(r))
    }
    /// Log likelihood.
    fn log_likelihood<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        self.map_rows(py, x, |r| self.inner.log_likelihood(r))
    }
    /// Log posterior in unconstrained coordinates u (with the transforms' Jacobian terms).
    fn log_prob_unconstrained<'py>(
        &self,
        py: Python<'py>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let un = self.inner.unconstrained();
        self.map_rows(py, u, move |r| un.log_density(r))
    }
    /// (−log posterior, its gradient) at x.
    fn neg_log_prob_grad<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<(f64, Bound<'py, PyArray1<f64>>)> {
        let x = vector(x, self.inner.dim(), "x")?;
        let mut g = vec![0.0; x.len()];
        let f = py
            .detach(|| self.inner.neg_log_posterior_gradient(&x, &mut g))
            .map_err(|e| value_err(e.to_string()))?;
        Ok((f, PyArray1::from_vec(py, g)))
    }
    /// x(u).
    fn to_x<'py>(
        &self,
        py: Python<'py>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let u = vector(u, self.inner.dim(), "u")?;
        Ok(PyArray1::from_vec(py, self.inner.to_x(&u)))
    }
    /// u(x).
    fn to_u<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let x = vector(x, self.inner.dim(), "x")?;
        Ok(PyArray1::from_vec(py, self.inner.to_u(&x)))
    }

    /// Bounded LM fit (posterior mode) → dict (report fields, `missing_reasons`, `seconds`,
    /// `covariance` as an array or None).
    #[pyo3(signature = (x0=None, tol=None, max_evaluations=None))]
    fn fit<'py>(
        &self,
        py: Python<'py>,
        x0: Option<&Bound<'py, PyAny>>,
        tol: Option<f64>,
        max_evaluations: Option<usize>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let x = self.x_or_start(x0)?;
        let mut s = LmSettings::default();
        if let Some(t) = tol {
            s = s.with_tolerances(t).map_err(|e| value_err(e.to_string()))?;
        }
        if let Some(n) = max_evaluations {
            s = s
                .with_max_evaluations(n)
                .map_err(|e| value_err(e.to_string()))?;
        }
        let t0 = std::time::Instant::now();
        let fit = py
            .detach(|| self.inner.fit(Some(&x), &s))
            .map_err(|e| value_err(e.to_string()))?;
        let seconds = t0.elapsed().as_secs_f64();
        fit_dict(py, &fit.report, &fit, seconds)
    }

    /// One of the argmin solvers ("nelder-mead", "lbfgs", "particle-swarm") on −log posterior.
    #[pyo3(signature = (solver="lbfgs", x0=None, max_iters=20000, tolerance=1e-12, seed=0, particles=40))]
    #[allow(clippy::too_many_arguments)]
    fn minimize<'py>(
        &self,
        py: Python<'py>,
        solver: &str,
        x0: Option<&Bound<'py, PyAny>>,
        max_iters: u64,
        tolerance: f64,
        seed: u64,
        particles: usize,
    ) -> PyResult<Bound<'py, PyAny>> {
        let s = match solver {
            "nelder-mead" | "nelder_mead" => OtherSolver::nelder_mead(),
            "lbfgs" => OtherSolver::lbfgs(),
            "particle-swarm" | "pso" => OtherSolver::ParticleSwarm { particles },
            other => {
                return Err(value_err(format!(
                    "solver: unknown `{other}` (nelder-mead, lbfgs, particle-swarm)"
                )))
            }
        };
        let settings = OtherSettings {
            start: Some(self.x_or_start(x0)?),
            max_iters,
            tolerance,
            seed,
            ..Default::default()
        };
        let rep = py
            .detach(|| other::minimize(&self.inner, &s, &settings))
            .map_err(|e| runtime_err(e.to_string()))?;
        json_to_py(py, &rep)
    }

    /// Ensemble MCMC on the posterior (in x, or in u with `unconstrained=True`; the returned
    /// `chain` is always in x, `chain_u` in u). `initial`: (walkers, dim) array in x; default
    /// a small ball around the start (1e-3 of each box width, or of |x|, inside the box).
    #[pyo3(signature = (n_walkers=32, n_steps=2000, moves=None, seed=0, initial=None, unconstrained=false, store_every=1, parallel="auto"))]
    #[allow(clippy::too_many_arguments)]
    fn sample<'py>(
        &self,
        py: Python<'py>,
        n_walkers: usize,
        n_steps: u64,
        moves: Option<&Bound<'py, PyAny>>,
        seed: u64,
        initial: Option<&Bound<'py, PyAny>>,
        unconstrained: bool,
        store_every: u64,
        parallel: &str,
    ) -> PyResult<Bound<'py, PyDict>> {
        let d = self.inner.dim();
        let init: Vec<Vec<f64>> = match initial {
            Some(a) => {
                let (r, _) = rows(a, d, "initial")?;
                r
            }
            None => {
                let x0 = self.inner.start();
                let (lo, hi) = (self.inner.lower(), self.inner.upper());
                let ball = targets::ball(&vec![0.0; d], &vec![1.0; d], n_walkers, seed ^ 0xBA11);
                ball.iter()
                    .map(|z| {
                        (0..d)
                            .map(|j| {
                                let w = if (hi[j] - lo[j]).is_finite() {
                                    1e-3 * (hi[j] - lo[j])
                                } else {
                                    1e-3 * x0[j].abs().max(1e-3)
                                };
                                (x0[j] + w * z[j])
                                    .clamp(lo[j] + 1e-9 * w.abs(), hi[j] - 1e-9 * w.abs())
                            })
                            .collect()
                    })
                    .collect()
            }
        };
        let mv = parse_moves(moves)?;
        let par = parse_parallel(parallel)?;
        if unconstrained {
            let init_u: Vec<Vec<f64>> = init.iter().map(|x| self.inner.to_u(x)).collect();
            let obj = &self.inner;
            let f = move |u: &[f64]| obj.to_x(u);
            run_ensemble(
                py,
                self.inner.unconstrained(),
                init_u,
                n_steps,
                mv,
                seed,
                store_every,
                par,
                Some(&f),
            )
        } else {
            run_ensemble(
                py,
                &self.inner,
                init,
                n_steps,
                mv,
                seed,
                store_every,
                par,
                None,
            )
        }
    }
}

fn fit_dict<'py>(
    py: Python<'py>,
    report: &lm::LmReport,
    fit: &crate::problem::ObjectiveFit,
    seconds: f64,
) -> PyResult<Bound<'py, PyAny>> {
    let d = json_to_py(py, fit)?;
    let out = PyDict::new(py);
    // Flatten: the report's fields at top level, plus the objective's additions.
    let rep = d.get_item("report")?;
    let rep = rep.cast::<PyDict>()?;
    for (k, v) in rep.iter() {
        out.set_item(k, v)?;
    }
    for k in ["chi2", "log_posterior", "noise_scale", "missing_reasons"] {
        out.set_item(k, d.get_item(k)?)?;
    }
    out.set_item(
        "stderr",
        report.params.iter().map(|p| p.stderr).collect::<Vec<_>>(),
    )?;
    out.set_item(
        "names",
        report
            .params
            .iter()
            .map(|p| p.name.clone())
            .collect::<Vec<_>>(),
    )?;
    out.set_item("converged", report.termination.is_success())?;
    out.set_item("termination_text", format!("{:?}", report.termination))?;
    match &report.covariance {
        Some(c) => {
            let n = c.len();
            let flat: Vec<f64> = c.iter().flatten().copied().collect();
            let a = Array2::from_shape_vec((n, n), flat).map_err(|e| runtime_err(e.to_string()))?;
            out.set_item("covariance", a.into_pyarray(py))?;
        }
        None => out.set_item("covariance", py.None())?,
    }
    out.set_item("seconds", seconds)?;
    Ok(out.into_any())
}

/// `fit(objective, …)`: the same as `objective.fit(…)`.
#[pyfunction]
#[pyo3(signature = (objective, x0=None, tol=None, max_evaluations=None))]
fn fit<'py>(
    py: Python<'py>,
    objective: &Bound<'py, PyObjective>,
    x0: Option<&Bound<'py, PyAny>>,
    tol: Option<f64>,
    max_evaluations: Option<usize>,
) -> PyResult<Bound<'py, PyAny>> {
    objective.get().fit(py, x0, tol, max_evaluations)
}

/// A multivariate normal target N(mean, prec⁻¹) (for sampler cross-checks).
#[pyclass(name = "Gaussian", module = "cuticle", frozen)]
struct PyGaussian {
    inner: targets::Gaussian,
}

#[pymethods]
impl PyGaussian {
    /// From the mean and the precision matrix (d × d).
    #[new]
    fn new(mean: &Bound<'_, PyAny>, prec: &Bound<'_, PyAny>) -> PyResult<Self> {
        let m = floats(mean, "mean")?;
        let d = m.len();
        let p = floats(prec, "prec")?;
        if p.len() != d * d {
            return Err(value_err(format!(
                "`prec` has {} entries, need {d}×{d}",
                p.len()
            )));
        }
        Ok(PyGaussian {
            inner: targets::Gaussian {
                mean: m,
                prec: p,
                cov: vec![],
            },
        })
    }
    /// Dimension.
    #[getter]
    fn dim(&self) -> usize {
        self.inner.mean.len()
    }
    /// Log density (unnormalised): 1-D → float, 2-D → array.
    fn log_prob<'py>(&self, py: Python<'py>, x: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let (r, two_d) = rows(x, self.dim(), "x")?;
        let vals: Vec<f64> = r.iter().map(|row| self.inner.log_density(row)).collect();
        if two_d {
            Ok(PyArray1::from_vec(py, vals).into_any())
        } else {
            Ok(vals[0].into_pyobject(py)?.into_any())
        }
    }
    /// Ensemble MCMC (same keywords as `Objective.sample`; `initial` required).
    #[pyo3(signature = (initial, n_steps=2000, moves=None, seed=0, store_every=1, parallel="auto"))]
    #[allow(clippy::too_many_arguments)]
    fn sample<'py>(
        &self,
        py: Python<'py>,
        initial: &Bound<'py, PyAny>,
        n_steps: u64,
        moves: Option<&Bound<'py, PyAny>>,
        seed: u64,
        store_every: u64,
        parallel: &str,
    ) -> PyResult<Bound<'py, PyDict>> {
        let (init, _) = rows(initial, self.dim(), "initial")?;
        run_ensemble(
            py,
            &self.inner,
            init,
            n_steps,
            parse_moves(moves)?,
            seed,
            store_every,
            parse_parallel(parallel)?,
            None,
        )
    }
}

/// `sample(target, …)`: `target.sample(…)` for an Objective or a Gaussian.
#[pyfunction]
#[pyo3(signature = (target, **kwargs))]
fn sample<'py>(
    target: &Bound<'py, PyAny>,
    kwargs: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    target.call_method("sample", (), kwargs)
}

/// The correlated Gaussian of the sampler tests: (mean, cov, prec) for (d, cond, seed).
#[pyfunction]
#[pyo3(signature = (d=10, cond=1e3, seed=11))]
fn correlated_gaussian<'py>(
    py: Python<'py>,
    d: usize,
    cond: f64,
    seed: u64,
) -> PyResult<(Vector<'py>, Matrix<'py>, Matrix<'py>)> {
    if d < 2 || !(cond.is_finite() && cond >= 1.0) {
        return Err(value_err("need d ≥ 2 and a finite cond ≥ 1"));
    }
    let g = targets::correlated_gaussian(d, cond, seed);
    let cov = Array2::from_shape_vec((d, d), g.cov).map_err(|e| runtime_err(e.to_string()))?;
    let prec = Array2::from_shape_vec((d, d), g.prec).map_err(|e| runtime_err(e.to_string()))?;
    Ok((
        PyArray1::from_vec(py, g.mean),
        cov.into_pyarray(py),
        prec.into_pyarray(py),
    ))
}

fn nist_data() -> PyResult<&'static [nist::NistDataset]> {
    static D: OnceLock<Result<Vec<nist::NistDataset>, String>> = OnceLock::new();
    D.get_or_init(|| nist::embedded_datasets().map_err(|e| e.to_string()))
        .as_deref()
        .map_err(|e| runtime_err(format!("embedded NIST data: {e}")))
}

fn nist_find(name: &str) -> PyResult<&'static nist::NistDataset> {
    nist_data()?
        .iter()
        .find(|d| d.name == name)
        .ok_or_else(|| value_err(format!("no NIST problem `{name}`")))
}

/// The 27 embedded NIST StRD problems as dicts (name, difficulty, x, y, start1, start2,
/// certified values, standard errors, RSS and their digits).
#[pyfunction]
fn nist_problems<'py>(py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
    json_to_py(py, &nist_data()?)
}

/// Residuals f(xᵢ; b) − yᵢ of NIST problem `name` (Nelson: against ln y).
#[pyfunction]
fn nist_residuals<'py>(
    py: Python<'py>,
    name: &str,
    b: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let d = nist_find(name)?;
    let p = nist::NistProblem::new(d);
    let b = vector(b, p.n_params(), "b")?;
    let mut r = vec![0.0; p.n_residuals()];
    p.residuals(&b, &mut r)
        .map_err(|e| value_err(e.to_string()))?;
    Ok(PyArray1::from_vec(py, r))
}

/// (residuals, Jacobian) of NIST problem `name`.
#[pyfunction]
fn nist_jacobian<'py>(
    py: Python<'py>,
    name: &str,
    b: &Bound<'py, PyAny>,
) -> PyResult<(Vector<'py>, Matrix<'py>)> {
    let d = nist_find(name)?;
    let p = nist::NistProblem::new(d);
    let n = p.n_params();
    let b = vector(b, n, "b")?;
    let m = p.n_residuals();
    let (mut r, mut j) = (vec![0.0; m], vec![0.0; m * n]);
    p.jacobian(&b, &mut r, &mut j)
        .map_err(|e| value_err(e.to_string()))?;
    let ja = Array2::from_shape_vec((m, n), j).map_err(|e| runtime_err(e.to_string()))?;
    Ok((PyArray1::from_vec(py, r), ja.into_pyarray(py)))
}

/// cuticle's LM on NIST problem `name` from start 1 or 2: the scored result (dict) plus
/// `median_seconds` over `repeats` timed solves (GIL released).
#[pyfunction]
#[pyo3(signature = (name, start, repeats=1))]
fn nist_lm<'py>(
    py: Python<'py>,
    name: &str,
    start: u8,
    repeats: usize,
) -> PyResult<Bound<'py, PyAny>> {
    if !(start == 1 || start == 2) {
        return Err(value_err(format!(
            "start = {start}: NIST gives starts 1 and 2"
        )));
    }
    let d = nist_find(name)?;
    let s = LmSettings::default();
    let (res, secs) = py.detach(|| {
        let r = nist::run_nist_problem(d, start, &s);
        let p = nist::NistProblem::new(d);
        let x0 = if start == 1 { &d.start1 } else { &d.start2 };
        let bounds = lm::Bounds::unbounded(d.model.n_params());
        let mut t: Vec<f64> = (0..repeats.max(1))
            .map(|_| {
                let t0 = std::time::Instant::now();
                let rep = lm::solve(&p, x0, &bounds, &s);
                std::hint::black_box(&rep);
                t0.elapsed().as_secs_f64()
            })
            .collect();
        t.sort_by(f64::total_cmp);
        (r, t[t.len() / 2])
    });
    let out = json_to_py(py, &res)?;
    out.set_item("median_seconds", secs)?;
    Ok(out)
}

/// Log relative error of `value` against `certified` (digits, clipped to [0, digits]): the
/// scoring every solver's NIST result goes through.
#[pyfunction]
fn lre(value: f64, certified: f64, digits: u32) -> f64 {
    nist::lre(value, certified, digits)
}

/// The `cuticle` Python module.
#[pymodule]
#[pyo3(name = "cuticle")]
fn cuticle_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(models, m)?)?;
    m.add_function(wrap_pyfunction!(model_info, m)?)?;
    m.add_function(wrap_pyfunction!(eval, m)?)?;
    m.add_function(wrap_pyfunction!(fit, m)?)?;
    m.add_function(wrap_pyfunction!(sample, m)?)?;
    m.add_function(wrap_pyfunction!(correlated_gaussian, m)?)?;
    m.add_function(wrap_pyfunction!(nist_problems, m)?)?;
    m.add_function(wrap_pyfunction!(nist_residuals, m)?)?;
    m.add_function(wrap_pyfunction!(nist_jacobian, m)?)?;
    m.add_function(wrap_pyfunction!(nist_lm, m)?)?;
    m.add_function(wrap_pyfunction!(lre, m)?)?;
    m.add_class::<PyObjective>()?;
    m.add_class::<PyGaussian>()?;
    Ok(())
}
