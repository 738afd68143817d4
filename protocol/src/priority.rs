//! 3-bit priority quantisation: the continuous `a_p ∈ (0, 1)` an actor outputs becomes
//! one of [`PRIORITY_LEVELS`] levels on the wire.

use crate::limits::PRIORITY_LEVELS;

/// Maps `a_p ∈ (0, 1)` to `0..=7` by uniform bins of width 1/8: `floor(8·a_p)`.
/// Values outside (0, 1) (or NaN) are clamped, so the result is always a valid level.
pub fn quantise3(a_p: f32) -> u8 {
    let level = (a_p * PRIORITY_LEVELS as f32).floor();
    if level.is_nan() || level < 0.0 {
        0
    } else {
        (level as u8).min(PRIORITY_LEVELS - 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_are_uniform_and_cover_all_levels() {
        for level in 0..PRIORITY_LEVELS {
            let lo = level as f32 / 8.0;
            assert_eq!(quantise3(lo + 1e-4), level);
            assert_eq!(quantise3(lo + 0.125 - 1e-4), level);
            assert_eq!(quantise3(lo + 0.0625), level);
        }
    }

    #[test]
    fn out_of_range_is_clamped() {
        assert_eq!(quantise3(-3.0), 0);
        assert_eq!(quantise3(1.0), 7);
        assert_eq!(quantise3(42.0), 7);
        assert_eq!(quantise3(f32::NAN), 0);
    }
}
