//! The frames that would go on air, encoded with postcard so that byte accounting counts
//! real encoded bytes, not a formula.
//!
//! | frame | content | encoded size |
//! |---|---|---|
//! | [`ObservationFrame`] | sender id (u8) + x, y, vx, vy (4 × f32) | 17 bytes |
//! | priority aggregate of a round | N levels × 3 bits | counted as 3N bits |
//!
//! postcard writes a `u8` as one byte and an `f32` as four little-endian bytes, so the
//! sizes do not depend on the values (tested below).

use serde::{Deserialize, Serialize};

use crate::limits::PAYLOAD_DIM;

/// Bits one agent's priority takes in a round's aggregate.
pub const PRIORITY_BITS: usize = 3;
/// Encoded size of one [`ObservationFrame`], in bytes.
pub const OBSERVATION_FRAME_BYTES: usize = 17;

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
