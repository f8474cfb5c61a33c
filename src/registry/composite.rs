//! Declared composites: models built from registered components without writing Rust.
//!
//! A composite is a TOML declaration (see `composites.toml` beside this file, embedded in the
//! binary, and [`crate::registry::Registry::add_composites_toml`] for user files):
//!
//! ```toml
//! [[composite]]
//! id = "leaf_mirror"
//! summary = "…"
//! geometry = "mirror"              # "direct" (default): components see the caller's geometry;
//!                                  # "mirror": inputs θi, λ; components get θr = θi, φ = 180°
//! outputs = ["brf_s", "brf_p", "brf"]
//! components = [
//!   { model = "specular_mirror", prefix = "spec_" },
//!   { model = "lambertian_cuticle", prefix = "diff_" },
//! ]
//! [composite.share]                # public name -> component parameters it drives (ties)
//! n_w = ["spec_n_w", "diff_n_w"]
//! sigma_nm = ["spec_sigma_nm"]     # a one-element share is a rename
//! [composite.fixed]                # component parameters held at a value
//! diff_k_sub = 0.0
//! ```
//!
//! Each composite output is the **sum** over the components that provide an output of that
//! name (incoherent superposition: BRFs, channel BRFs and Stokes parameters add). A component
//! parameter is exposed under `prefix + name` unless it is shared or fixed. Unknown keys,
//! unknown models or parameters, a parameter both shared and fixed, two public parameters with
//! one name, an output no component provides, and a fixed value outside its range are errors
//! naming the composite and the key.

use super::RegistryError;
use crate::problem::with_scratch;
use cuticle_models::model::{
    check_ranges, eval_as_constants, Capabilities, Geometry, Input, Model, ModelError, OutputSpec,
    ParamSpec,
};
use cuticle_models::scalar::{Dual, Real};
use cuticle_models::Dual4;
use serde::Deserialize;
use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

/// The file shape: a list of composites.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct CompositeFile {
    #[serde(default)]
    pub composite: Vec<CompositeDecl>,
}

/// One declared composite.
#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub(crate) struct CompositeDecl {
    pub id: String,
    pub summary: String,
    #[serde(default)]
    pub geometry: GeometryMode,
    pub outputs: Vec<String>,
    pub components: Vec<ComponentDecl>,
    #[serde(default)]
    pub share: BTreeMap<String, Vec<String>>,
    #[serde(default)]
    pub fixed: BTreeMap<String, f64>,
}

/// One component of a composite.
#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub(crate) struct ComponentDecl {
    pub model: String,
    #[serde(default)]
    pub prefix: String,
}

/// How the composite's geometry reaches its components.
#[derive(Debug, Deserialize, Clone, Copy, Default, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum GeometryMode {
    /// Components see the caller's geometry.
    #[default]
    Direct,
    /// Mirror-reflection mode (SPEC §8, thesis mirror scans): the caller gives θi and λ; the
    /// components see θr = θi and φ = 180° (forward half-plane).
    Mirror,
}

/// Where a component parameter takes its value from.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Source {
    Param(usize),
    Fixed(f64),
}

struct Part {
    model: Arc<dyn Model>,
    sources: Vec<Source>,
    /// For each component output: the composite output it adds into, if any.
    out_map: Vec<Option<usize>>,
}

/// A composite model: a validated declaration evaluated as a sum of components.
pub struct Composite {
    id: &'static str,
    summary: &'static str,
    mode: GeometryMode,
    params: &'static [ParamSpec],
    inputs: &'static [Input],
    outputs: &'static [OutputSpec],
    caps: Capabilities,
    parts: Vec<Part>,
    /// `specular_mirror` + `lambertian_cuticle` in mirror geometry with one wax (the thesis
    /// `leaf_mirror`): evaluated by the fused kernel [`cuticle_models::leaf::mirror_pair`],
    /// which computes the film once per geometry for both parts.
    mirror_pair: bool,
}

fn leak_str(s: String) -> &'static str {
    Box::leak(s.into_boxed_str())
}

fn err(id: &str, msg: String) -> RegistryError {
    RegistryError::Composite {
        id: id.to_string(),
        message: msg,
    }
}

