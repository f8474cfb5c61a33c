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
#[derive(Debug, Clone, Copy)]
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
            parts,
        })
    }

    /// Components' model ids, in order.
    pub fn component_ids(&self) -> Vec<&'static str> {
        self.parts.iter().map(|p| p.model.id()).collect()
    }

    fn map_geoms(&self, geoms: &[Geometry]) -> Vec<Geometry> {
        match self.mode {
            GeometryMode::Direct => geoms.to_vec(),
            GeometryMode::Mirror => geoms
                .iter()
                .map(|g| Geometry {
                    theta_r: g.theta_i,
                    phi: std::f64::consts::PI,
                    ..*g
                })
                .collect(),
        }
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
        let g = self.map_geoms(geoms);
        out.iter_mut().for_each(|o| *o = T::cst(0.0));
        for part in &self.parts {
            let cp: Vec<T> = part
                .sources
                .iter()
                .map(|s| match *s {
                    Source::Param(i) => p[i],
                    Source::Fixed(v) => T::cst(v),
                })
                .collect();
            let m = part.model.outputs().len();
            let mut buf = vec![T::cst(0.0); g.len() * m];
            if cp.iter().all(|v| v.eps() == 0.0) {
                // A part that does not depend on this pass's parameter (the specular part in
                // a k_L pass, the diffuse part in a σs pass): plain f64, derivative 0.
                T::eval_const(part.model.as_ref(), &cp, &g, &mut buf)?;
            } else {
                T::eval_model(part.model.as_ref(), &cp, &g, &mut buf)?;
            }
            for (row, chunk) in buf.chunks_exact(m).enumerate() {
                for (k, &v) in chunk.iter().enumerate() {
                    if let Some(o) = part.out_map[k] {
                        out[row * n_out + o] += v;
                    }
                }
            }
        }
        Ok(())
    }
}

/// Scalars a `dyn Model` can be evaluated in.
trait EvalScalar: Real {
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
impl EvalScalar for f64 {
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
            let cp: Vec<f64> = part
                .sources
                .iter()
                .map(|s| match *s {
                    Source::Param(i) => p[i],
                    Source::Fixed(v) => v,
                })
                .collect();
            part.model.check_params(&cp)?;
        }
        Ok(())
    }
    fn check_geometry(&self, g: &Geometry) -> Result<(), ModelError> {
        let mapped = self.map_geoms(std::slice::from_ref(g));
        for part in &self.parts {
            part.model.check_geometry(&mapped[0])?;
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
