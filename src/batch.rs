//! Fitting many leaves at once (`cuticle fit DIR/`): every dataset in a folder (dataset folders
//! and plain CSV files), every leaf in each, fitted in parallel (rayon), into one table — leaf,
//! species, each parameter ± stderr, χ²/dof, termination — and the per-species summary in the
//! shape of thesis Table 6 (mean, sd, max, min of each scalar parameter).
//!
//! Also the shared set-up of every fitting job: which channels a fit uses and the observations
//! a dataset gives a model ([`observations_for`]).

use crate::data::{Channel, Dataset, DatasetError};
use crate::fit::{fit_lm, FitError, FitSpec, FitSummary};
use crate::problem::Observation;
use cuticle_models::model::Model;
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

/// Batch errors (a leaf that fails to fit is a row, not an error).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BatchError {
    /// The folder cannot be read or holds no dataset.
    #[error("`{path}`: {reason}")]
    Folder {
        /// Folder.
        path: String,
        /// What is wrong and the fix.
        reason: String,
    },
    /// A dataset failed to load (the whole batch stops: nothing is silently dropped).
    #[error(transparent)]
    Data(#[from] DatasetError),
}

/// The channels a fit uses: `requested`, or s and p when the data have both, else total.
pub fn default_channels(ds: &Dataset, requested: &[Channel]) -> Vec<Channel> {
    if !requested.is_empty() {
        return requested.to_vec();
    }
    let has = |c: Channel| ds.channel().contains(&c);
    if has(Channel::S) && has(Channel::P) {
        vec![Channel::S, Channel::P]
    } else {
        vec![Channel::Total]
    }
}

/// The observations of `ds` in `channels` for `model` (its output names).
///
/// # Errors
/// A channel the model has no output for, or data the model cannot see (see
/// [`Dataset::to_observations`]).
pub fn observations_for(
    ds: &Dataset,
    model: &dyn Model,
    channels: &[Channel],
) -> Result<Vec<Observation>, DatasetError> {
    let chans = default_channels(ds, channels);
    let ds = ds.filter(|r| chans.contains(&r.channel));
    ds.check_model_geometry(model)?;
    let names: Vec<&str> = model.outputs().iter().map(|o| o.name).collect();
    ds.to_observations(&names)
}

/// Whether `path` is one dataset (a data file, or a folder holding `data.csv` or
/// `data.parquet`).
pub fn is_dataset(path: &Path) -> bool {
    if path.is_file() {
        return true;
    }
    crate::data::FORMATS
        .iter()
        .any(|f| path.join(f.file_name()).is_file())
}

/// The datasets in `dir`: sub-folders holding `data.csv` (or `data.parquet`) and `*.csv`
/// (`*.parquet`) files, sorted by name.
///
/// # Errors
/// An unreadable folder, or one with no dataset.
pub fn discover(dir: &Path) -> Result<Vec<PathBuf>, BatchError> {
    let rd = std::fs::read_dir(dir).map_err(|e| BatchError::Folder {
        path: dir.display().to_string(),
        reason: e.to_string(),
    })?;
    let mut out = Vec::new();
    for e in rd.flatten() {
        let p = e.path();
        let name = e.file_name().to_string_lossy().to_string();
        if name.starts_with('.') {
            continue;
        }
        let folder = p.is_dir() && is_dataset(&p);
        let csv = p.is_file() && crate::data::format_of_path(&p).is_some();
        if folder || csv {
            out.push(p);
        }
    }
    out.sort();
    if out.is_empty() {
        return Err(BatchError::Folder {
            path: dir.display().to_string(),
            reason: "holds no dataset (sub-folders with data.csv + manifest.toml, or *.csv files \
                     in the data-layer schema)"
                .into(),
        });
    }
    Ok(out)
}

/// One leaf's fit in a batch.
#[derive(Clone, Debug, Serialize)]
pub struct LeafFit {
    /// Dataset path.
    pub dataset: String,
    /// Leaf id.
    pub leaf_id: String,
    /// Species (manifest), if known.
    pub species: Option<String>,
    /// The fit, or why it could not be set up.
    pub fit: Result<FitSummary, String>,
}