impl Composite {
    /// Validate a declaration against the models known so far.
    pub(crate) fn build(
        decl: &CompositeDecl,
        known: &HashMap<String, Arc<dyn Model>>,
    ) -> Result<Self, RegistryError> {
        let id = decl.id.as_str();
        if !is_snake(id) {
            return Err(err(
                id,
                "id must be snake_case ([a-z0-9_], starting with a letter)".into(),
            ));
        }
        if decl.components.is_empty() {
            return Err(err(
                id,
                "`components` is empty; list at least one {model = \"…\"}".into(),
            ));
        }
        // Component parameters, by their default (prefixed) names.
        let mut comp_models = Vec::new();
        let mut prefixed: Vec<(String, usize, usize)> = Vec::new(); // (name, comp, param idx)
        for (ci, c) in decl.components.iter().enumerate() {
            let m = known.get(&c.model).ok_or_else(|| {
                err(
                    id,
                    format!(
                        "component {ci}: unknown model `{}`; known models: {}",
                        c.model,
                        sorted_keys(known)
                    ),
                )
            })?;
            for (pi, s) in m.params().iter().enumerate() {
                prefixed.push((format!("{}{}", c.prefix, s.name), ci, pi));
            }
            comp_models.push(m.clone());
        }
        let lookup: HashMap<&str, (usize, usize)> = {
            let mut h = HashMap::new();
            for (n, ci, pi) in &prefixed {
                if h.insert(n.as_str(), (*ci, *pi)).is_some() {
                    return Err(err(
                        id,
                        format!("two components expose parameter `{n}`; give them different `prefix`es or `share` it"),
                    ));
                }
            }
            h
        };
        let mut assigned: HashMap<(usize, usize), Source> = HashMap::new();
        let mut public: Vec<ParamSpec> = Vec::new();
        let mut public_names: HashMap<String, usize> = HashMap::new();
        // Shares (ties and renames).
        for (pub_name, targets) in &decl.share {
            if !is_snake(pub_name) {
                return Err(err(
                    id,
                    format!("share: public name `{pub_name}` must be snake_case"),
                ));
            }
            if targets.is_empty() {
                return Err(err(
                    id,
                    format!("share `{pub_name}`: list at least one component parameter"),
                ));
            }
            let idx = public.len();
            let mut spec: Option<ParamSpec> = None;
            for t in targets {
                let &(ci, pi) = lookup.get(t.as_str()).ok_or_else(|| {
                    err(
                        id,
                        format!(
                            "share `{pub_name}`: no component parameter `{t}` (known: {})",
                            prefixed_names(&prefixed)
                        ),
                    )
                })?;
                if assigned.insert((ci, pi), Source::Param(idx)).is_some() {
                    return Err(err(
                        id,
                        format!("component parameter `{t}` is shared twice"),
                    ));
                }
                let s = comp_models[ci].params()[pi];
                spec = Some(match spec {
                    None => s,
                    Some(mut acc) => {
                        if s.min > acc.min || (s.min == acc.min && s.min_open) {
                            acc.min = s.min;
                            acc.min_open = s.min_open;
                        }
                        if s.max < acc.max || (s.max == acc.max && s.max_open) {
                            acc.max = s.max;
                            acc.max_open = s.max_open;
                        }
                        acc.per_band |= s.per_band;
                        acc
                    }
                });
            }
            let mut spec = spec.expect("non-empty targets");
            if !spec.contains(spec.default) {
                return Err(err(
                    id,
                    format!(
                        "share `{pub_name}`: the shared ranges leave no room for the default {}",
                        spec.default
                    ),
                ));
            }
            spec.name = leak_str(pub_name.clone());
            public_names.insert(pub_name.clone(), idx);
            public.push(spec);
        }
        // Fixed values.
        for (name, &v) in &decl.fixed {
            let &(ci, pi) = lookup.get(name.as_str()).ok_or_else(|| {
                err(
                    id,
                    format!(
                        "fixed: no component parameter `{name}` (known: {})",
                        prefixed_names(&prefixed)
                    ),
                )
            })?;
            let s = comp_models[ci].params()[pi];
            if !s.contains(v) {
                return Err(err(
                    id,
                    format!(
                        "fixed `{name}` = {v} is outside {} {}",
                        s.range_text(),
                        s.unit
                    ),
                ));
            }
            if assigned.insert((ci, pi), Source::Fixed(v)).is_some() {
                return Err(err(
                    id,
                    format!("component parameter `{name}` is both shared and fixed"),
                ));
            }
        }
        // Everything else: exposed under its prefixed name.
        for (n, ci, pi) in &prefixed {
            if assigned.contains_key(&(*ci, *pi)) {
                continue;
            }
            if public_names.contains_key(n) {
                return Err(err(id, format!("public parameter `{n}` is declared twice (a share and a component parameter)")));
            }
            let idx = public.len();
            let mut s = comp_models[*ci].params()[*pi];
            s.name = leak_str(n.clone());
            public_names.insert(n.clone(), idx);
            public.push(s);
            assigned.insert((*ci, *pi), Source::Param(idx));
        }
        // Outputs.
        if decl.outputs.is_empty() {
            return Err(err(id, "`outputs` is empty".into()));
        }
        let mut outputs = Vec::new();
        for o in &decl.outputs {
            let spec = comp_models
                .iter()
                .flat_map(|m| m.outputs().iter())
                .find(|s| s.name == o)
                .copied()
                .ok_or_else(|| err(id, format!("output `{o}` is provided by no component")))?;
            if outputs.iter().any(|s: &OutputSpec| s.name == o) {
                return Err(err(id, format!("output `{o}` listed twice")));
            }
            outputs.push(spec);
        }
        // Public parameters in component order (first component parameter each one drives).
        let mut first: Vec<(usize, usize)> = vec![(usize::MAX, usize::MAX); public.len()];
        for (&(ci, pi), src) in &assigned {
            if let Source::Param(i) = *src {
                first[i] = first[i].min((ci, pi));
            }
        }
        let mut order: Vec<usize> = (0..public.len()).collect();
        order.sort_by_key(|&i| first[i]);
        let mut new_index = vec![0; public.len()];
        for (new, &old) in order.iter().enumerate() {
            new_index[old] = new;
        }
        let public: Vec<ParamSpec> = order.iter().map(|&i| public[i]).collect();
        for src in assigned.values_mut() {
            if let Source::Param(i) = src {
                *i = new_index[*i];
            }
        }
        let mut parts = Vec::new();
        let mut caps = Capabilities::default();
        let mut inputs: Vec<Input> = Vec::new();
        for (ci, m) in comp_models.iter().enumerate() {
            let sources = (0..m.params().len())
                .map(|pi| assigned[&(ci, pi)])
                .collect();
            let out_map = m
                .outputs()
                .iter()
                .map(|s| outputs.iter().position(|o| o.name == s.name))
                .collect();
            let c = m.capabilities();
            caps.spectral |= c.spectral;
            caps.polarized |= c.polarized;
            caps.angular |= c.angular;
            for &i in m.inputs() {
                if !inputs.contains(&i) {
                    inputs.push(i);
                }
            }
            parts.push(Part {
                model: m.clone(),
                sources,
                out_map,
            });
        }
        if decl.geometry == GeometryMode::Mirror {
            inputs.retain(|i| matches!(i, Input::ThetaI | Input::Wavelength));
            if !inputs.contains(&Input::ThetaI) {
                inputs.insert(0, Input::ThetaI);
            }
        }
        inputs.sort_by_key(|i| Input::ALL.iter().position(|a| a == i));
        Ok(Composite {
            id: leak_str(decl.id.clone()),
            summary: leak_str(decl.summary.clone()),
            mode: decl.geometry,
            params: Box::leak(public.into_boxed_slice()),
            inputs: Box::leak(inputs.into_boxed_slice()),
            outputs: Box::leak(outputs.into_boxed_slice()),
            caps,
            mirror_pair: is_mirror_pair(decl.geometry, &parts),
            parts,
        })
    }

