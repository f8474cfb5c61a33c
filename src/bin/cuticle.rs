//! `cuticle` command-line interface. Thin: parsing, file I/O and exit codes; the work is in the
//! library. Every error is one line naming the field, the value and the fix, exit status 2.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use cuticle::eval::{
    build_geometry, parse_assignment, parse_wavelengths, resolve_params, EvalPlan, Format,
};
use cuticle::registry::Registry;
use cuticle::table::NumTable;
use std::io::Write;
use std::path::{Path, PathBuf};

// Every `print!`/`println!`/`eprint!`/`eprintln!` of this file goes through [`emit`] (these
// shadow the std macros): a reader that closed early (`cuticle reduce RUN --out DS | head -1`)
// is not an error and never a panic. Output to the closed stream is dropped; the command
// still finishes its work (an acquisition is not abandoned because its log reader went away)
// and exits with its usual status.
macro_rules! print {
    ($($a:tt)*) => { $crate::emit(false, format_args!($($a)*)) };
}
macro_rules! println {
    () => { $crate::emit(false, format_args!("\n")) };
    ($($a:tt)*) => { $crate::emit(false, format_args!("{}\n", format_args!($($a)*))) };
}
macro_rules! eprint {
    ($($a:tt)*) => { $crate::emit(true, format_args!($($a)*)) };
}
macro_rules! eprintln {
    () => { $crate::emit(true, format_args!("\n")) };
    ($($a:tt)*) => { $crate::emit(true, format_args!("{}\n", format_args!($($a)*))) };
}

/// Write to stdout (or stderr) ignoring a closed reader; any other write error ends the
/// process with status 2 and a one-line message on stderr.
fn emit(to_stderr: bool, args: std::fmt::Arguments<'_>) {
    let res = if to_stderr {
        std::io::stderr().lock().write_fmt(args)
    } else {
        std::io::stdout().lock().write_fmt(args)
    };
    if let Err(e) = res {
        if e.kind() != std::io::ErrorKind::BrokenPipe && !to_stderr {
            let _ = writeln!(std::io::stderr(), "error: cannot write to stdout: {e}");
            std::process::exit(2);
        }
    }
}

#[derive(Parser)]
#[command(
    name = "cuticle",
    version,
    about = "Spectro-polarimetric leaf reflectance: models, fits, uncertainty"
)]
struct Cli {
    /// Extra composite declarations (TOML, same form as the embedded composites.toml).
    #[arg(long, global = true, value_name = "FILE.toml")]
    composites: Vec<PathBuf>,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Clone, Copy, ValueEnum)]
enum OutFormat {
    Csv,
    Json,
}

#[derive(Clone, Copy, ValueEnum)]
enum ListFormat {
    Text,
    Json,
}

