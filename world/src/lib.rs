//! The world: environments behind one trait, stepped as E vectorised instances.
//!
//! - [`env`]: the [`Environment`] trait every environment implements.
//! - [`particle`]: the double-integrator particle world shared by the particle tasks.
//! - [`coverage`]: Coverage Control.
//! - [`formation`]: Formation Control.
//! - [`multiwalker`]: Multiwalker on rapier2d (PettingZoo multiwalker_v9, the paper's variant).
//! - [`multiwalker_box2d`]: the same Multiwalker on PettingZoo's own Box2D, a Python
//!   process per instance (`physics = "box2d"`), to tell the two physics apart.
//! - [`fidelity`]: how closely the rapier2d port behaves like Box2D: scripted policies
//!   and open-loop sequences on both, compared by statistics.
//! - [`make`]: one instance of the configured environment, of whichever kind.
//! - [`vec_env`]: E instances with auto-reset, episode bookkeeping and the shared reward.
//! - [`process`]: the world process: its work per step, and its step loop over the ports.
//!
//! The `world` binary (src/main.rs) runs a [`process::World`].

pub mod controllers;
pub mod coverage;
pub mod env;
pub mod fidelity;
pub mod formation;
pub mod make;
pub mod multiwalker;
pub mod multiwalker_box2d;
pub mod particle;
pub mod process;
pub mod vec_env;

pub use env::Environment;
pub use make::make_env;
pub use vec_env::{EpisodeRecord, VecEnv};