    /// Components' model ids, in order.
    pub fn component_ids(&self) -> Vec<&'static str> {
        self.parts.iter().map(|p| p.model.id()).collect()
    }

    fn eval_generic<T: EvalScalar>(
        &self,
        p: &[T],
        geoms: &[Geometry],
        out: &mut [T],
    ) -> Result<(), ModelError> {
        let n_out = self.outputs.len();
        if p.len() != self.params.len() || out.len() != geoms.len() * n_out {
            return Err(ModelError::Shape(format!(
                "composite `{}`: {} parameters and {}×{n_out} outputs expected",
                self.id,
                self.params.len(),
                geoms.len()
            )));
        }
        out.iter_mut().for_each(|o| *o = T::cst(0.0));
        if self.mirror_pair {
            let (spec, diff) = (&self.parts[0], &self.parts[1]);
            return with_part_params(&spec.sources, p, |sp| {
                with_part_params(&diff.sources, p, |dp| {
                    // Same sums in the same order as below: 0 + specular + diffuse.
                    cuticle_models::leaf::mirror_pair(sp, dp, geoms, |i, so, dout| {
                        let row = &mut out[i * n_out..(i + 1) * n_out];
                        add_part(row, so, &spec.out_map);
                        add_part(row, dout, &diff.out_map);
                    })
                })
            });
        }
        // Per-thread buffers (the mapped geometries, each part's output block): a fit calls
        // this once per band and pass, so allocating them per call cost more than the sums.
        with_geoms(self.mode, geoms, |g| {
            T::with_buf(|buf| {
                for part in &self.parts {
                    with_part_params(&part.sources, p, |cp| {
                        let m = part.model.outputs().len();
                        // Every model writes its whole output block (a registry conformance
                        // test), so the buffer is resized, not cleared.
                        buf.resize(g.len() * m, T::cst(0.0));
                        let buf = &mut buf[..g.len() * m];
                        if cp.iter().all(|v| v.eps() == 0.0) {
                            // A part that does not depend on this pass's parameter (the
                            // specular part in a k_L pass, the diffuse part in a σs pass):
                            // plain f64, derivative 0.
                            T::eval_const(part.model.as_ref(), cp, g, buf)?;
                        } else {
                            T::eval_model(part.model.as_ref(), cp, g, buf)?;
                        }
                        for (row, block) in out.chunks_exact_mut(n_out).zip(buf.chunks_exact(m)) {
                            add_part(row, block, &part.out_map);
                        }
                        Ok(())
                    })?;
                }
                Ok(())
            })
        })
    }
}