#[derive(Subcommand)]
enum Cmd {
    /// The main job on embedded inputs: a virtual coffee leaf (thesis values) measured by the
    /// simulated instrument on the thesis mirror and BRF plans, reduced, fitted, sampled and
    /// compared; writes the datasets, figures and report.md.
    Demo {
        /// Output folder.
        #[arg(long, default_value = "cuticle-demo")]
        out: PathBuf,
        /// Seed of the simulated instrument's noise and of the samplers.
        #[arg(long, default_value_t = 2017)]
        seed: u64,
        /// Short scans (4 mirror bands, 2 BRF bands) for a first look.
        #[arg(long)]
        quick: bool,
        /// Keep the RUN folders (camera frames, ≈ 1.3 MB each) in OUT/runs/.
        #[arg(long)]
        keep_runs: bool,
    },
    /// Run a scan plan on a device (`sim`, `marlin:PORT`, `marlin-sim:PORT`) into a RUN folder.
    /// Prints frames, estimated duration and disk use first; `--resume` continues a partial
    /// RUN folder.
    Acquire {
        /// Scan plan (TOML), e.g. datasets/plans/thesis-mirror.toml.
        plan: PathBuf,
        /// Device: `sim` (simulated instrument), `marlin:PORT` (RAMPS board), `marlin-sim:PORT`.
        #[arg(long, default_value = "sim")]
        device: String,
        /// RUN folder to write (or resume).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Restrict the plan to these bands (nm), e.g. 460,550,660.
        #[arg(long)]
        bands: Option<String>,
        /// Only print the plan estimate.
        #[arg(long)]
        dry_run: bool,
        /// Continue the partial RUN folder given by --out: frames already there (journal,
        /// hashes checked) are skipped exactly. Without it a RUN folder holding frames is refused.
        #[arg(long)]
        resume: bool,
        /// Reduce as frames arrive and refit this model (bounded LM, default free set) after
        /// each completed geometry; estimates to stderr and RUN/fit_live.json.
        #[arg(long, value_name = "MODEL")]
        fit: Option<String>,
        /// With --fit: hold a parameter at a value, NAME=VALUE (repeatable).
        #[arg(long = "fix", value_name = "NAME=VALUE", requires = "fit")]
        fix: Vec<String>,
        /// With --fit: vary these parameters (comma separated).
        #[arg(long, value_delimiter = ',', requires = "fit")]
        free: Vec<String>,
        /// With --fit: vary these parameters per band (comma separated).
        #[arg(long = "per-band", value_delimiter = ',', requires = "fit")]
        per_band: Vec<String>,
        /// No progress bar (it is drawn only when stderr is a terminal).
        #[arg(long)]
        quiet: bool,
    },
    /// Reduce a RUN folder (frames + calibration) to a dataset: radiance (T26), ROI means with
    /// σ, Stokes (T8–T9), BRF against the white reference (T5, T10), DHRF (T6).
    Reduce {
        /// RUN folder written by `cuticle acquire` (or the instrument software).
        raw: PathBuf,
        /// Output dataset folder (data file + manifest.toml), or one file without manifest
        /// when it ends in .csv or .parquet.
        #[arg(long)]
        out: PathBuf,
        /// Data file format of an output folder: csv (data.csv) or parquet (data.parquet).
        #[arg(long, value_enum, default_value = "csv")]
        format: DataFormat,
        /// Do not compute DHRF rows.
        #[arg(long)]
        no_dhrf: bool,
        /// Leave out geometries with saturated pixels instead of stopping.
        #[arg(long)]
        skip_saturated: bool,
        /// No progress bar (it is drawn only when stderr is a terminal).
        #[arg(long)]
        quiet: bool,
    },
    /// Stability of the unpolarized part (T28): mean, RMSD and CV per band at one θi, like thesis
    /// Table 5.
    Stats {
        /// Dataset folder or CSV.
        dataset: PathBuf,
        /// Output format.
        #[arg(long, value_enum, default_value = "text")]
        format: TableFormat,
        /// Only these bands (nm), e.g. 478,550,662.
        #[arg(long)]
        bands: Option<String>,
    },
    /// Fit a model to a dataset with bounded Levenberg–Marquardt; report values ± stderr.
    /// DATASET may be a folder of datasets (sub-folders or CSV files): every leaf is fitted in
    /// parallel into one table plus the per-species summary (thesis Table 6 form).
    Fit {
        /// Dataset folder or CSV in the data-layer schema, or a folder of them.
        dataset: PathBuf,
        #[command(flatten)]
        setup: SetupArgs,
        /// Report format.
        #[arg(long, value_enum, default_value = "text")]
        format: ReportFormat,
        /// Batch mode: write the per-leaf table here (CSV, atomically) and the species table
        /// beside it (`<name>.species.csv`).
        #[arg(long, value_name = "FILE.csv")]
        out: Option<PathBuf>,
        /// One dataset: draw data ± σ, the fitted model and the residuals to STEM.png/.svg.
        #[arg(long, value_name = "STEM")]
        plot: Option<PathBuf>,
        /// Solver: `lm` (bounded Levenberg–Marquardt, with error bars) or, for comparison
        /// runs, the argmin solvers `nelder-mead`, `lbfgs`, `pso` (point estimates only).
        #[arg(long, default_value = "lm")]
        solver: String,
    },
    /// Sample the posterior (affine-invariant ensemble MCMC started at the LM mode): medians,
    /// 68 % / 95 % credible intervals, τ, ESS, R̂; chains saved append-only with --chains.
    Sample {
        /// Dataset folder or CSV in the data-layer schema.
        dataset: PathBuf,
        #[command(flatten)]
        setup: SetupArgs,
        /// Prior: NAME=normal(mean,sd) | lognormal(mu,sigma) | uniform(lo,hi) | halfcauchy(s) |
        /// truncnormal(mean,sd,lo,hi); repeatable. Others: uniform over their bounds.
        #[arg(long = "prior", value_name = "NAME=FAMILY(ARGS)")]
        prior: Vec<String>,
        /// Walkers (default max(32, 4·dim)).
        #[arg(long)]
        walkers: Option<usize>,
        /// Most steps; the run stops earlier once it is longer than --tau-factor·τ, τ stable.
        #[arg(long, default_value_t = 20_000)]
        steps: u64,
        /// Stop rule: chain length in units of τ (0: always run --steps).
        #[arg(long, default_value_t = 50.0)]
        tau_factor: f64,
        /// Ensemble moves NAME[:WEIGHT],… of stretch, de, snooker, t (Student-t independence
        /// proposal fitted to the other half of the ensemble). Default: t:0.7,de:0.2,snooker:0.1
        /// up to 10 free parameters, de:0.8,snooker:0.2 above (where the t fit to half the
        /// walkers is too noisy to be accepted).
        #[arg(long)]
        moves: Option<String>,
        /// Burn-in steps (default 2τ, at least 10 % of the run).
        #[arg(long)]
        burn: Option<u64>,
        /// Residuals along wavelength: `white` (independent, σ as given) or `ar1` (each
        /// output's σ scaled by √((1+ρ)/(1−ρ)), ρ the lag-1 autocorrelation of its residuals at
        /// the mode: honest intervals when the model's misfit is smooth, as PROSPECT-D's is).
        #[arg(long, default_value = "white", value_name = "white|ar1")]
        residual_correlation: String,
        /// Seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Folder for chain.csv (append-only), state.json and summary.json (with --tempering
        /// also rungs.csv: every rung's ladder, swaps and log likelihoods).
        #[arg(long, value_name = "DIR")]
        chains: Option<PathBuf>,
        /// Continue the run saved in --chains (a tempered one to --tempering-steps in all).
        #[arg(long)]
        resume: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// Report format.
        #[arg(long, value_enum, default_value = "text")]
        format: ListFormat,
        /// Draw the traces and the corner plot to STEM-trace.png/.svg and STEM-corner.png/.svg.
        #[arg(long, value_name = "STEM")]
        plot: Option<PathBuf>,
        /// Parallel tempering instead: every mode of --modes-param (default thickness_nm) with
        /// its weight, what LM from one start and from many finds, and the extra bands/angles
        /// that would remove the ambiguity (SPEC §7). Uses --tempering-steps, not --steps.
        #[arg(long)]
        tempering: bool,
        /// Tempering: finite temperatures (plus a β = 0 rung).
        #[arg(long, default_value_t = 8)]
        temps: usize,
        /// Tempering: steps (a third is burn-in unless --burn).
        #[arg(long, default_value_t = 3000)]
        tempering_steps: u64,
        /// Tempering: the parameter whose modes are reported.
        #[arg(long, default_value = "thickness_nm")]
        modes_param: String,
        /// Tempering: candidate extra bands, nm (comma separated; default 400–1000 every 25).
        #[arg(long, value_delimiter = ',')]
        extra_bands: Vec<f64>,
    },
    /// Compare candidate models on one dataset: χ²/dof, AIC, AICc, BIC, held-out-geometry
    /// cross-validation and the tempered log evidence, with a verdict; `--select` climbs the
    /// nesting ladder (Lambertian + Fresnel → + σs → GHS vs CT → + film → + diffuse
    /// polarization → + λ-dependent n_w) adding a component only while the data support it.
    Compare {
        /// Dataset folder or CSV in the data-layer schema.
        dataset: PathBuf,
        /// Candidate model ids (comma separated), each with its default free set.
        #[arg(long, value_delimiter = ',')]
        models: Vec<String>,
        /// Run the selection ladder for the dataset's geometry (mirror or BRF).
        #[arg(long)]
        select: bool,
        /// Vary these parameters in every candidate that has them (comma separated).
        #[arg(long, value_delimiter = ',')]
        free: Vec<String>,
        /// Hold a parameter in every candidate that has it: NAME=VALUE, repeatable.
        #[arg(long = "fix", value_name = "NAME=VALUE")]
        fix: Vec<String>,
        /// Bounds (also the evidence prior's box) in every candidate that has it: NAME=LO:HI.
        #[arg(long = "bounds", value_name = "NAME=LO:HI")]
        bounds: Vec<String>,
        /// Fit only these channels (default: s,p when present, else total).
        #[arg(long, value_delimiter = ',')]
        channels: Vec<String>,
        /// Seed of the folds and the samplers.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Cross-validation folds over distinct geometries (0: one per geometry, at most 40).
        #[arg(long, default_value_t = 0)]
        folds: usize,
        /// Skip the log evidence (selection then uses the held-out error).
        #[arg(long)]
        no_evidence: bool,
        /// Evidence: steps per rung after burn-in.
        #[arg(long, default_value_t = 600)]
        evidence_steps: u64,
        /// Evidence: burn-in steps (ladder adaptation).
        #[arg(long, default_value_t = 300)]
        evidence_burn: u64,
        /// Evidence: temperature ratio of adjacent rungs.
        #[arg(long, default_value_t = 1.6)]
        evidence_ratio: f64,
        /// Selection: Δ ln Z needed to add a component (default ln 10: Bayes factor 10).
        #[arg(long, default_value_t = std::f64::consts::LN_10)]
        threshold: f64,
        /// Selection rule: both (evidence, held-out not worse), evidence, held-out.
        #[arg(long, value_enum, default_value = "both")]
        rule: RuleArg,
        /// Output format.
        #[arg(long, value_enum, default_value = "text")]
        format: CompareFormat,
    },
    /// Studies that chart speed against accuracy.
    Study {
        #[command(subcommand)]
        what: StudyCmd,
    },
    /// Check the install against reference suites.
    Validate {
        #[command(subcommand)]
        what: ValidateCmd,
    },
    /// List registered models, or `models show ID` for one model's parameter table.
    Models {
        #[command(subcommand)]
        show: Option<ShowCmd>,
        /// Output format.
        #[arg(long, value_enum, default_value = "text")]
        format: ListFormat,
    },
    /// Figures of a BRF scan: `plot brf` (polar maps of total, polarized and unpolarized BRF
    /// over the hemisphere, measured and/or modelled) and `plot dhrf` (DHRF against PROSPECT-D).
    Plot {
        #[command(subcommand)]
        what: PlotCmd,
    },
    /// Evaluate a model over parameter sets × geometries (CSV or JSON, full f64 precision).
    Eval {
        /// Model id (`cuticle models` lists them).
        model: String,
        /// Set a parameter (the rest take defaults): NAME=VALUE, repeatable.
        #[arg(long = "set", value_name = "NAME=VALUE")]
        set: Vec<String>,
        /// One parameter set per row (columns = parameter names); output gets a `row` column.
        #[arg(long, value_name = "FILE.csv")]
        params: Option<PathBuf>,
        /// Geometry rows: columns among theta_i_deg, theta_r_deg, phi_deg (0 = backscatter,
        /// 180 = forward), wavelength_nm.
        #[arg(long, value_name = "FILE.csv")]
        geometry: Option<PathBuf>,
        /// A geometry value held for every row: NAME=VALUE, repeatable (e.g. theta_i_deg=30).
        #[arg(long = "geom", value_name = "NAME=VALUE")]
        geom: Vec<String>,
        /// Wavelengths: START:STOP:STEP (inclusive) or a list, nm; crossed with the geometry rows.
        #[arg(long, value_name = "400:2500:1 | 460,550,660")]
        wavelengths: Option<String>,
        /// Output format.
        #[arg(long, value_enum, default_value = "csv")]
        format: OutFormat,
        /// Write to this file (atomically: temp file, then rename) instead of stdout.
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
}

/// The parameter set-up shared by `fit` and `sample`.
#[derive(clap::Args)]
struct SetupArgs {
    /// Model id.
    #[arg(long)]
    model: String,
    /// Vary these parameters (comma separated); default: sigma_nm/slope and per-band ones.
    #[arg(long, value_delimiter = ',')]
    free: Vec<String>,
    /// Vary these parameters per band (comma separated).
    #[arg(long = "per-band", value_delimiter = ',')]
    per_band: Vec<String>,
    /// Hold a parameter: NAME=VALUE, repeatable.
    #[arg(long = "fix", value_name = "NAME=VALUE")]
    fix: Vec<String>,
    /// Start value: NAME=VALUE, repeatable.
    #[arg(long = "start", value_name = "NAME=VALUE")]
    start: Vec<String>,
    /// Bounds: NAME=LO:HI, repeatable.
    #[arg(long = "bounds", value_name = "NAME=LO:HI")]
    bounds: Vec<String>,
    /// Fit only these channels (comma separated: total, s, p, stokes_q, stokes_u, pol,
    /// unpol); default: s,p when present, else total (channels of one geometry share frames,
    /// so fit an independent subset).
    #[arg(long, value_delimiter = ',')]
    channels: Vec<String>,
}

impl SetupArgs {
    fn channels(&self) -> Result<Vec<cuticle::data::Channel>> {
        self.channels
            .iter()
            .map(|c| {
                cuticle::data::Channel::parse(c).ok_or_else(|| {
                    anyhow::anyhow!(
                        "--channels: `{c}` is not a channel (total, s, p, stokes_q, stokes_u, pol, unpol)"
                    )
                })
            })
            .collect()
    }

