//! Policy input of agent `i` in one instance, `obs_dim + 5N` values:
//!
//! ```text
//! [ local obs (obs_dim) | for j in 0..N: x_j − x_i, y_j − y_i, vx_j − vx_i, vy_j − vy_i | mask (N) ]
//! ```
//!
//! Agent j's four values are its delivered payload relative to agent i's own current
//! payload, or zeros where nothing from j reached i (always zeros for j = i); mask j is 1
//! exactly where they are filled.

use protocol::limits::PAYLOAD_DIM;
use protocol::messages::DeliveryRecord;

/// Length of the policy input for `obs_dim`-value observations and N agents.
pub const fn input_dim(obs_dim: usize, n_agents: usize) -> usize {
    obs_dim + 5 * n_agents
}

/// Writes one instance's policy input into `out` (`obs.len() + 5·N` values).
/// `delivered` holds one record per sender (N); `own` is agent `me`'s own payload.
pub fn assemble(
    me: usize,
    obs: &[f32],
    own: &[f32; PAYLOAD_DIM],
    delivered: &[DeliveryRecord],
    out: &mut [f32],
) -> usize {
    let n = delivered.len();
    let d = obs.len();
    debug_assert_eq!(out.len(), d + 5 * n);
    out[..d].copy_from_slice(obs);
    let (rel, mask) = out[d..].split_at_mut(4 * n);
    let mut received = 0;
    for (j, rec) in delivered.iter().enumerate() {
        let slot = &mut rel[4 * j..4 * j + 4];
        if j != me && rec.reached(me) {
            for k in 0..PAYLOAD_DIM {
                slot[k] = rec.payload[k] - own[k];
            }
            mask[j] = 1.0;
            received += 1;
        } else {
            slot.fill(0.0);
            mask[j] = 0.0;
        }
    }
    received
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_relative_values_and_mask() {
        let obs = [9.0, 8.0];
        let own = [1.0, 2.0, 0.5, 0.0];
        let mut delivered = [DeliveryRecord::default(); 3];
        delivered[0] = DeliveryRecord {
            payload: [2.0, 4.0, 1.0, -1.0],
            receivers: 0b110,
            round: 3,
        };
        // Agent 2's frame did not reach agent 1.
        delivered[2] = DeliveryRecord {
            payload: [5.0; 4],
            receivers: 0b001,
            round: 3,
        };
        let mut out = [f32::NAN; 2 + 15];
        let received = assemble(1, &obs, &own, &delivered, &mut out);
        assert_eq!(received, 1);
        assert_eq!(&out[..2], &obs);
        assert_eq!(&out[2..6], &[1.0, 2.0, 0.5, -1.0]);
        assert_eq!(&out[6..14], &[0.0; 8]);
        assert_eq!(&out[14..], &[1.0, 0.0, 0.0]);
    }
}