/// True for the parts of the thesis `leaf_mirror`: `specular_mirror` then
/// `lambertian_cuticle`, mirror geometry, and the same source for each wax parameter
/// (n_w, n_w_slope, thickness_nm, n_sub) of both, so [`cuticle_models::leaf::mirror_pair`]
/// applies.
fn is_mirror_pair(mode: GeometryMode, parts: &[Part]) -> bool {
    let (spec_wax, diff_wax) = cuticle_models::leaf::MIRROR_PAIR_WAX;
    matches!(parts, [a, b]
        if mode == GeometryMode::Mirror
            && a.model.id() == "specular_mirror"
            && b.model.id() == "lambertian_cuticle"
            && a.sources[spec_wax] == b.sources[diff_wax])
}

/// Add one geometry's block of a part's outputs into the composite's `row`, each output to
/// the composite output it feeds (`out_map`), if any.
#[inline]
fn add_part<T: Real>(row: &mut [T], block: &[T], out_map: &[Option<usize>]) {
    for (&v, o) in block.iter().zip(out_map) {
        if let Some(o) = *o {
            row[o] += v;
        }
    }
}

/// Parameters a part holds on the stack (more go to the heap).
const STACK_PARAMS: usize = 16;

/// `f` on a part's parameter vector, from the composite's `p` and the part's sources (on the
/// stack for up to [`STACK_PARAMS`] parameters).
fn with_part_params<T: Real, R>(sources: &[Source], p: &[T], f: impl FnOnce(&[T]) -> R) -> R {
    let value = |s: &Source| match *s {
        Source::Param(i) => p[i],
        Source::Fixed(v) => T::cst(v),
    };
    if sources.len() <= STACK_PARAMS {
        let mut a = [T::cst(0.0); STACK_PARAMS];
        for (d, s) in a.iter_mut().zip(sources) {
            *d = value(s);
        }
        f(&a[..sources.len()])
    } else {
        let v: Vec<T> = sources.iter().map(value).collect();
        f(&v)
    }
}

