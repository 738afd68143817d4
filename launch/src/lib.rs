//! Support for the launcher scripts: preparing a run folder and cleaning up after one.
//!
//! - [`prepare`]: validate a config (with `--set` overrides) and write the run folder.
//! - [`clean`]: remove what a deployment left in shared memory.
//! - [`experiment`]: experiment files (configs × seeds), run states, Slurm scripts.

pub mod clean;
pub mod experiment;
pub mod prepare;
