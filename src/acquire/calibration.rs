//! The radiometric calibration of a run (`RUN/calibration.toml`): everything (T26) and the
//! white reference (T5) need. The key-by-key description is in the [module
//! documentation](super#runcalibrationtoml).
//!
//! The types and their rules are the reduction's ([`crate::reduce::Calibration`], one
//! definition for the file both sides read and write): every table carries its own wavelength
//! axis and is interpolated linearly in λ between its nodes (exact at a node, an error
//! outside); gains and polarizer angles must match exactly. This file adds what acquisition
//! needs: errors naming the key without a source text, the file header, (T26) and plan coverage.

use crate::reduce::run::interp;
pub use crate::reduce::{Calibration, GainCoefficients, PolarizerCalibration, WhiteReference};
use std::path::Path;

/// A calibration that cannot serve a run.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{source_name}: calibration `{key}`: {message}")]
pub struct CalibrationError {
    /// File name (or `<simulator>`).
    pub source_name: String,
    /// The key at fault.
    pub key: String,
    /// What is wrong and how to fix it.
    pub message: String,
}

fn cerr(source: &str, key: &str, message: impl Into<String>) -> CalibrationError {
    CalibrationError {
        source_name: source.to_string(),
        key: key.to_string(),
        message: message.into(),
    }
}

impl Calibration {
    /// Parse (strict: unknown keys are errors) and check.
    pub fn from_toml(text: &str, source_name: &str) -> Result<Self, CalibrationError> {
        let c: Calibration = toml::from_str(text).map_err(|e| CalibrationError {
            source_name: source_name.to_string(),
            key: "-".into(),
            message: e.to_string(),
        })?;
        c.check(source_name)?;
        Ok(c)
    }

