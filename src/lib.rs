//! # cuticle — spectro-polarimetric leaf reflectance: models, fits, uncertainty
//!
//! The engine crate. Physics lives in [`cuticle_models`] (re-exported as [`models`]); this crate
//! adds the model [`registry`] with declared composites, batch evaluation ([`eval`]), the
//! solvers ([`solve`]) and the CLI (`src/bin/cuticle.rs`).
//!
//! ```
//! use cuticle::registry::Registry;
//! use cuticle::models::Geometry;
//! let reg = Registry::builtin().unwrap();
//! let fresnel = reg.get("fresnel").unwrap();
//! let mut out = vec![0.0; fresnel.outputs().len()];
//! fresnel.eval(&[1.5, 0.0], &[Geometry::from_deg(0.0, 0.0, 0.0, 550.0)], &mut out).unwrap();
//! assert!((out[0] - 0.04).abs() < 1e-15); // R(0) = ((n−1)/(n+1))²
//! ```

pub use cuticle_models as models;

pub mod acquire;
pub mod batch;
pub mod compare;
pub mod data;

pub mod demo;
pub mod describe;
pub mod eval;
pub mod fit;
pub mod fit_study;
pub mod fit_warnings;
pub mod ghs_fft;
pub mod ghs_study;
pub mod modes;
pub mod par;
#[cfg(feature = "plot")]
pub mod plot;
pub mod problem;
pub mod prospect_fit;
#[cfg(feature = "python")]
pub mod python;
pub mod recovery;
pub mod reduce;
pub mod registry;
#[cfg(feature = "plot")]
pub mod report;
pub mod sample;
pub mod solve;
pub mod stability;
pub mod table;

#[cfg(test)]
mod jobs_tests;