/// The geometry a component sees: the caller's (direct mode) or its mirror view
/// (θr = θi, φ = 180°).
fn component_view(mode: GeometryMode, g: &Geometry) -> Geometry {
    match mode {
        GeometryMode::Direct => *g,
        GeometryMode::Mirror => Geometry {
            theta_r: g.theta_i,
            phi: std::f64::consts::PI,
            ..*g
        },
    }
}

thread_local! {
    static GEOMS: std::cell::RefCell<Vec<Geometry>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// `f` on the geometries the components see ([`component_view`]): the caller's slice in
/// direct mode, else mapped into a per-thread buffer ([`with_scratch`]).
fn with_geoms<R>(mode: GeometryMode, geoms: &[Geometry], f: impl FnOnce(&[Geometry]) -> R) -> R {
    match mode {
        GeometryMode::Direct => f(geoms),
        GeometryMode::Mirror => with_scratch(&GEOMS, |v| {
            v.clear();
            v.extend(geoms.iter().map(|g| component_view(mode, g)));
            f(v)
        }),
    }
}

/// Scalars a `dyn Model` can be evaluated in.
trait EvalScalar: Real {
    /// `f` on this thread's part-output buffer for this scalar (a fresh one when a nested
    /// composite holds it).
    fn with_buf<R>(f: impl FnOnce(&mut Vec<Self>) -> R) -> R;
    fn eval_model(
        m: &dyn Model,
        p: &[Self],
        g: &[Geometry],
        out: &mut [Self],
    ) -> Result<(), ModelError>;
    /// [`EvalScalar::eval_model`] for parameters without derivative parts: evaluated in f64
    /// (for f64 itself, the same call).
    fn eval_const(
        m: &dyn Model,
        p: &[Self],
        g: &[Geometry],
        out: &mut [Self],
    ) -> Result<(), ModelError> {
        eval_as_constants(m, p, g, out)
    }
}
/// [`EvalScalar::with_buf`] from a per-thread `RefCell<Vec<T>>` ([`with_scratch`]).
macro_rules! scratch_buf {
    ($t:ty) => {
        fn with_buf<R>(f: impl FnOnce(&mut Vec<$t>) -> R) -> R {
            thread_local! {
                static BUF: std::cell::RefCell<Vec<$t>> = const { std::cell::RefCell::new(Vec::new()) };
            }
            with_scratch(&BUF, f)
        }
    };
}

impl EvalScalar for f64 {
    scratch_buf!(f64);
    fn eval_model(
        m: &dyn Model,
        p: &[f64],
        g: &[Geometry],
        out: &mut [f64],
    ) -> Result<(), ModelError> {
        m.eval(p, g, out)
    }
    fn eval_const(
        m: &dyn Model,
        p: &[f64],
        g: &[Geometry],
        out: &mut [f64],
    ) -> Result<(), ModelError> {
        m.eval(p, g, out)
    }
}
impl EvalScalar for Dual {
    scratch_buf!(Dual);
    fn eval_model(
        m: &dyn Model,
        p: &[Dual],
        g: &[Geometry],
        out: &mut [Dual],
    ) -> Result<(), ModelError> {
        m.eval_dual(p, g, out)
    }
}

impl EvalScalar for Dual4 {
    scratch_buf!(Dual4);
    fn eval_model(
        m: &dyn Model,
        p: &[Dual4],
        g: &[Geometry],
        out: &mut [Dual4],
    ) -> Result<(), ModelError> {
        m.eval_dual4(p, g, out)
    }
}

impl Model for Composite {
    fn id(&self) -> &'static str {
        self.id
    }
    fn summary(&self) -> &'static str {
        self.summary
    }
    fn params(&self) -> &'static [ParamSpec] {
        self.params
    }
    fn inputs(&self) -> &'static [Input] {
        self.inputs
    }
    fn outputs(&self) -> &'static [OutputSpec] {
        self.outputs
    }
    fn capabilities(&self) -> Capabilities {
        self.caps
    }
    fn check_params(&self, p: &[f64]) -> Result<(), ModelError> {
        check_ranges(self.id, self.params, p)?;
        for part in &self.parts {
            with_part_params(&part.sources, p, |cp| part.model.check_params(cp))?;
        }
        Ok(())
    }
    fn check_geometry(&self, g: &Geometry) -> Result<(), ModelError> {
        let seen = component_view(self.mode, g);
        for part in &self.parts {
            part.model.check_geometry(&seen)?;
        }
        Ok(())
    }
    fn eval(&self, p: &[f64], geoms: &[Geometry], out: &mut [f64]) -> Result<(), ModelError> {
        self.eval_generic(p, geoms, out)
    }
    fn eval_dual(
        &self,
        p: &[Dual],
        geoms: &[Geometry],
        out: &mut [Dual],
    ) -> Result<(), ModelError> {
        self.eval_generic(p, geoms, out)
    }
    fn eval_dual4(
        &self,
        p: &[Dual4],
        geoms: &[Geometry],
        out: &mut [Dual4],
    ) -> Result<(), ModelError> {
        self.eval_generic(p, geoms, out)
    }
}

