//! # cuticle-models — leaf-optics physics kernels
//!
//! Physics only: no solver, file format or CLI. Every kernel is written once over the scalar
//! trait [`scalar::Real`], so `f64` gives values and [`scalar::Dual`] gives exact Jacobians.
//! Each model module documents its equations (with SPEC/thesis equation numbers) and its
//! parameter table; [`model::Model`] is the contract the engine's registry uses.
//!
//! Conventions (SPEC §1): angles in radians inside this crate (degrees at the public API),
//! lengths and wavelengths in nm, φ = 0 backscatter and φ = π forward, s ≡ ⊥ ≡ TE, BRF = π·BRDF.

#![warn(missing_docs)]

pub mod complex;
pub mod dualn;
pub mod memo;
pub mod model;
pub mod scalar;
pub mod special;

pub mod cook_torrance;
pub mod fresnel;
pub mod ghs;
pub mod leaf;
pub mod polarization;
pub mod prospect_d;
pub mod roughness;
pub mod thin_film;

pub use dualn::{Dual4, DualN};
pub use model::{Geometry, Input, Model, ModelError, OutputSpec, ParamSpec};
pub use scalar::{Dual, Real};

/// Every built-in (non-composite) model, in display order.
pub fn builtin_models() -> Vec<Box<dyn Model>> {
    vec![
        Box::new(fresnel::Fresnel),
        Box::new(thin_film::ThinFilm),
        Box::new(roughness::Roughness),
        Box::new(cook_torrance::CookTorrance),
        Box::new(ghs::Ghs),
        Box::new(prospect_d::ProspectD),
        Box::new(leaf::LambertianCuticle),
        Box::new(leaf::ProspectCuticle),
        Box::new(leaf::SpecularMirror),
        Box::new(leaf::CookTorrancePol),
        Box::new(leaf::GhsPol),
    ]
}
