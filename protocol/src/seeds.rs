//! Every random stream of every process, derived from (master seed, stream, index) by one
//! function. A seed sequence, not an xor: `seed ^ C ^ i` gives master seeds 0 and 1 the
//! same instance streams in another order; here each of the three parts goes through
//! SplitMix64's finaliser (a bijection on u64 with full avalanche) before the next is
//! mixed in, so nearby masters, streams and indices give unrelated seeds.

/// Which random stream a seed is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stream {
    /// The world's instance `index` (terrain, spawn, resets).
    WorldInstance,
    /// The arbiter's network model (losses, bursts); index 0.
    Arbiter,
    /// Agent `index`'s scripted policy (random actions).
    ScriptedPolicy,
    /// Agent `index`'s network initialisation (libtorch's generator).
    LearnerInit,
    /// Agent `index`'s action sampling and minibatch order.
    LearnerSampling,
}

impl Stream {
    pub const ALL: [Stream; 5] = [
        Stream::WorldInstance,
        Stream::Arbiter,
        Stream::ScriptedPolicy,
        Stream::LearnerInit,
        Stream::LearnerSampling,
    ];

    /// A fixed tag per stream (ASCII of its name), never reordered with the enum.
    fn tag(self) -> u64 {
        match self {
            Stream::WorldInstance => u64::from_be_bytes(*b"world\0\0\0"),
            Stream::Arbiter => u64::from_be_bytes(*b"arbiter\0"),
            Stream::ScriptedPolicy => u64::from_be_bytes(*b"script\0\0"),
            Stream::LearnerInit => u64::from_be_bytes(*b"lrninit\0"),
            Stream::LearnerSampling => u64::from_be_bytes(*b"lrnsamp\0"),
        }
    }
}

/// SplitMix64's output function (Steele, Lea & Flood 2014): the increment, then the
/// finaliser.
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The seed of `stream`'s `index`-th member under master seed `master`.
pub fn derive(master: u64, stream: Stream, index: u64) -> u64 {
    splitmix64(splitmix64(splitmix64(master) ^ stream.tag()) ^ index)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    /// Over master seeds 0..64, every stream and every index a deployment can have (64
    /// instances, 16 agents), no two derived seeds coincide.
    #[test]
    fn no_two_streams_share_a_seed() {
        let mut seen: HashMap<u64, (u64, Stream, u64)> = HashMap::new();
        for master in 0..64u64 {
            for stream in Stream::ALL {
                for index in 0..64u64 {
                    let seed = derive(master, stream, index);
                    if let Some(other) = seen.insert(seed, (master, stream, index)) {
                        panic!(
                            "{:?} and {other:?} share seed {seed:#x}",
                            (master, stream, index)
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn nearby_inputs_give_unrelated_seeds() {
        // Each bit of the output flips for about half of the one-bit input changes.
        let base = derive(1, Stream::WorldInstance, 0);
        let flips: u32 = (0..64)
            .map(|b| (derive(1 ^ (1 << b), Stream::WorldInstance, 0) ^ base).count_ones())
            .sum();
        let mean = flips as f64 / 64.0;
        assert!((24.0..40.0).contains(&mean), "mean bit flips {mean}");
    }
}