    /// Read a calibration file.
    pub fn load(path: &Path) -> Result<Self, CalibrationError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| cerr(&name, "-", e.to_string()))?;
        Self::from_toml(&text, &name)
    }

    /// The TOML text written to `RUN/calibration.toml` (full f64 precision), after a comment
    /// line naming its `source`.
    pub fn to_toml_with_source(&self, source: &str) -> String {
        let mut s = format!(
            "# Radiometric calibration of this run: {}.\n\
             # (T26) L = C(G,λ)/τe · (DN − B) · A_adj(α) / (2 T(λ)); keys: src/acquire/mod.rs.\n",
            source.replace('\n', " ")
        );
        s.push_str(&toml::to_string(self).unwrap_or_default());
        s
    }

    /// Structural checks — the reduction's rules ([`Calibration::parse`]): non-empty tables of
    /// equal lengths, strictly increasing positive wavelengths, C > 0, T and ρ in (0, 1],
    /// distinct gains, distinct angles in [0, 180), A_adj > 0, B ≥ 0.
    pub fn check(&self, source: &str) -> Result<(), CalibrationError> {
        match self.fault() {
            None => Ok(()),
            Some(f) => {
                let key = match (f.table, f.key) {
                    (Some(t), Some(k)) if t == "coefficient" => {
                        format!("{t}[{}].{k}", f.occurrence)
                    }
                    (Some(t), Some(k)) => format!("{t}.{k}"),
                    (Some(t), None) => t.to_string(),
                    (None, Some(k)) => k.to_string(),
                    (None, None) => "-".into(),
                };
                Err(cerr(source, &key, f.message))
            }
        }
    }

    /// C(G, λ) for a listed gain, interpolated in λ.
    pub fn c(&self, gain: f64, wavelength_nm: f64) -> Option<f64> {
        let g = self.coefficient.iter().find(|g| g.gain == gain)?;
        interp(&g.wavelength_nm, &g.c, wavelength_nm)
    }

    /// T(λ), interpolated.
    pub fn transmission(&self, wavelength_nm: f64) -> Option<f64> {
        let p = self.polarizer.as_ref()?;
        interp(&p.wavelength_nm, &p.transmission, wavelength_nm)
    }

    /// A_adj(α) at a listed angle.
    pub fn a_adj(&self, alpha_deg: f64) -> Option<f64> {
        let p = self.polarizer.as_ref()?;
        let i = p.alpha_deg.iter().position(|&a| a == alpha_deg)?;
        Some(p.adjust[i])
    }

    /// Radiance by (T26): L(λ, α) = C(G,λ)/τe · (DN − B) · A_adj(α) / (2 T(λ)), in
    /// W m⁻² sr⁻¹ nm⁻¹, for a (mean) digital number `dn` and dark level `b`. `None` when the
    /// gain or angle is not listed or λ is outside a table.
    pub fn radiance(
        &self,
        dn: f64,
        b: f64,
        exposure_s: f64,
        gain: f64,
        wavelength_nm: f64,
        alpha_deg: f64,
    ) -> Option<f64> {
        let c = self.c(gain, wavelength_nm)?;
        let a = self.a_adj(alpha_deg)?;
        let t = self.transmission(wavelength_nm)?;
        Some(c / exposure_s * (dn - b) * a / (2.0 * t))
    }

    /// Check that this calibration serves every (band, gain) and polarizer angle of a plan.
    pub fn covers(
        &self,
        source: &str,
        bands: &[(f64, f64)],
        alphas: &[f64],
    ) -> Result<(), CalibrationError> {
        for &(w, g) in bands {
            if !self.coefficient.iter().any(|c| c.gain == g) {
                return Err(cerr(
                    source,
                    "coefficient",
                    format!("no C(G, λ) table for the plan's gain {g}"),
                ));
            }
            if self.c(g, w).is_none() {
                return Err(cerr(
                    source,
                    "coefficient.wavelength_nm",
                    format!("the plan's band {w} nm is outside the C table of gain {g}"),
                ));
            }
            if self.transmission(w).is_none() {
                return Err(cerr(
                    source,
                    "polarizer.wavelength_nm",
                    format!("no T(λ) at the plan's band {w} nm"),
                ));
            }
            if self.white_reflectance(w).is_err() {
                return Err(cerr(
                    source,
                    "white_reference.wavelength_nm",
                    format!("no ρ_Ba(λ) at the plan's band {w} nm"),
                ));
            }
        }
        for &a in alphas {
            if self.a_adj(a).is_none() {
                return Err(cerr(
                    source,
                    "polarizer.alpha_deg",
                    format!("no A_adj for the plan's α = {a}°"),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Calibration {
        Calibration {
            dark_level_dn: Some(33.0),
            coefficient: vec![GainCoefficients {
                gain: 256.0,
                wavelength_nm: vec![460.0, 550.0],
                c: vec![1e-5, 2e-5],
            }],
            polarizer: Some(PolarizerCalibration {
                wavelength_nm: vec![460.0, 550.0],
                transmission: vec![0.38, 0.41],
                alpha_deg: vec![0.0, 90.0],
                adjust: vec![1.0, 1.1],
            }),
            white_reference: WhiteReference {
                wavelength_nm: vec![460.0, 550.0],
                reflectance: vec![0.992, 0.993],
            },
        }
    }

    #[test]
    fn calibration_toml_round_trips_exactly() {
        let c = sample();
        let text = c.to_toml_with_source("test");
        let d = Calibration::from_toml(&text, "c.toml").unwrap();
        assert_eq!(c, d);
        assert!(text.contains("[[coefficient]]") && text.contains("[polarizer]"));
        assert!(text.contains("[white_reference]"));
    }

    #[test]
    fn calibration_rejects_unknown_keys_and_bad_tables() {
        let text = sample()
            .to_toml_with_source("t")
            .replace("dark_level_dn", "dark_levl_dn");
        let e = Calibration::from_toml(&text, "c.toml").unwrap_err();
        assert!(e.to_string().contains("dark_levl_dn"), "{e}");
        let mut c = sample();
        c.white_reference.reflectance.pop();
        assert!(c
            .check("x")
            .unwrap_err()
            .to_string()
            .contains("white_reference"));
        let mut c = sample();
        c.coefficient[0].wavelength_nm = vec![550.0, 460.0];
        assert!(c.check("x").unwrap_err().to_string().contains("increasing"));
        let mut c = sample();
        c.polarizer.as_mut().unwrap().alpha_deg[1] = 0.0;
        assert!(c.check("x").unwrap_err().to_string().contains("distinct"));
        let mut c = sample();
        c.polarizer.as_mut().unwrap().transmission[0] = 1.2;
        assert!(c.check("x").is_err());
    }

    #[test]
    fn calibration_radiance_is_t26_with_interpolated_tables() {
        let c = sample();
        let l = c.radiance(532.0, 33.0, 0.2, 256.0, 550.0, 90.0).unwrap();
        let want = 2e-5 / 0.2 * (532.0 - 33.0) * 1.1 / (2.0 * 0.41);
        assert!((l - want).abs() < 1e-15 * want);
        // Between nodes: linear in λ.
        let mid = c.c(256.0, 505.0).unwrap();
        assert!((mid - 1.5e-5).abs() < 1e-20);
        assert!(c.radiance(532.0, 33.0, 0.2, 128.0, 550.0, 90.0).is_none());
        assert!(c.radiance(532.0, 33.0, 0.2, 256.0, 551.0, 90.0).is_none());
        assert!(c.covers("x", &[(460.0, 256.0)], &[0.0, 45.0]).is_err());
        assert!(c.covers("x", &[(500.0, 256.0)], &[0.0, 90.0]).is_ok());
        assert!(c.covers("x", &[(600.0, 256.0)], &[0.0]).is_err());
    }
}