fn is_snake(s: &str) -> bool {
    let mut c = s.chars();
    matches!(c.next(), Some('a'..='z'))
        && c.all(|ch| ch.is_ascii_lowercase() || ch.is_ascii_digit() || ch == '_')
}

fn sorted_keys(known: &HashMap<String, Arc<dyn Model>>) -> String {
    let mut k: Vec<&str> = known.keys().map(|s| s.as_str()).collect();
    k.sort_unstable();
    k.join(", ")
}

fn prefixed_names(p: &[(String, usize, usize)]) -> String {
    p.iter()
        .map(|(n, _, _)| n.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::registry::{Registry, BUILTIN_COMPOSITES};

    /// The built-in declaration `id` built twice: as registered, and with the fused
    /// mirror-pair kernel switched off (the part-by-part sum).
    fn built_twice(id: &str) -> (Composite, Composite) {
        let reg = Registry::builtin().unwrap();
        let file: CompositeFile = toml::from_str(BUILTIN_COMPOSITES).unwrap();
        let decl = file.composite.iter().find(|d| d.id == id).unwrap();
        let fused = Composite::build(decl, &reg.map).unwrap();
        let mut plain = Composite::build(decl, &reg.map).unwrap();
        plain.mirror_pair = false;
        (fused, plain)
    }

    fn same_value(a: f64, b: f64) -> bool {
        a.to_bits() == b.to_bits()
    }

    #[test]
    fn composite_mirror_pair_kernel_gives_the_parts_sum_bit_for_bit() {
        let (fused, plain) = built_twice("leaf_mirror");
        assert!(fused.mirror_pair, "leaf_mirror must take the fused kernel");
        let names: Vec<&str> = fused.params().iter().map(|s| s.name).collect();
        let at = |n: &str| names.iter().position(|&x| x == n).unwrap();
        let geoms: Vec<Geometry> = (0..23)
            .map(|k| Geometry::from_deg(2.0 + 3.5 * k as f64, 0.0, 0.0, 450.0 + 17.0 * k as f64))
            .collect();
        let n = geoms.len() * fused.outputs().len();
        // Bare wax, a film, a dispersive film; a smooth and a rough surface.
        for (d, slope, sigma) in [
            (0.0, 0.0, 80.0),
            (403.0, -1.25e-4, 71.67),
            (2500.0, 2e-4, 3.0),
        ] {
            let mut p: Vec<f64> = fused.params().iter().map(|s| s.default).collect();
            p[at("thickness_nm")] = d;
            p[at("n_w_slope")] = slope;
            p[at("sigma_nm")] = sigma;
            p[at("k_l")] = 0.31;
            let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
            fused.eval(&p, &geoms, &mut a).unwrap();
            plain.eval(&p, &geoms, &mut b).unwrap();
            assert!(
                a.iter().zip(&b).all(|(x, y)| same_value(*x, *y)),
                "f64, d = {d}"
            );
            // One direction per parameter: the parts a pass does not reach run in f64 in
            // the plain sum and in dual arithmetic in the kernel; values agree to the bit,
            // derivatives exactly.
            for (k, name) in names.iter().enumerate() {
                let pd: Vec<Dual> = p
                    .iter()
                    .enumerate()
                    .map(|(t, &v)| Dual::new(v, if t == k { 1.0 } else { 0.0 }))
                    .collect();
                let (mut a, mut b) = (vec![Dual::default(); n], vec![Dual::default(); n]);
                fused.eval_dual(&pd, &geoms, &mut a).unwrap();
                plain.eval_dual(&pd, &geoms, &mut b).unwrap();
                for (x, y) in a.iter().zip(&b) {
                    assert!(
                        same_value(x.re, y.re) && x.eps == y.eps,
                        "{name}: {x:?} vs {y:?}"
                    );
                }
            }
            // Four directions: the LM's pass for σs, n_w, d, c(λ), and the other four.
            for dirs in [
                ["sigma_nm", "n_w", "thickness_nm", "k_l"],
                ["lc_nm", "n_w_slope", "n_sub", "omega_sr"],
            ] {
                let pd: Vec<Dual4> = (0..p.len())
                    .map(|t| {
                        let mut e = [0.0; 4];
                        for (j, dn) in dirs.iter().enumerate() {
                            if names[t] == *dn {
                                e[j] = 1.0;
                            }
                        }
                        Dual4::new(p[t], e)
                    })
                    .collect();
                let z = Dual4::new(0.0, [0.0; 4]);
                let (mut a, mut b) = (vec![z; n], vec![z; n]);
                fused.eval_dual4(&pd, &geoms, &mut a).unwrap();
                plain.eval_dual4(&pd, &geoms, &mut b).unwrap();
                for (x, y) in a.iter().zip(&b) {
                    assert!(
                        same_value(x.re, y.re) && x.eps == y.eps,
                        "{dirs:?}: {x:?} vs {y:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn composite_mirror_pair_kernel_only_where_the_wax_is_one() {
        let reg = Registry::builtin().unwrap();
        let builtin: CompositeFile = toml::from_str(BUILTIN_COMPOSITES).unwrap();
        for decl in &builtin.composite {
            let fused = Composite::build(decl, &reg.map).unwrap().mirror_pair;
            // leaf_mirror_lambert: the diffuse light meets no interface (its n_w is 1).
            assert_eq!(fused, decl.id == "leaf_mirror", "{}", decl.id);
        }
        // The leaf_mirror parts with the film thickness of the diffuse part held apart.
        let text = r#"
[[composite]]
id = "two_waxes"
summary = "specular film, bare diffuse"
geometry = "mirror"
outputs = ["brf_s", "brf_p"]
components = [
  { model = "specular_mirror", prefix = "spec_" },
  { model = "lambertian_cuticle", prefix = "diff_" },
]
[composite.share]
n_w = ["spec_n_w", "diff_n_w"]
n_w_slope = ["spec_n_w_slope", "diff_n_w_slope"]
n_sub = ["spec_n_sub", "diff_n_sub"]
[composite.fixed]
diff_thickness_nm = 0.0
"#;
        let file: CompositeFile = toml::from_str(text).unwrap();
        let c = Composite::build(&file.composite[0], &reg.map).unwrap();
        assert!(!c.mirror_pair);
        // Still evaluates (part by part) with different surfaces for the two parts.
        let p: Vec<f64> = c
            .params()
            .iter()
            .map(|s| {
                if s.name == "spec_thickness_nm" {
                    400.0
                } else {
                    s.default
                }
            })
            .collect();
        let g = [Geometry::from_deg(30.0, 0.0, 0.0, 550.0)];
        let mut out = vec![0.0; c.outputs().len()];
        c.eval(&p, &g, &mut out).unwrap();
        assert!(out.iter().all(|v| v.is_finite() && *v > 0.0));
    }
}
