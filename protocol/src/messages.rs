//! The samples of one time step (the README's "One time step"). Each is a header plus
//! a slice sized for the deployment's N agents and E instances, heap-free and
//! `#[repr(C)]`, so it lives in shared memory as is.
//!
//! ```text
//! world   --Obs(t):      ObsHeader       + [ObsRecord; E·N]       (env-major)
//! arbiter --Delivery(t): StepHeader      + [DeliveryRecord; E·N]  (env-major, by sender)
//! agent i --Action(t):   ActionHeader    + [ActionRecord; E]
//! ```
//!
//! Each type's iceoryx2 name is `pdc::TYPE` (not the Rust path), so a client in another
//! language declares the same layout under the same name (`launch/observe.py`).
//!
//! ## One step t < steps
//!
//! ```text
//! world     publish Obs(t) ──────────────────────────────► agents, arbiter  (wakes agents)
//! arbiter   publish Delivery(t) = round t-d ─────────────► agents           (wakes agents)
//! agent i   wait Obs(t) + Delivery(t), act,
//!           publish Action(t) ───────────────────────────► world, arbiter   (wakes both)
//! world     wait N × Action(t), step the physics          → Obs(t+1)
//! arbiter   wait N × Action(t), read Obs(t)'s episode ends, run round t → Delivery(t+1)
//! ```
//!
//! Nothing else orders the processes: each waits only for the samples it reads, so the
//! world's physics and the arbiter's Delivery(t+1) run side by side.
//!
//! ## The end of a run (t = steps): the handshake, written once
//!
//! ```text
//! world     publish Obs(steps) (it carries r(steps-1) and the last episode ends)
//! arbiter   publishes no Delivery(steps)
//! agent i   wait Obs(steps) only, hand r(steps-1) to its policy, then publish its
//!           acknowledgement: ActionHeader { step: steps, last: 1 }, no action read;
//!           write its outputs and exit
//! world     wait N acknowledgements, write its outputs, exit
//! arbiter   wait N acknowledgements, write its outputs, exit
//! ```
//!
//! - The acknowledgement is what lets world and arbiter finish their files knowing every
//!   agent saw the end; it is the only sample with `last` = 1, and `last` = 1 on any other
//!   step is a protocol violation (`ports::check_action_sample`).
//! - Samples of different publishers are not ordered: the arbiter may read an agent's
//!   acknowledgement while it still waits for another agent's Action(steps-1), so it
//!   accepts acknowledgements early and counts them apart (`ArbiterPorts::receive_action`).
//! - An agent that sent its acknowledgement may be gone before world or arbiter read it:
//!   in the last wait a peer that left cleanly is not an error (`Waiter::wait_until` with
//!   `allow_exited`); one that died still is.

use iceoryx2::prelude::ZeroCopySend;

use crate::limits::{MAX_CONTROL_DIM, MAX_OBS_DIM, PAYLOAD_DIM};

/// Header of the arbiter's delivery sample, and the first part of the world's
/// [`ObsHeader`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("pdc::StepHeader")]
pub struct StepHeader {
    /// The time step `t` this sample belongs to.
    pub step: u64,
    /// E, the number of environment instances in the slice.
    pub n_envs: u32,
    /// N, the number of agents in the slice.
    pub n_agents: u32,
}

/// An environment's dimensions: the length of one agent's observation and of its
/// control action. Stated once, here, for every process ([`crate::Config::dims`]): the
/// world's environments are built to them, an agent builds its networks for them, every
/// observation sample carries them and an agent refuses samples of others.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    pub obs: usize,
    pub control: usize,
}

impl Dims {
    /// Coverage with `m` landmarks: own velocity and position (4), then each landmark
    /// relative to the agent (2 each); a 2-D force.
    pub const fn coverage(m: usize) -> Self {
        Self {
            obs: 4 + 2 * m,
            control: 2,
        }
    }

