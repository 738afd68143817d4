//! Figures from the runs' files: the library half of `pdc-plots` (its subcommands are
//! the binary's modules).
//!
//! - [`animation`]: an evaluated Multiwalker episode as SVG frames (the walkers, each
//!   agent's 3-bit level, the slot winners), rasterised and encoded as one looping GIF.

pub mod animation;
