//! Counters of what went on air, summed over instances and rounds, and their CSV rows.

use crate::model::RoundReport;

/// Column names of the arbiter's statistics CSV (`arbiter.csv`), in order: the fields
/// of [`StatsRow`].
pub const CSV_HEADER: [&str; 18] = [
    "step_from",
    "step_to",
    "rounds",
    "priority_sent",
    "priority_lost",
    "obs_sent",
    "obs_lost",
    "obs_delivered",
    "receptions",
    "slots_used",
    "fallbacks",
    "bytes",
    "bytes_per_step",
    "full_bytes_per_step",
    "saving_vs_full",
    "priority_loss_rate",
    "obs_loss_rate",
    "obs_superseded",
];

/// One row of `arbiter.csv`: a window of steps `[step_from, step_to)`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct StatsRow {
    pub step_from: u64,
    pub step_to: u64,
    pub rounds: u64,
    pub priority_sent: u64,
    pub priority_lost: u64,
    pub obs_sent: u64,
    pub obs_lost: u64,
    pub obs_delivered: u64,
    pub receptions: u64,
    pub slots_used: u64,
    pub fallbacks: u64,
    pub bytes: f64,
    pub bytes_per_step: f64,
    pub full_bytes_per_step: f64,
    pub saving_vs_full: f64,
    pub priority_loss_rate: f64,
    pub obs_loss_rate: f64,
    pub obs_superseded: u64,
}

/// Sums of [`RoundReport`]s over a window of steps.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RadioStats {
    pub rounds: u64,
    pub priority_sent: u64,
    pub priority_lost: u64,
    pub obs_sent: u64,
    pub obs_lost: u64,
    pub obs_superseded: u64,
    pub receptions: u64,
    pub slots_used: u64,
    pub fallbacks: u64,
    pub bits: u64,
}

impl RadioStats {
    pub fn add(&mut self, r: &RoundReport) {
        self.rounds += 1;
        self.priority_sent += r.priority_sent as u64;
        self.priority_lost += r.priority_lost as u64;
        self.obs_sent += r.obs_sent as u64;
        self.obs_lost += r.obs_lost as u64;
        self.obs_superseded += r.obs_superseded as u64;
        self.receptions += r.receptions as u64;
        self.slots_used += r.selected.count_ones() as u64;
        self.fallbacks += r.fallback as u64;
        self.bits += r.bits;
    }

    pub fn merge(&mut self, o: &RadioStats) {
        self.rounds += o.rounds;
        self.priority_sent += o.priority_sent;
        self.priority_lost += o.priority_lost;
        self.obs_sent += o.obs_sent;
        self.obs_lost += o.obs_lost;
        self.obs_superseded += o.obs_superseded;
        self.receptions += o.receptions;
        self.slots_used += o.slots_used;
        self.fallbacks += o.fallbacks;
        self.bits += o.bits;
    }

    fn ratio(a: u64, b: u64) -> f64 {
        if b == 0 {
            0.0
        } else {
            a as f64 / b as f64
        }
    }

    /// Bytes on air per instance-step (a round of one instance).
    pub fn bytes_per_round(&self) -> f64 {
        Self::ratio(self.bits, self.rounds) / 8.0
    }

    /// 1 − bits used / bits of full communication over the same rounds.
    pub fn saving_vs_full(&self, full_bits_per_round: u64) -> f64 {
        1.0 - Self::ratio(self.bits, self.rounds * full_bits_per_round)
    }

    /// The CSV row of the steps `[from, to)`; `n_envs` rounds make one step.
    pub fn csv_row(&self, from: u64, to: u64, n_envs: usize, full_bits_per_round: u64) -> StatsRow {
        let steps = (to - from).max(1);
        let bytes = self.bits as f64 / 8.0;
        StatsRow {
            step_from: from,
            step_to: to,
            rounds: self.rounds,
            priority_sent: self.priority_sent,
            priority_lost: self.priority_lost,
            obs_sent: self.obs_sent,
            obs_lost: self.obs_lost,
            obs_delivered: self.obs_sent - self.obs_lost - self.obs_superseded,
            receptions: self.receptions,
            slots_used: self.slots_used,
            fallbacks: self.fallbacks,
            bytes,
            bytes_per_step: bytes / steps as f64,
            full_bytes_per_step: (full_bits_per_round as f64 / 8.0) * n_envs as f64,
            saving_vs_full: self.saving_vs_full(full_bits_per_round),
            priority_loss_rate: Self::ratio(self.priority_lost, self.priority_sent),
            obs_loss_rate: Self::ratio(self.obs_lost, self.obs_sent),
            obs_superseded: self.obs_superseded,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_has_one_value_per_column_and_saving_matches_hand_count() {
        let mut s = RadioStats::default();
        // N = 3, one slot: 9 priority bits + one 17-byte frame, against 3 × 17 bytes.
        s.add(&RoundReport {
            selected: 1,
            priority_sent: 3,
            obs_sent: 1,
            receptions: 2,
            bits: 9 + 136,
            ..Default::default()
        });
        let full = 3 * 17 * 8;
        assert!((s.saving_vs_full(full) - (1.0 - 145.0 / 408.0)).abs() < 1e-12);
        let row = s.csv_row(0, 1, 1, full);
        assert_eq!(row.bytes_per_step, 145.0 / 8.0);
        assert_eq!(protocol::tables::field_names(&row).unwrap(), CSV_HEADER);
    }
}
