//! The stale-frame filter: a frame sent in an instance's previous episode must not reach
//! the agent in the next one. The arbiter clears its pipeline when the world reports an
//! episode end, but with delay d a frame sent in the last d rounds of an episode can be
//! in the delivery the agent reads with the new episode's first observation; the agent
//! drops every frame whose round is before its instance's episode start.

use protocol::messages::DeliveryRecord;

/// Instances whose episode ended with the observation of step `t` start a new one at `t`.
pub fn note_episode_ends(starts: &mut [u64], t: u64, terminated: &[bool], truncated: &[bool]) {
    for (env, start) in starts.iter_mut().enumerate() {
        if terminated[env] || truncated[env] {
            *start = t;
        }
    }
}

/// Empties (`receivers = 0`) every record of `delivered` (`[E × N]`, instance-major)
/// sent before its instance's episode start.
pub fn drop_stale_frames(starts: &[u64], delivered: &mut [DeliveryRecord], n_agents: usize) {
    for (env, records) in delivered.chunks_mut(n_agents).enumerate() {
        for rec in records {
            if (rec.round as u64) < starts[env] {
                rec.receivers = 0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(round: u32) -> DeliveryRecord {
        DeliveryRecord {
            payload: [round as f32, 0.0, 0.0, 0.0],
            receivers: 0b110,
            round,
        }
    }

    #[test]
    fn frames_from_before_an_episode_start_are_dropped_in_that_instance_only() {
        // Two instances of three agents; instance 0's episode ends at step 10.
        let mut starts = vec![0u64; 2];
        note_episode_ends(&mut starts, 10, &[true, false], &[false, false]);
        assert_eq!(starts, [10, 0]);
        // Delay 2: the delivery read at step 11 holds rounds 9 and 10.
        let mut delivered = vec![
            record(9),
            record(10),
            DeliveryRecord::default(),
            record(9),
            record(10),
            DeliveryRecord::default(),
        ];
        drop_stale_frames(&starts, &mut delivered, 3);
        let reached: Vec<u32> = delivered.iter().map(|r| r.receivers).collect();
        assert_eq!(reached, [0, 0b110, 0, 0b110, 0b110, 0]);
    }

    #[test]
    fn a_time_limit_starts_an_episode_too_and_later_ends_move_the_start() {
        let mut starts = vec![0u64; 1];
        note_episode_ends(&mut starts, 25, &[false], &[true]);
        note_episode_ends(&mut starts, 26, &[false], &[false]);
        assert_eq!(starts, [25], "no end at 26: the start stays");
        note_episode_ends(&mut starts, 50, &[true], &[false]);
        let mut delivered = vec![record(49), record(50)];
        drop_stale_frames(&starts, &mut delivered, 2);
        assert_eq!(delivered[0].receivers, 0);
        assert_eq!(delivered[1].receivers, 0b110);
    }
}
