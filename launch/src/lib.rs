//! Support for the launcher scripts: preparing a run folder and cleaning up after one,
//! supervising a deployment, running experiments and reading their results. (Figures
//! are the `plots` crate's, benchmarks the `bench` crate's.)
//!
//! - [`prepare`]: validate a config (with `--set` overrides) and write the run folder.
//! - [`clean`]: remove what a deployment left in shared memory.
//! - [`evaluate`]: an evaluation folder for a trained run, and its `eval.csv` / `trace.csv`.
//! - [`experiment`]: experiment files (configs × seeds), run states, Slurm scripts.
//! - [`results`]: learning curves over seeds (the paper's quantity and episode returns), bandwidth.
//! - [`supervisor`]: start a deployment's processes, watch them, stop them.

pub mod clean;
pub mod evaluate;
pub mod experiment;
pub mod prepare;
pub mod results;
pub mod supervisor;