    /// Formation: own velocity and position (4), the landmark relative to the agent (2);
    /// a 2-D force.
    pub const FORMATION: Self = Self { obs: 6, control: 2 };

    /// Multiwalker: hull angle and velocities (4), two legs' joints and ground contact
    /// (10), the package relative to the hull (3); torques of four joints.
    pub const MULTIWALKER: Self = Self {
        obs: 17,
        control: 4,
    };
}

/// Header of the world's observation sample: the step and shape, and the environment's
/// dimensions.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("pdc::ObsHeader")]
pub struct ObsHeader {
    pub step: StepHeader,
    /// How many of each record's `obs` values are used.
    pub obs_dim: u32,
    /// How many of each action's `control` values the world reads.
    pub control_dim: u32,
}

impl ObsHeader {
    pub fn dims(&self) -> Dims {
        Dims {
            obs: self.obs_dim as usize,
            control: self.control_dim as usize,
        }
    }
}

/// One agent's view of one instance at step `t`, written by the world.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("pdc::ObsRecord")]
pub struct ObsRecord {
    /// Local observation; the first `obs_dim` values are used, the rest are zero.
    pub obs: [f32; MAX_OBS_DIM],
    /// This agent's own broadcast payload: absolute x, y, vx, vy.
    pub payload: [f32; PAYLOAD_DIM],
    /// Shared control reward of the step that led here, r(t-1) (0 at t = 0).
    pub reward: f32,
    /// 1 when the step that led here ended the episode by a terminal event; `obs` is then
    /// already the first observation of the next episode (auto-reset).
    pub terminated: u8,
    /// 1 when the step that led here ended the episode by its time limit.
    pub truncated: u8,
    _pad: [u8; 2],
}

impl Default for ObsRecord {
    fn default() -> Self {
        Self {
            obs: [0.0; MAX_OBS_DIM],
            payload: [0.0; PAYLOAD_DIM],
            reward: 0.0,
            terminated: 0,
            truncated: 0,
            _pad: [0; 2],
        }
    }
}

impl ObsRecord {
    /// Whether the episode of this instance ended with the step that led here.
    pub fn episode_ended(&self) -> bool {
        self.terminated != 0 || self.truncated != 0
    }
}

/// Header of an agent's action sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("pdc::ActionHeader")]
pub struct ActionHeader {
    /// The time step `t` the action answers.
    pub step: u64,
    /// The sending agent's id, `0..N`.
    pub agent: u32,
    /// 1 on the agent's last sample of a run (an acknowledgement of the final
    /// observation, carrying no action).
    pub last: u32,
}

/// One agent's output for one instance at step `t`: read by world and arbiter alike.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("pdc::ActionRecord")]
pub struct ActionRecord {
    /// Control action, each value in [-1, 1]; the first `control_dim` values are used.
    pub control: [f32; MAX_CONTROL_DIM],
    /// The payload to broadcast if this agent gets a slot (its own x, y, vx, vy).
    pub payload: [f32; PAYLOAD_DIM],
    /// 3-bit priority level `0..=7` (ignored by the round-robin baseline).
    pub priority: u8,
    _pad: [u8; 3],
}

impl ActionRecord {
    pub fn new(control: [f32; MAX_CONTROL_DIM], payload: [f32; PAYLOAD_DIM], priority: u8) -> Self {
        Self {
            control,
            payload,
            priority,
            _pad: [0; 3],
        }
    }
}

/// What one sender's observation frame carried to the others in one instance, as
/// delivered at step `t` (transmitted at round `t - d`).
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize, serde::Deserialize,
)]
#[repr(C)]
#[type_name("pdc::DeliveryRecord")]
pub struct DeliveryRecord {
    /// The sender's absolute x, y, vx, vy at transmission.
    pub payload: [f32; PAYLOAD_DIM],
    /// Bit `j` set: agent `j` received this frame. 0: nothing from this sender.
    pub receivers: u32,
    /// The round (time step) in which the frame was transmitted.
    pub round: u32,
}

