//! Compile-time bounds. Messages are fixed-layout, so every dimension has a maximum;
//! the config is validated against these before any process starts.

/// Most agents a deployment may have (the receiver masks are `u32` bitmasks).
pub const MAX_AGENTS: usize = 16;
/// Most environment instances one world process steps in parallel.
pub const MAX_ENVS: usize = 64;
/// Longest local observation of any environment (Coverage with 16 landmarks: 36).
pub const MAX_OBS_DIM: usize = 36;
/// Most landmarks in Coverage (its observation, 4 + 2M values, fits `MAX_OBS_DIM`: the
/// world's `Coverage` checks that at compile time).
pub const MAX_LANDMARKS: usize = 16;
/// Widest control action of any environment (Multiwalker: 4, particles: 2).
pub const MAX_CONTROL_DIM: usize = 4;
/// Values in a broadcast payload: absolute x, y, vx, vy.
pub const PAYLOAD_DIM: usize = 4;
/// Longest network delay `d`, in steps, the arbiter's pipeline holds.
pub const MAX_DELAY: usize = 16;
/// Distinct priority levels on the wire (3 bits).
pub const PRIORITY_LEVELS: u8 = 8;

const _: () = assert!(MAX_AGENTS <= u32::BITS as usize, "receiver masks are u32");
const _: () = assert!(MAX_AGENTS <= MAX_LANDMARKS, "Coverage's default M = N fits");