/// Summary of one parameter over the leaves of one species (thesis Table 6 shape).
#[derive(Clone, Debug, Serialize)]
pub struct SpeciesStat {
    /// Species (`unknown` when no manifest names it).
    pub species: String,
    /// Parameter.
    pub param: String,
    /// Leaves with a successful fit.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (n − 1; NaN for one leaf).
    pub sd: f64,
    /// Largest.
    pub max: f64,
    /// Smallest.
    pub min: f64,
}

/// A batch result.
#[derive(Clone, Debug, Serialize)]
pub struct BatchReport {
    /// Model id.
    pub model: String,
    /// One row per leaf, in dataset then leaf order.
    pub leaves: Vec<LeafFit>,
    /// Per species and scalar parameter.
    pub species: Vec<SpeciesStat>,
    /// Wall time (s).
    pub seconds: f64,
}

/// Fit every leaf of every dataset in `dir` with `model`.
///
/// `progress` is called after each leaf with (done, total).
///
/// # Errors
/// An unreadable folder or dataset; a leaf whose fit cannot be set up is a row with its reason.
pub fn fit_folder(
    dir: &Path,
    model: Arc<dyn Model>,
    spec: &FitSpec,
    channels: &[Channel],
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<BatchReport, BatchError> {
    fit_datasets(&discover(dir)?, model, spec, channels, progress)
}

/// Fit every leaf of each dataset in `paths` (see [`fit_folder`]).
///
/// # Errors
/// As [`fit_folder`].
pub fn fit_datasets(
    paths: &[PathBuf],
    model: Arc<dyn Model>,
    spec: &FitSpec,
    channels: &[Channel],
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<BatchReport, BatchError> {
    let t0 = std::time::Instant::now();
    let mut jobs: Vec<(String, String, Option<String>, Dataset)> = Vec::new();
    for p in paths {
        let ds = Dataset::load(p)?;
        let species = ds.manifest().and_then(|m| m.species.clone());
        for leaf in ds.leaf_ids().to_vec() {
            let one = ds.filter(|r| r.leaf_id == leaf);
            jobs.push((p.display().to_string(), leaf, species.clone(), one));
        }
    }
    let total = jobs.len();
    let done = AtomicUsize::new(0);
    let leaves: Vec<LeafFit> = jobs
        .into_par_iter()
        .map(|(dataset, leaf_id, species, ds)| {
            let fit = observations_for(&ds, model.as_ref(), channels)
                .map_err(|e| e.to_string())
                .and_then(|obs| {
                    fit_lm(model.clone(), obs, spec).map_err(|e: FitError| e.to_string())
                });
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
            LeafFit {
                dataset,
                leaf_id,
                species,
                fit,
            }
        })
        .collect();
    let species = species_table(&leaves);
    Ok(BatchReport {
        model: model.id().to_string(),
        leaves,
        species,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Per-species statistics of every scalar parameter over the converged fits.
pub fn species_table(leaves: &[LeafFit]) -> Vec<SpeciesStat> {
    let mut keys: Vec<(String, String)> = Vec::new();
    let mut vals: Vec<Vec<f64>> = Vec::new();
    for l in leaves {
        let Ok(f) = &l.fit else { continue };
        if !f.success {
            continue;
        }
        let sp = l.species.clone().unwrap_or_else(|| "unknown".into());
        for p in f.params.iter().filter(|p| !p.name.contains('[')) {
            if p.bound == "Fixed" {
                continue;
            }
            let key = (sp.clone(), p.name.clone());
            match keys.iter().position(|k| *k == key) {
                Some(i) => vals[i].push(p.value),
                None => {
                    keys.push(key);
                    vals.push(vec![p.value]);
                }
            }
        }
    }
    keys.into_iter()
        .zip(vals)
        .map(|((species, param), v)| {
            let n = v.len();
            let mean = v.iter().sum::<f64>() / n as f64;
            let sd = if n > 1 {
                (v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1) as f64).sqrt()
            } else {
                f64::NAN
            };
            SpeciesStat {
                species,
                param,
                n,
                mean,
                sd,
                max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                min: v.iter().copied().fold(f64::INFINITY, f64::min),
            }
        })
        .collect()
}

impl BatchReport {
    /// Scalar parameter names over all fits, in first-seen order.
    fn param_names(&self) -> Vec<String> {
        let mut names: Vec<String> = Vec::new();
        for l in &self.leaves {
            if let Ok(f) = &l.fit {
                for p in f.params.iter().filter(|p| !p.name.contains('[')) {
                    if !names.contains(&p.name) {
                        names.push(p.name.clone());
                    }
                }
            }
        }
        names
    }

    /// The per-leaf table as CSV (empty fields where a value is missing).
    pub fn leaves_csv(&self) -> String {
        let names = self.param_names();
        let mut s = String::from("dataset,leaf_id,species");
        for n in &names {
            s.push_str(&format!(",{n},{n}_stderr"));
        }
        s.push_str(",reduced_chi2,n_obs,termination,success,seconds,error\n");
        for l in &self.leaves {
            s.push_str(&format!(
                "{},{},{}",
                csv_field(&l.dataset),
                csv_field(&l.leaf_id),
                csv_field(l.species.as_deref().unwrap_or(""))
            ));
            match &l.fit {
                Ok(f) => {
                    for n in &names {
                        match f.params.iter().find(|p| &p.name == n) {
                            Some(p) => s.push_str(&format!(
                                ",{:?},{}",
                                p.value,
                                p.stderr.map(|e| format!("{e:?}")).unwrap_or_default()
                            )),
                            None => s.push_str(",,"),
                        }
                    }
                    s.push_str(&format!(
                        ",{},{},{},{},{:.6},\n",
                        f.reduced_chi2.map(|v| format!("{v:?}")).unwrap_or_default(),
                        f.n_obs,
                        csv_field(&f.termination),
                        f.success,
                        f.seconds
                    ));
                }
                Err(e) => {
                    s.push_str(&",".repeat(2 * names.len()));
                    s.push_str(&format!(",,,,false,,{}\n", csv_field(e)));
                }
            }
        }
        s
    }

    /// The species table as CSV.
    pub fn species_csv(&self) -> String {
        let mut s = String::from("species,param,n,mean,sd,max,min\n");
        for r in &self.species {
            s.push_str(&format!(
                "{},{},{},{:?},{:?},{:?},{:?}\n",
                csv_field(&r.species),
                r.param,
                r.n,
                r.mean,
                r.sd,
                r.max,
                r.min
            ));
        }
        s
    }

    /// Both tables for a person.
    pub fn text(&self) -> String {
        let names = self.param_names();
        let mut s = format!(
            "{} leaves fitted with `{}` in {:.2} s\n",
            self.leaves.len(),
            self.model,
            self.seconds
        );
        s.push_str(&format!("{:<24} {:<14}", "leaf", "species"));
        for n in &names {
            s.push_str(&format!(" {:>26}", n));
        }
        s.push_str(&format!(" {:>10}  termination\n", "chi2/dof"));
        for l in &self.leaves {
            s.push_str(&format!(
                "{:<24} {:<14}",
                l.leaf_id,
                l.species.as_deref().unwrap_or("-")
            ));
            match &l.fit {
                Ok(f) => {
                    for n in &names {
                        let cell = match f.params.iter().find(|p| &p.name == n) {
                            Some(p) => match p.stderr {
                                Some(e) => format!("{:.5} ± {:.2e}", p.value, e),
                                None => format!("{:.5} (no se)", p.value),
                            },
                            None => "-".into(),
                        };
                        s.push_str(&format!(" {cell:>26}"));
                    }
                    s.push_str(&format!(
                        " {:>10}  {}\n",
                        f.reduced_chi2
                            .map(|v| format!("{v:.4}"))
                            .unwrap_or_else(|| "-".into()),
                        f.termination
                    ));
                }
                Err(e) => s.push_str(&format!("  not fitted: {e}\n")),
            }
        }
        s.push_str("\nper species (converged fits; thesis Table 6 form)\n");
        s.push_str(&format!(
            "{:<14} {:<12} {:>4} {:>14} {:>14} {:>14} {:>14}\n",
            "species", "parameter", "n", "mean", "sd", "max", "min"
        ));
        for r in &self.species {
            s.push_str(&format!(
                "{:<14} {:<12} {:>4} {:>14.6} {:>14.6} {:>14.6} {:>14.6}\n",
                r.species, r.param, r.n, r.mean, r.sd, r.max, r.min
            ));
        }
        s
    }
}

/// Quote a CSV field when it needs it.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}
