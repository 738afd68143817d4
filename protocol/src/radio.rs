//! The frames that would go on air, encoded with postcard so that byte accounting counts
//! real encoded bytes, not a formula.
//!
//! | frame | content | encoded size |
//! |---|---|---|
//! | [`PriorityFrame`] | sender id (u8) + 3-bit level (u8) | 2 bytes |
//! | [`ObservationFrame`] | sender id (u8) + x, y, vx, vy (4 × f32) | 17 bytes |
//! | priority aggregate of a round | N levels × 3 bits, packed | ⌈3N/8⌉ bytes, counted as 3N bits |
//!
//! postcard writes a `u8` as one byte and an `f32` as four little-endian bytes, so the
//! sizes do not depend on the values (tested below).

use serde::{Deserialize, Serialize};

use crate::limits::{MAX_AGENTS, PAYLOAD_DIM};

/// Bits one agent's priority takes in a round's aggregate.
pub const PRIORITY_BITS: usize = 3;
/// Encoded size of one [`PriorityFrame`], in bytes.
pub const PRIORITY_FRAME_BYTES: usize = 2;
/// Encoded size of one [`ObservationFrame`], in bytes.
pub const OBSERVATION_FRAME_BYTES: usize = 17;
/// Largest packed aggregate: MAX_AGENTS × 3 bits.
pub const MAX_AGGREGATE_BYTES: usize = (MAX_AGENTS * PRIORITY_BITS).div_ceil(8);

/// One agent's priority request for a round.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct PriorityFrame {
    pub sender: u8,
    pub level: u8,
}

/// One slot's broadcast: the sender's absolute state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObservationFrame {
    pub sender: u8,
    pub state: [f32; PAYLOAD_DIM],
}

/// Errors of frame encoding.
#[derive(Debug, thiserror::Error)]
pub enum RadioError {
    #[error("frame does not fit its buffer: {0}")]
    Encode(#[from] postcard::Error),
}

/// Encodes a frame into `buf` and returns the encoded bytes (no allocation).
pub fn encode<'a, T: Serialize>(frame: &T, buf: &'a mut [u8]) -> Result<&'a mut [u8], RadioError> {
    Ok(postcard::to_slice(frame, buf)?)
}

/// Packs 3-bit levels (one per agent, in agent-id order) into bytes, LSB first.
/// Returns the number of bytes used, ⌈3·levels.len()/8⌉.
pub fn pack_levels(levels: &[u8], out: &mut [u8; MAX_AGGREGATE_BYTES]) -> usize {
    debug_assert!(levels.len() <= MAX_AGENTS);
    out.fill(0);
    for (i, &level) in levels.iter().enumerate() {
        let bit = i * PRIORITY_BITS;
        let value = (level & 0b111) as u16;
        let word = value << (bit % 8);
        out[bit / 8] |= word as u8;
        if bit % 8 > 8 - PRIORITY_BITS {
            out[bit / 8 + 1] |= (word >> 8) as u8;
        }
    }
    (levels.len() * PRIORITY_BITS).div_ceil(8)
}

/// Inverse of [`pack_levels`].
pub fn unpack_levels(packed: &[u8], out: &mut [u8]) {
    for (i, level) in out.iter_mut().enumerate() {
        let bit = i * PRIORITY_BITS;
        let lo = packed[bit / 8] as u16;
        let hi = packed.get(bit / 8 + 1).copied().unwrap_or(0) as u16;
        *level = (((hi << 8 | lo) >> (bit % 8)) & 0b111) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn priority_frame_encodes_to_documented_size() {
        let mut buf = [0u8; 16];
        for (sender, level) in [(0u8, 0u8), (15, 7), (3, 4)] {
            let bytes = encode(&PriorityFrame { sender, level }, &mut buf).unwrap();
            assert_eq!(bytes.len(), PRIORITY_FRAME_BYTES);
        }
    }

    #[test]
    fn observation_frame_encodes_to_documented_size_and_round_trips() {
        let mut buf = [0u8; 64];
        for state in [[0.0f32; 4], [1e30, -1e-30, f32::MAX, -0.5]] {
            let frame = ObservationFrame { sender: 15, state };
            let bytes = encode(&frame, &mut buf).unwrap();
            assert_eq!(bytes.len(), OBSERVATION_FRAME_BYTES);
            let back: ObservationFrame = postcard::from_bytes(bytes).unwrap();
            assert_eq!(back, frame);
        }
    }

    #[test]
    fn levels_pack_to_three_bits_each_and_round_trip() {
        let levels: Vec<u8> = (0..MAX_AGENTS as u8).map(|i| (i * 5 + 3) % 8).collect();
        for n in 1..=MAX_AGENTS {
            let mut packed = [0u8; MAX_AGGREGATE_BYTES];
            let used = pack_levels(&levels[..n], &mut packed);
            assert_eq!(used, (3 * n).div_ceil(8));
            let mut back = vec![0u8; n];
            unpack_levels(&packed[..used], &mut back);
            assert_eq!(back, &levels[..n]);
        }
    }
}