impl DeliveryRecord {
    /// Whether agent `receiver` got this frame.
    pub fn reached(&self, receiver: usize) -> bool {
        self.receivers & (1u32 << receiver) != 0
    }
}

const _: () = assert!(core::mem::size_of::<StepHeader>() == 16);
const _: () = assert!(core::mem::size_of::<ObsHeader>() == 24);
const _: () = assert!(core::mem::size_of::<ObsRecord>() == 4 * (MAX_OBS_DIM + PAYLOAD_DIM + 1) + 4);
const _: () =
    assert!(core::mem::size_of::<ActionRecord>() == 4 * (MAX_CONTROL_DIM + PAYLOAD_DIM) + 4);
const _: () = assert!(core::mem::size_of::<DeliveryRecord>() == 4 * PAYLOAD_DIM + 8);

/// A part of a sample that crosses hosts as its `#[repr(C)]` bytes (the gateway's wire
/// format): every field a number or an array of numbers, padding explicit (the size
/// asserts above), so every byte pattern is a value of the type.
///
/// # Safety
/// Implement only for `#[repr(C)]` types of numeric fields without implicit padding.
pub unsafe trait Plain: Copy + 'static {
    /// The bytes of `items`, in memory order.
    fn bytes_of(items: &[Self]) -> &[u8] {
        // SAFETY: `Self` has no implicit padding, so every byte is initialised.
        unsafe {
            std::slice::from_raw_parts(items.as_ptr().cast::<u8>(), std::mem::size_of_val(items))
        }
    }

    /// The value `bytes` hold (None: not exactly one value's bytes).
    fn read(bytes: &[u8]) -> Option<Self> {
        (bytes.len() == std::mem::size_of::<Self>())
            // SAFETY: the length matches and every byte pattern is a value (trait contract).
            .then(|| unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<Self>()) })
    }

    /// Overwrites `items` with `bytes` (false, and nothing written: another length).
    fn copy_from(items: &mut [Self], bytes: &[u8]) -> bool {
        if bytes.len() != std::mem::size_of_val(items) {
            return false;
        }
        // SAFETY: same length; every byte pattern is a value (trait contract).
        unsafe {
            std::ptr::copy_nonoverlapping(
                bytes.as_ptr(),
                items.as_mut_ptr().cast::<u8>(),
                bytes.len(),
            )
        };
        true
    }
}

// SAFETY: each is `#[repr(C)]` of u64/u32/u8/f32 fields and arrays, its padding an
// explicit field (sizes asserted above).
unsafe impl Plain for StepHeader {}
unsafe impl Plain for ObsHeader {}
unsafe impl Plain for ObsRecord {}
unsafe impl Plain for ActionHeader {}
unsafe impl Plain for ActionRecord {}
unsafe impl Plain for DeliveryRecord {}

#[cfg(test)]
mod plain_tests {
    use super::*;

    #[test]
    fn a_sample_part_round_trips_through_its_bytes() {
        let mut u = [0.0; MAX_CONTROL_DIM];
        u[0] = -0.5;
        let records = [
            ActionRecord::new(u, [1.0, 2.0, 3.0, 4.0], 7),
            ActionRecord::default(),
        ];
        let bytes = ActionRecord::bytes_of(&records).to_vec();
        assert_eq!(bytes.len(), 2 * std::mem::size_of::<ActionRecord>());
        let mut back = [ActionRecord::default(); 2];
        assert!(ActionRecord::copy_from(&mut back, &bytes));
        assert_eq!(back, records);
        assert!(
            !ActionRecord::copy_from(&mut back[..1], &bytes),
            "a length mismatch writes nothing"
        );
        let h = ActionHeader {
            step: 9,
            agent: 2,
            last: 0,
        };
        assert_eq!(ActionHeader::read(ActionHeader::bytes_of(&[h])), Some(h));
        assert_eq!(ActionHeader::read(&[0u8; 3]), None);
    }
}