    fn spec(&self) -> Result<cuticle::fit::FitSpec> {
        let parse_bound = |t: &String| -> Result<(String, f64, f64)> {
            let bad =
                || anyhow::anyhow!("--bounds `{t}`: expected NAME=LO:HI, e.g. sigma_nm=10:250");
            let (n, r) = t.split_once('=').ok_or_else(bad)?;
            let (lo, hi) = r.split_once(':').ok_or_else(bad)?;
            Ok((
                n.trim().to_string(),
                lo.trim().parse().map_err(|_| bad())?,
                hi.trim().parse().map_err(|_| bad())?,
            ))
        };
        Ok(cuticle::fit::FitSpec {
            free: self.free.clone(),
            per_band: self.per_band.clone(),
            fixed: self
                .fix
                .iter()
                .map(|s| parse_assignment(s))
                .collect::<Result<_, _>>()?,
            start: self
                .start
                .iter()
                .map(|s| parse_assignment(s))
                .collect::<Result<_, _>>()?,
            bounds: self.bounds.iter().map(parse_bound).collect::<Result<_>>()?,
        })
    }
}

#[derive(Subcommand)]
enum StudyCmd {
    /// Speed versus accuracy of the roughness job: LM at 1/4/12/36 bands, L-BFGS, Nelder–Mead,
    /// particle swarm and the MCMC median on simulated coffee leaves; writes
    /// fit_speed_accuracy.csv/.png/.svg.
    Fit {
        /// Output folder.
        #[arg(long, default_value = "fit-study")]
        out: PathBuf,
        /// Simulated leaves per method.
        #[arg(long, default_value_t = 5)]
        leaves: usize,
        /// Seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// GHS speed versus accuracy over the thesis BRF cube: every route and knob; writes
    /// ghs_speed_accuracy.csv/.png/.svg.
    Ghs {
        /// Output folder.
        #[arg(long, default_value = "ghs-study")]
        out: PathBuf,
    },
    /// Stability where methods fail: σs × wax thickness × noise × starts, LM and the argmin
    /// solvers; convergence rate and bias per cell (stability*.csv, heat maps per method).
    Stability {
        /// Output folder.
        #[arg(long, default_value = "stability-study")]
        out: PathBuf,
        /// A 2 × 2 grid, two starts, LM and L-BFGS (seconds).
        #[arg(long)]
        quick: bool,
        /// Only the lobe-model map (GHS vs Cook–Torrance on BRF data; stability_lobe.csv).
        #[arg(long)]
        lobe_only: bool,
        /// Seed of the simulated noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

#[derive(Subcommand)]
enum ValidateCmd {
    /// Recovery on simulated leaves (SPEC §11 species, thesis mirror plan, seeded noise): σs
    /// coverage of the 68 % / 95 % intervals; exits 1 if a rate is off by more than 5 points.
    Recovery {
        /// Repeats per species.
        #[arg(long, default_value_t = 200)]
        repeats: usize,
        /// Relative noise of each value.
        #[arg(long, default_value_t = 0.02)]
        noise: f64,
        /// Seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output: `text` (per-species table) or `csv` (every repeat).
        #[arg(long, value_enum, default_value = "text")]
        format: TableFormat,
    },
    /// Seeded MCMC correctness targets (Gaussian, Rosenbrock, bimodal, wrong target, snooker,
    /// evidence); exits 1 if a check fails.
    Mcmc,
    /// NIST StRD nonlinear regression suite (27 problems × 2 starts): digits of agreement
    /// (LRE) of parameters, standard errors and residual sum of squares; exits 1 if the bar
    /// (≥ 6 digits on every parameter, ≥ 2 on every standard error) is missed.
    NistStrd {
        /// Read the .dat files from this folder instead of the embedded copies.
        #[arg(long, value_name = "DIR")]
        data: Option<PathBuf>,
        /// Output format.
        #[arg(long, value_enum, default_value = "text")]
        format: TableFormat,
    },
    /// PROSPECT-D inversion of the 276 ANGERS leaves (R and T) on the full range and the
    /// published optimal windows, against the published accuracy (SPEC §9); exits 1 if a bar
    /// is missed.
    Angers {
        /// The ANGERS folder (biochemistry.csv, reflectance.csv, transmittance.csv).
        #[arg(
            long,
            value_name = "DIR",
            default_value = "../shared/data/prospect/datasets/angers"
        )]
        data: PathBuf,
        /// Invert on this window only (nm), e.g. 400:2500 or 700:720; default: the full range
        /// and the windows 700:720 (Cab), 520:560 (Car), 1700:2400 (EWT, LMA).
        #[arg(long, value_name = "LO:HI")]
        window: Option<String>,
        /// Merit: `rmse-sum` (RMSE(R) + RMSE(T), SPEC §9) or `lsq` (sum of squares).
        #[arg(long, default_value = "rmse-sum")]
        merit: String,
        /// stdout: `text` (accuracy summary) or `csv` (per-leaf table).
        #[arg(long, value_enum, default_value = "text")]
        format: TableFormat,
        /// Also write the per-leaf CSV table to this file (atomically).
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// Also write the accuracy summary as CSV to this file (atomically).
        #[arg(long, value_name = "FILE")]
        summary_csv: Option<PathBuf>,
        /// Sample every leaf's posterior instead (σ_R, σ_T = each face's RMSE at the merit
        /// optimum; uniform priors over the model ranges) and judge the posterior medians;
        /// reports the coverage of the credible intervals. Minutes, not seconds.
        #[arg(long)]
        posterior: bool,
        /// Posterior: most steps per leaf and configuration.
        #[arg(long, default_value_t = 6000)]
        steps: u64,
        /// Posterior: stop once the chain is this many τ long (τ stable).
        #[arg(long, default_value_t = 50.0)]
        tau_factor: f64,
        /// Posterior: base seed (leaf i, configuration c uses SEED + 16·i + c).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Posterior: `white` (independent residuals) or `ar1` (each face's σ scaled by
        /// √((1+ρ)/(1−ρ)), ρ the lag-1 autocorrelation of its residuals at the mode).
        #[arg(long, default_value = "white", value_name = "white|ar1")]
        residual_correlation: String,
        /// Posterior: no progress bar.
        #[arg(long)]
        quiet: bool,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum ReportFormat {
    Text,
    Brief,
    Json,
}

#[derive(Clone, Copy, ValueEnum)]
enum DataFormat {
    Csv,
    Parquet,
}

#[derive(Clone, Copy, ValueEnum)]
enum TableFormat {
    Text,
    Csv,
}

#[derive(Clone, Copy, ValueEnum)]
enum CompareFormat {
    Text,
    Json,
    Csv,
}

#[derive(Clone, Copy, ValueEnum)]
enum RuleArg {
    Both,
    Evidence,
    HeldOut,
}

#[derive(Subcommand)]
enum PlotCmd {
    /// Polar maps (radius θr, angle φ, colour BRF) of the total, polarized and unpolarized BRF
    /// at one θi and band: of a dataset's BRF rows, of a model (`--model ID --set NAME=VALUE`),
    /// or both side by side (one colour scale per part). Writes STEM.png and STEM.svg.
    Brf {
        /// Dataset folder or CSV with BRF rows (channels total/pol/unpol, stokes_*, or alpha*).
        dataset: Option<PathBuf>,
        /// Registry model to map (e.g. leaf_brf_ghs, leaf_brf_ct).
        #[arg(long)]
        model: Option<String>,
        /// Model parameter: NAME=VALUE, repeatable or comma separated; the rest take defaults.
        #[arg(long = "set", value_name = "NAME=VALUE", value_delimiter = ',')]
        set: Vec<String>,
        /// Illumination zenith θi (deg).
        #[arg(long)]
        theta_i: f64,
        /// Band λ (nm).
        #[arg(long)]
        band: f64,
        /// Leaf id, when the dataset holds several.
        #[arg(long)]
        leaf: Option<String>,
        /// Logarithmic colour scale (a narrow specular lobe over a dim diffuse field).
        #[arg(long)]
        log: bool,
        /// Output stem: STEM.png and STEM.svg.
        #[arg(long, value_name = "STEM")]
        out: PathBuf,
    },
    /// DHRF spectra (total, polarized, unpolarized ± σ) of a dataset at one θi against the
    /// PROSPECT-D reflectance: given (`--prospect n=1.8,cab=50`) or fitted to the unpolarized
    /// DHRF (default: N, Cab, Car free). DHRF rows are read, or integrated from BRF rows (T6).
    Dhrf {
        /// Dataset folder or CSV (a reduced BRF scan).
        dataset: PathBuf,
        /// Illumination zenith θi (deg); default the smallest in the dataset.
        #[arg(long)]
        theta_i: Option<f64>,
        /// PROSPECT-D values: NAME=VALUE, repeatable or comma separated (held, not fitted).
        #[arg(long, value_name = "NAME=VALUE", value_delimiter = ',')]
        prospect: Vec<String>,
        /// PROSPECT-D parameters to fit (comma separated); default n,cab,car without
        /// --prospect, none with it.
        #[arg(long = "prospect-fit", value_delimiter = ',')]
        prospect_fit: Vec<String>,
        /// Leaf id, when the dataset holds several.
        #[arg(long)]
        leaf: Option<String>,
        /// Output stem: STEM.png and STEM.svg.
        #[arg(long, value_name = "STEM")]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum ShowCmd {
    /// Parameter table (name, symbol, unit, default, range, doc) and outputs of one model.
    Show {
        /// Model id.
        id: String,
    },
}

fn main() {
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        let msg = format!("{e:#}");
        eprintln!("error: {}", msg.replace('\n', " "));
        std::process::exit(2);
    }
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("cannot read `{}`", path.display()))
}

fn registry(cli_composites: &[PathBuf]) -> Result<Registry> {
    let mut r = Registry::builtin()?;
    for p in cli_composites {
        let text = read_text(p)?;
        r.add_composites_toml(&text, &p.display().to_string())?;
    }
    Ok(r)
}

/// Write `bytes` to `path` atomically (temp file in the same folder, then rename).
fn write_atomic(path: &Path, write: impl FnOnce(&mut dyn Write) -> Result<()>) -> Result<()> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_else(|| "out".into());
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let res = (|| -> Result<()> {
        let f = std::fs::File::create(&tmp)
            .with_context(|| format!("cannot create `{}`", tmp.display()))?;
        let mut w = std::io::BufWriter::new(f);
        write(&mut w)?;
        w.flush()?;
        w.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        std::fs::rename(&tmp, path)
            .with_context(|| format!("cannot move output into `{}`", path.display()))?;
        Ok(())
    })();
    if res.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    res
}

/// `NAME=LO:HI`.
fn parse_bound(t: &str) -> Result<(String, f64, f64)> {
    let bad = || anyhow::anyhow!("--bounds `{t}`: expected NAME=LO:HI, e.g. sigma_nm=10:250");
    let (n, r) = t.split_once('=').ok_or_else(bad)?;
    let (lo, hi) = r.split_once(':').ok_or_else(bad)?;
    Ok((
        n.trim().to_string(),
        lo.trim().parse().map_err(|_| bad())?,
        hi.trim().parse().map_err(|_| bad())?,
    ))
}

/// The channels to fit: as given, else s and p when both are present, else total.
fn channel_set(
    ds: &cuticle::data::Dataset,
    channels: &[String],
) -> Result<Vec<cuticle::data::Channel>> {
    use cuticle::data::Channel;
    let mut chans = Vec::new();
    for c in channels {
        chans.push(Channel::parse(c).ok_or_else(|| {
            anyhow::anyhow!(
                "--channels: `{c}` is not a channel (total, s, p, stokes_q, stokes_u, pol, unpol)"
            )
        })?);
    }
    if chans.is_empty() {
        let has = |c: Channel| ds.channel().contains(&c);
        chans = if has(Channel::S) && has(Channel::P) {
            vec![Channel::S, Channel::P]
        } else {
            vec![Channel::Total]
        };
    }
    Ok(chans)
}

fn run(cli: Cli) -> Result<()> {
    let reg = registry(&cli.composites)?;
    match cli.cmd {
        Cmd::Demo {
            out,
            seed,
            quick,
            keep_runs,
        } => {
            let opts = cuticle::demo::DemoOptions {
                out_dir: out,
                seed,
                quick,
                keep_runs,
            };
            let t0 = std::time::Instant::now();
            let s = cuticle::demo::run_demo(&opts)?;
            println!(
                "virtual coffee leaf: sigma_s = {:.3} ± {} nm (truth {}), chi2/dof = {}, {} ({} values, {:.2} s)",
                s.sigma_fit_nm,
                s.sigma_stderr_nm.map(|v| format!("{v:.3}")).unwrap_or_else(|| "n/a".into()),
                s.sigma_true_nm,
                s.reduced_chi2.map(|v| format!("{v:.4}")).unwrap_or_else(|| "n/a".into()),
                s.termination,
                s.n_obs,
                t0.elapsed().as_secs_f64()
            );
            for f in &s.files {
                println!("  wrote {f}");
            }
        }
        Cmd::Acquire {
            plan,
            device,
            out,
            bands,
            dry_run,
            resume,
            fit,
            fix,
            free,
            per_band,
            quiet,
        } => {
            let mut p = cuticle::acquire::load_plan(&plan)?;
            if let Some(b) = bands {
                let wl = parse_wavelengths(&b)?;
                p = p.with_bands(&wl)?;
            }
            let est = cuticle::acquire::plan_estimate(&p);
            println!(
                "plan `{}`: {} frames ({} leaf, {} white, {} dark), {} operator steps, estimated {:.1} h, {:.2} GB on disk",
                plan.display(),
                est.frames,
                est.leaf_frames,
                est.white_frames,
                est.dark_frames,
                est.manual_steps,
                est.duration_s / 3600.0,
                est.disk_bytes as f64 / 1e9
            );
            if dry_run {
                return Ok(());
            }
            let out = out.ok_or_else(|| {
                anyhow::anyhow!("--out RUN is required unless --dry-run is given")
            })?;
            let done = std::fs::read_to_string(out.join("frames.csv"))
                .map(|t| t.lines().count().saturating_sub(1))
                .unwrap_or(0);
            if done > 0 && !resume {
                anyhow::bail!(
                    "`{}` already holds {done} frames of a run; add --resume to continue it (or give a new --out)",
                    out.display()
                );
            }
            let mut devices = cuticle::acquire::Devices::from_spec(&p, &device)?;
            let mut obs = cuticle::acquire::ConsoleObserver::new(!device.starts_with("sim"));
            obs.progress &= !quiet;
            let s = match fit.as_deref() {
                None => cuticle::acquire::run_acquisition(&p, &mut devices, &out, &mut obs)?,
                Some(id) => {
                    let m = reg.get(id)?;
                    let spec = cuticle::fit::FitSpec {
                        free,
                        per_band,
                        fixed: fix
                            .iter()
                            .map(|s| parse_assignment(s))
                            .collect::<Result<_, _>>()?,
                        ..Default::default()
                    };
                    cuticle::fit::roles(m.as_ref(), &spec)?; // bad names fail before anything moves
                    let mut l = cuticle::acquire::LiveFit::new(obs, &p, &out, m, spec, vec![]);
                    let s = cuticle::acquire::run_acquisition(&p, &mut devices, &out, &mut l)?;
                    if s.complete {
                        l.finish(s.total_frames)?;
                    } else {
                        l.write_json()?;
                    }
                    eprintln!(
                        "wrote {}",
                        out.join(cuticle::acquire::FIT_LIVE_JSON).display()
                    );
                    s
                }
            };
            println!(
                "{}: {} of {} frames ({} written now{}), {:.1} frames/s{}",
                s.out.display(),
                s.frames_done,
                s.total_frames,
                s.written,
                s.resumed_from
                    .map(|r| format!(", resumed after {r}"))
                    .unwrap_or_default(),
                s.frames_per_s,
                if s.complete {
                    ""
                } else {
                    " — incomplete; run the same command with --resume to continue"
                }
            );
        }
        Cmd::Reduce {
            raw,
            out,
            no_dhrf,
            skip_saturated,
            format,
            quiet,
        } => {
            let opts = cuticle::reduce::ReduceOptions {
                dhrf: !no_dhrf,
                saturated: if skip_saturated {
                    cuticle::reduce::SaturationPolicy::Skip
                } else {
                    cuticle::reduce::SaturationPolicy::Error
                },
                ..Default::default()
            };
            let fmt: &dyn cuticle::data::TableFormat = match format {
                DataFormat::Csv => &cuticle::data::Csv,
                DataFormat::Parquet => &cuticle::data::Parquet,
            };
            let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
            let bar = cuticle::acquire::ProgressBar::new("reducing", tty && !quiet);
            let tick = |done: usize, total: usize| bar.update(done, total);
            let s = cuticle::reduce::reduce_run_with_progress(&raw, &out, &opts, fmt, Some(&tick))?;
            println!("{s}");
        }
        Cmd::Stats {
            dataset,
            format,
            bands,
        } => {
            let ds = cuticle::data::Dataset::load(&dataset)?;
            let mut t = cuticle::reduce::stats(&ds);
            if let Some(b) = bands {
                t = t.select_bands(&parse_wavelengths(&b)?);
            }
            match format {
                TableFormat::Text => print!("{}", t.to_text()),
                TableFormat::Csv => print!("{}", t.to_csv()),
            }
        }
        Cmd::Fit {
            dataset,
            setup,
            format,
            out,
            plot,
            solver,
        } => {
            let m = reg.get(&setup.model)?;
            let other = match solver.as_str() {
                "lm" => None,
                "nelder-mead" => Some(cuticle::solve::other::OtherSolver::nelder_mead()),
                "lbfgs" => Some(cuticle::solve::other::OtherSolver::lbfgs()),
                "pso" | "particle-swarm" => {
                    Some(cuticle::solve::other::OtherSolver::particle_swarm())
                }
                _ => anyhow::bail!("--solver `{solver}`: choose lm, nelder-mead, lbfgs or pso"),
            };
            let chans = setup.channels()?;
            let spec = setup.spec()?;
            let batch_paths = if !cuticle::batch::is_dataset(&dataset) {
                Some(cuticle::batch::discover(&dataset)?)
            } else {
                None
            };
            let ds = match &batch_paths {
                Some(_) => None,
                None => Some(cuticle::data::Dataset::load(&dataset)?),
            };
            let many_leaves = ds.as_ref().is_some_and(|d| d.leaf_ids().len() > 1);
            if (batch_paths.is_some() || many_leaves) && other.is_some() {
                anyhow::bail!(
                    "--solver {solver}: folders and multi-leaf datasets are fitted with lm; run the argmin solvers on one leaf"
                );
            }
            if batch_paths.is_some() || many_leaves {
                let paths = batch_paths.unwrap_or_else(|| vec![dataset.clone()]);
                let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
                let progress = |done: usize, total: usize| {
                    if tty {
                        eprint!("\rfitted {done}/{total} leaves");
                        if done == total {
                            eprintln!();
                        }
                    }
                };
                let rep = cuticle::batch::fit_datasets(&paths, m, &spec, &chans, &progress)?;
                if let Some(o) = &out {
                    write_atomic(o, |w| Ok(w.write_all(rep.leaves_csv().as_bytes())?))?;
                    let sp = o.with_extension("species.csv");
                    write_atomic(&sp, |w| Ok(w.write_all(rep.species_csv().as_bytes())?))?;
                    eprintln!("wrote {} and {}", o.display(), sp.display());
                }
                match format {
                    ReportFormat::Text | ReportFormat::Brief => print!("{}", rep.text()),
                    ReportFormat::Json => println!("{}", serde_json::to_string_pretty(&rep)?),
                }
                return Ok(());
            }
            if out.is_some() {
                anyhow::bail!(
                    "--out is for folders of leaves; for one dataset use --format json and redirect"
                );
            }
            let ds = ds.ok_or_else(|| anyhow::anyhow!("internal: no dataset"))?;
            ds.check_model_geometry(m.as_ref())?;
            let obs = cuticle::batch::observations_for(&ds, m.as_ref(), &chans)?;
            let names: Vec<&str> = m.outputs().iter().map(|o| o.name).collect();
            let f = match &other {
                None => cuticle::fit::fit_lm(m.clone(), obs.clone(), &spec)?,
                Some(o) => cuticle::fit::fit_other(m.clone(), obs.clone(), &spec, o)?,
            };
            match format {
                ReportFormat::Text => print!("{}", f.full()),
                ReportFormat::Brief => println!("{}", f.brief()),
                ReportFormat::Json => println!("{}", serde_json::to_string_pretty(&f)?),
            }
            if let Some(stem) = plot {
                let title = format!("{} fit of {}", f.model, dataset.display());
                let files = cuticle::report::fit_figure(&stem, &title, &obs, &f.predicted, &names)?;
                for p in files {
                    eprintln!("wrote {}", p.display());
                }
            }
        }
        Cmd::Sample {
            dataset,
            setup,
            prior,
            walkers,
            steps,
            tau_factor,
            moves,
            burn,
            residual_correlation,
            seed,
            chains,
            resume,
            quiet,
            format,
            plot,
            tempering,
            temps,
            tempering_steps,
            modes_param,
            extra_bands,
        } => {
            let m = reg.get(&setup.model)?;
            let chans = setup.channels()?;
            let ds = cuticle::data::Dataset::load(&dataset)?;
            if ds.leaf_ids().len() > 1 {
                anyhow::bail!(
                    "dataset `{}` holds {} leaves ({}…); sample one leaf at a time (split the file by leaf_id)",
                    dataset.display(),
                    ds.leaf_ids().len(),
                    ds.leaf_ids()[0]
                );
            }
            ds.check_model_geometry(m.as_ref())?;
            let obs = cuticle::batch::observations_for(&ds, m.as_ref(), &chans)?;
            let priors = prior
                .iter()
                .map(|t| {
                    let (n, f) = t.split_once('=').ok_or_else(|| {
                        anyhow::anyhow!("--prior `{t}`: expected NAME=FAMILY(ARGS), e.g. sigma_nm=normal(70,10)")
                    })?;
                    let p = cuticle::problem::Prior::parse(f)
                        .map_err(|e| anyhow::anyhow!("--prior `{t}`: {e}"))?;
                    Ok((n.trim().to_string(), p))
                })
                .collect::<Result<Vec<_>>>()?;
            if !(tau_factor.is_finite() && tau_factor >= 0.0) {
                anyhow::bail!("--tau-factor {tau_factor}: give a number ≥ 0 (50 is emcee's advice; 0 runs all --steps)");
            }
            let spec = cuticle::sample::SampleSpec {
                fit: setup.spec()?,
                priors,
                walkers,
                max_steps: steps,
                tau_factor,
                burn,
                seed,
                chain_dir: chains,
                resume,
                progress: !quiet && std::io::IsTerminal::is_terminal(&std::io::stderr()),
                moves: match &moves {
                    Some(m) => Some(
                        cuticle::solve::mcmc::MoveSet::parse(m)
                            .map_err(|e| anyhow::anyhow!("--moves {m}: {e}"))?,
                    ),
                    None => None,
                },
                residual_correlation: cuticle::sample::ResidualCorrelation::parse(
                    &residual_correlation,
                )
                .map_err(|e| anyhow::anyhow!("--residual-correlation: {e}"))?,
            };
            if tempering && spec.residual_correlation != cuticle::sample::ResidualCorrelation::White
            {
                anyhow::bail!(
                    "--residual-correlation {residual_correlation} is not available with \
                     --tempering (the tempered run uses the σ as given); drop one of the two"
                );
            }
            if tempering {
                let spec = cuticle::sample::SampleSpec {
                    max_steps: tempering_steps,
                    ..spec
                };
                let mut ts = cuticle::modes::TemperSettings {
                    param: modes_param,
                    temps,
                    ..Default::default()
                };
                if !extra_bands.is_empty() {
                    ts.extra_bands = extra_bands;
                }
                let r = cuticle::modes::sample_tempered(m, obs, &spec, &ts)?;
                match format {
                    ListFormat::Text => {
                        print!("{}", r.text());
                        for f in &r.files {
                            println!("  wrote {f}");
                        }
                    }
                    ListFormat::Json => println!("{}", serde_json::to_string_pretty(&r)?),
                }
                return Ok(());
            }
            let r = cuticle::sample::sample(m, obs, &spec)?;
            match format {
                ListFormat::Text => {
                    print!("{}", r.table());
                    for f in &r.files {
                        println!("  wrote {f}");
                    }
                }
                ListFormat::Json => println!("{}", serde_json::to_string_pretty(&r)?),
            }
            if let (Some(stem), Some(d)) = (plot, r.draws.as_ref()) {
                let files =
                    cuticle::report::chain_figures(&stem, &r.names, d, r.burn as usize, None)?;
                for p in files {
                    eprintln!("wrote {}", p.display());
                }
            }
        }
        Cmd::Compare {
            dataset,
            models,
            select,
            free,
            fix,
            bounds,
            channels,
            seed,
            folds,
            no_evidence,
            evidence_steps,
            evidence_burn,
            evidence_ratio,
            threshold,
            rule,
            format,
        } => {
            let ds = cuticle::data::Dataset::load(&dataset)?;
            let chans = channel_set(&ds, &channels)?;
            let ds = ds.filter(|r| chans.contains(&r.channel));
            let fixed: Vec<(String, f64)> = fix
                .iter()
                .map(|s| parse_assignment(s))
                .collect::<Result<_, _>>()?;
            let bounds: Vec<(String, f64, f64)> = bounds
                .iter()
                .map(|b| parse_bound(b))
                .collect::<Result<_>>()?;
            let mut cands = Vec::new();
            for id in &models {
                let m = reg.get(id)?;
                ds.check_model_geometry(m.as_ref())?;
                let has = |n: &str| m.params().iter().any(|p| p.name == n);
                let mut c = cuticle::compare::Candidate::of(id);
                let (df, dp) = cuticle::fit::default_free(m.as_ref());
                c.spec.free = df;
                c.spec.per_band = dp;
                for n in free.iter().filter(|n| has(n)) {
                    if !c.spec.free.contains(n) {
                        c.spec.free.push(n.clone());
                    }
                }
                c.spec.fixed = fixed.iter().filter(|(n, _)| has(n)).cloned().collect();
                c.spec
                    .free
                    .retain(|n| !c.spec.fixed.iter().any(|(f, _)| f == n));
                c.spec
                    .per_band
                    .retain(|n| !c.spec.fixed.iter().any(|(f, _)| f == n));
                c.spec.bounds = bounds.iter().filter(|(n, _, _)| has(n)).cloned().collect();
                cands.push(c);
            }
            for n in free
                .iter()
                .chain(fixed.iter().map(|(n, _)| n))
                .chain(bounds.iter().map(|(n, _, _)| n))
            {
                if !models.is_empty()
                    && !cands.iter().any(|c| {
                        reg.get(&c.model)
                            .map(|m| m.params().iter().any(|p| p.name == n.as_str()))
                            .unwrap_or(false)
                    })
                {
                    anyhow::bail!(
                        "parameter `{n}`: no candidate in --models {} has it; `cuticle models show ID` lists each model's parameters",
                        models.join(",")
                    );
                }
            }
            if models.is_empty() && !select {
                anyhow::bail!("--models: give candidate model ids (e.g. --models leaf_mirror,leaf_mirror_lambert) or --select");
            }
            if !(evidence_ratio.is_finite() && evidence_ratio > 1.0) {
                anyhow::bail!("--evidence-ratio {evidence_ratio}: must be > 1, e.g. 1.6");
            }
            if evidence_steps < 10 {
                anyhow::bail!("--evidence-steps {evidence_steps}: at least 10 (default 600)");
            }
            let settings = cuticle::compare::CompareSettings {
                seed,
                folds,
                evidence: (!no_evidence).then(|| cuticle::compare::EvidenceSettings {
                    steps: evidence_steps,
                    burn: evidence_burn,
                    ratio: evidence_ratio,
                    ..Default::default()
                }),
            };
            let cmp = if cands.is_empty() {
                None
            } else {
                Some(cuticle::compare::compare(&reg, &ds, &cands, &settings)?)
            };
            let sel = if select {
                let s = cuticle::compare::SelectSettings {
                    compare: settings.clone(),
                    rule: match (rule, no_evidence) {
                        (_, true) => cuticle::compare::SelectRule::HeldOut,
                        (RuleArg::Both, _) => cuticle::compare::SelectRule::Both,
                        (RuleArg::Evidence, _) => cuticle::compare::SelectRule::Evidence,
                        (RuleArg::HeldOut, _) => cuticle::compare::SelectRule::HeldOut,
                    },
                    log_z_threshold: threshold,
                    ..Default::default()
                };
                let ladder = cuticle::compare::ladder_for(&ds);
                Some(cuticle::compare::select(&reg, &ds, &ladder, &s)?)
            } else {
                None
            };
            match format {
                CompareFormat::Text => {
                    if let Some(c) = &cmp {
                        print!("{}", c.text());
                    }
                    if let Some(s) = &sel {
                        if cmp.is_some() {
                            println!();
                        }
                        print!("{}", s.text());
                    }
                }
                CompareFormat::Csv => {
                    if let Some(c) = &cmp {
                        print!("{}", c.csv());
                    }
                    if let Some(s) = &sel {
                        print!("{}", s.csv());
                    }
                }
                CompareFormat::Json => println!(
                    "{}",
                    serde_json::to_string_pretty(&serde_json::json!({
                        "comparison": cmp,
                        "selection": sel,
                    }))?
                ),
            }
        }
        Cmd::Study {
            what: StudyCmd::Fit { out, leaves, seed },
        } => {
            let methods = cuticle::fit_study::Method::all();
            let (pts, files) = cuticle::fit_study::run(leaves, seed, &methods, &out)
                .map_err(|e| anyhow::anyhow!(e))?;
            println!(
                "{:<32} {:>5} {:>14} {:>12} {:>12} {:>6}",
                "method", "bands", "median s/leaf", "RMSE nm", "max |err|", "not conv"
            );
            for p in &pts {
                println!(
                    "{:<32} {:>5} {:>14.5} {:>12.4} {:>12.4} {:>6}",
                    p.method, p.bands, p.median_seconds, p.rmse_nm, p.max_abs_nm, p.not_converged
                );
            }
            for f in files {
                println!("  wrote {}", f.display());
            }
        }
        Cmd::Study {
            what:
                StudyCmd::Stability {
                    out,
                    quick,
                    lobe_only,
                    seed,
                },
        } => {
            let grid = if lobe_only {
                cuticle::stability::Grid::lobe_only(seed, quick)
            } else if quick {
                cuticle::stability::Grid::quick(seed)
            } else {
                cuticle::stability::Grid::full(seed)
            };
            let r = cuticle::stability::run(&grid, &out).map_err(|e| anyhow::anyhow!(e))?;
            print!("{}", r.text());
            for f in &r.files {
                println!("  wrote {f}");
            }
        }
        Cmd::Study {
            what: StudyCmd::Ghs { out },
        } => {
            std::fs::create_dir_all(&out)
                .with_context(|| format!("cannot create `{}`", out.display()))?;
            let r = cuticle::ghs_study::speed_accuracy_study(&out)?;
            println!("{} points; table {}", r.rows.len(), r.csv.display());
            for c in &r.charts {
                println!("  chart {}", c.display());
            }
        }
        Cmd::Validate {
            what:
                ValidateCmd::Recovery {
                    repeats,
                    noise,
                    seed,
                    format,
                },
        } => {
            let r = cuticle::recovery::run(repeats, noise, seed).map_err(|e| anyhow::anyhow!(e))?;
            match format {
                TableFormat::Text => print!("{}", r.text()),
                TableFormat::Csv => print!("{}", r.csv()),
            }
            if !r.passed {
                std::process::exit(1);
            }
        }
        Cmd::Validate {
            what: ValidateCmd::Mcmc,
        } => {
            let v = cuticle::solve::mcmc::validate_mcmc();
            print!("{}", v.table());
            if !v.passed {
                std::process::exit(1);
            }
        }
        Cmd::Validate {
            what: ValidateCmd::NistStrd { data, format },
        } => {
            use cuticle::solve::lm::nist;
            let sets = match &data {
                Some(d) => nist::load_nist_dir(d)?,
                None => nist::embedded_datasets()?,
            };
            let results =
                nist::run_nist_suite_with(&sets, &cuticle::solve::lm::LmSettings::default());
            match format {
                TableFormat::Text => print!("{}", nist::nist_table(&results)),
                TableFormat::Csv => print!("{}", nist::nist_csv(&results)),
            }
            let summary = nist::nist_summary(&results);
            if !summary.meets_bar {
                eprintln!("error: the NIST StRD bar is not met (see the table)");
                std::process::exit(1);
            }
        }
        Cmd::Validate {
            what:
                ValidateCmd::Angers {
                    data,
                    window,
                    merit,
                    format,
                    out,
                    summary_csv,
                    posterior,
                    steps,
                    tau_factor,
                    seed,
                    residual_correlation,
                    quiet,
                },
        } => {
            use cuticle::prospect_fit::{angers, Merit};
            let merit = match merit.as_str() {
                "rmse-sum" => Merit::RmseSum,
                "lsq" => Merit::LeastSquares,
                other => anyhow::bail!("--merit {other}: choose `rmse-sum` or `lsq`"),
            };
            let configs = match &window {
                None => angers::default_configs(),
                Some(w) => {
                    let (lo, hi) = w
                        .split_once(':')
                        .and_then(|(a, b)| Some((a.trim().parse::<f64>().ok()?, b.trim().parse::<f64>().ok()?)))
                        .filter(|(a, b)| a.is_finite() && b.is_finite() && a < b)
                        .ok_or_else(|| anyhow::anyhow!("--window {w}: give LO:HI in nm with LO < HI, e.g. 400:2500 or 700:720"))?;
                    vec![angers::window_config(lo, hi)]
                }
            };
            if !data.is_dir() {
                anyhow::bail!(
                    "ANGERS data folder `{}` not found; pass it with --data DIR (it holds biochemistry.csv, reflectance.csv, transmittance.csv)",
                    data.display()
                );
            }
            let leaves = angers::load(&data)?;
            if posterior {
                use cuticle::prospect_fit::angers_posterior as ap;
                if merit != Merit::RmseSum {
                    anyhow::bail!("--posterior takes its noise levels from the SPEC §9 merit optimum: drop --merit {}", "lsq");
                }
                if steps < 200 {
                    anyhow::bail!("--steps {steps}: give at least 200 steps per leaf");
                }
                if !(tau_factor.is_finite() && tau_factor >= 0.0) {
                    anyhow::bail!(
                        "--tau-factor {tau_factor}: give a number ≥ 0 (0: always run --steps)"
                    );
                }
                let opts = ap::PosteriorOptions {
                    max_steps: steps,
                    tau_factor,
                    seed,
                    residual_correlation: cuticle::sample::ResidualCorrelation::parse(
                        &residual_correlation,
                    )
                    .map_err(|e| anyhow::anyhow!("--residual-correlation: {e}"))?,
                };
                let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
                let bar = cuticle::acquire::ProgressBar::new("sampling leaves", tty && !quiet);
                let study =
                    ap::run_posterior_study(&leaves, &configs, &opts, &|d, t| bar.update(d, t));
                let stamp = "# generated by `cuticle validate angers --posterior`; do not edit\n";
                if let Some(path) = &out {
                    write_atomic(path, |w| {
                        Ok(w.write_all(
                            format!("{stamp}{}", ap::posterior_leaf_csv(&study)).as_bytes(),
                        )?)
                    })?;
                }
                if let Some(path) = &summary_csv {
                    write_atomic(path, |w| {
                        Ok(w.write_all(
                            format!("{stamp}{}", ap::posterior_summary_csv(&study)).as_bytes(),
                        )?)
                    })?;
                }
                match format {
                    TableFormat::Text => print!("{}", ap::posterior_summary_text(&study)),
                    TableFormat::Csv => print!("{}", ap::posterior_leaf_csv(&study)),
                }
                if !study.all_met() {
                    eprintln!("error: a published ANGERS accuracy bar is missed by the posterior medians (see the summary)");
                    std::process::exit(1);
                }
                return Ok(());
            }
            let study = angers::run_study(&leaves, &configs, merit);
            let stamp = "# generated by `cuticle validate angers`; do not edit\n";
            if let Some(path) = &out {
                write_atomic(path, |w| {
                    Ok(w.write_all(format!("{stamp}{}", angers::leaf_csv(&study)).as_bytes())?)
                })?;
            }
            if let Some(path) = &summary_csv {
                write_atomic(path, |w| {
                    Ok(w.write_all(format!("{stamp}{}", angers::summary_csv(&study)).as_bytes())?)
                })?;
            }
            match format {
                TableFormat::Text => print!("{}", angers::summary_text(&study)),
                TableFormat::Csv => print!("{}", angers::leaf_csv(&study)),
            }
            if !study.all_met() {
                eprintln!("error: a published ANGERS accuracy bar is missed (see the summary)");
                std::process::exit(1);
            }
        }
        Cmd::Models { show: None, format } => match format {
            ListFormat::Text => {
                let w = reg.ids().map(str::len).max().unwrap_or(8);
                for m in reg.models() {
                    println!("{:w$}  {}", m.id(), m.summary());
                }
            }
            ListFormat::Json => {
                let d: Vec<_> = reg
                    .models()
                    .map(|m| cuticle::describe::describe(m.as_ref()))
                    .collect();
                println!("{}", serde_json::to_string_pretty(&d)?);
            }
        },
        Cmd::Models {
            show: Some(ShowCmd::Show { id }),
            format,
        } => {
            let m = reg.get(&id)?;
            match format {
                ListFormat::Text => print!("{}", cuticle::describe::show_text(m.as_ref())),
                ListFormat::Json => println!(
                    "{}",
                    serde_json::to_string_pretty(&cuticle::describe::describe(m.as_ref()))?
                ),
            }
        }
        Cmd::Plot { what } => plot(&reg, what)?,
        Cmd::Eval {
            model,
            set,
            params,
            geometry,
            geom,
            wavelengths,
            format,
            out,
        } => {
            let m = reg.get(&model)?;
            let sets = set
                .iter()
                .map(|s| parse_assignment(s))
                .collect::<Result<Vec<_>, _>>()?;
            let singles = geom
                .iter()
                .map(|s| parse_assignment(s))
                .collect::<Result<Vec<_>, _>>()?;
            let ptable = match &params {
                Some(p) => Some((
                    NumTable::parse(&read_text(p)?, &p.display().to_string())?,
                    p.display().to_string(),
                )),
                None => None,
            };
            let gtable = match &geometry {
                Some(p) => Some((
                    NumTable::parse(&read_text(p)?, &p.display().to_string())?,
                    p.display().to_string(),
                )),
                None => None,
            };
            let wls = wavelengths.as_deref().map(parse_wavelengths).transpose()?;
            let param_sets = resolve_params(
                m.as_ref(),
                &sets,
                ptable.as_ref().map(|(t, s)| (t, s.as_str())),
            )?;
            let (geoms, echo) = build_geometry(
                m.as_ref(),
                gtable.as_ref().map(|(t, s)| (t, s.as_str())),
                &singles,
                wls.as_deref(),
            )?;
            let plan = EvalPlan {
                model: m,
                param_sets,
                row_column: ptable.is_some(),
                geoms,
                echo,
            };
            let fmt = match format {
                OutFormat::Csv => Format::Csv,
                OutFormat::Json => Format::Json,
            };
            match out {
                Some(path) => write_atomic(&path, |w| Ok(plan.run(fmt, w)?))?,
                None => {
                    let stdout = std::io::stdout();
                    let mut w = std::io::BufWriter::with_capacity(1 << 20, stdout.lock());
                    match plan.run(fmt, &mut w) {
                        Ok(()) => {}
                        // A closed pipe (`| head`) is not an error.
                        Err(cuticle::eval::EvalError::Io(e))
                            if e.kind() == std::io::ErrorKind::BrokenPipe => {}
                        Err(e) => return Err(e.into()),
                    }
                }
            }
        }
    }
    Ok(())
}

/// `cuticle plot brf|dhrf`.
fn plot(reg: &Registry, what: PlotCmd) -> Result<()> {
    use cuticle::plot::brf::{plot_brf, plot_dhrf, MapView, ProspectChoice};
    let assignments = |v: &[String]| -> Result<Vec<(String, f64)>> {
        Ok(v.iter()
            .map(|s| parse_assignment(s))
            .collect::<Result<Vec<_>, _>>()?)
    };
    let load = |p: &Path| cuticle::data::Dataset::load(p);
    match what {
        PlotCmd::Brf {
            dataset,
            model,
            set,
            theta_i,
            band,
            leaf,
            log,
            out,
        } => {
            if model.is_none() && !set.is_empty() {
                anyhow::bail!("--set needs --model ID (the model whose parameters they are)");
            }
            if dataset.is_none() && model.is_none() {
                anyhow::bail!("give a DATASET, a --model ID, or both");
            }
            let ds = dataset.as_deref().map(load).transpose()?;
            let sets = assignments(&set)?;
            let files = plot_brf(
                reg,
                ds.as_ref(),
                leaf.as_deref(),
                model.as_deref().map(|m| (m, sets.as_slice())),
                &MapView {
                    theta_i_deg: theta_i,
                    band_nm: band,
                    log,
                },
                &out,
            )?;
            for f in files {
                println!("wrote {}", f.display());
            }
        }
        PlotCmd::Dhrf {
            dataset,
            theta_i,
            prospect,
            prospect_fit,
            leaf,
            out,
        } => {
            let ds = load(&dataset)?;
            let given = assignments(&prospect)?;
            let choice = if prospect_fit.is_empty() && !given.is_empty() {
                ProspectChoice::Given(given)
            } else if prospect_fit.is_empty() {
                ProspectChoice::default()
            } else {
                ProspectChoice::Fit {
                    free: prospect_fit,
                    fixed: given,
                }
            };
            let fig = plot_dhrf(reg, &ds, leaf.as_deref(), theta_i, &choice, &out)?;
            let p: Vec<String> = fig
                .prospect
                .iter()
                .map(|(n, v, se)| match se {
                    Some(s) => format!("{n} = {v:.4} ± {s:.2e}"),
                    None => format!("{n} = {v:.4}"),
                })
                .collect();
            println!(
                "leaf `{}`, θi = {}°: {} bands{}; PROSPECT-D {} ({}); RMSE vs {} = {:.4}",
                fig.spectra.leaf_id,
                fig.spectra.theta_i_deg,
                fig.spectra.total.len().max(fig.spectra.unpol.len()),
                if fig.spectra.integrated_here {
                    " (DHRF integrated from the BRF rows)"
                } else {
                    ""
                },
                if fig.fitted { "fitted" } else { "given" },
                p.join(", "),
                fig.compared,
                fig.rmse
            );
            for f in &fig.files {
                println!("wrote {}", f.display());
            }
        }
    }
    Ok(())
}
