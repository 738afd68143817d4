//! The allocator setting of agent processes, in a test binary of its own (it changes the
//! whole process) with no test harness, so that the learner runs on the main thread and
//! its heap, as in an agent: PPO updates at the paper's hidden 256 reuse the pages of the
//! previous update instead of faulting fresh ones in. Measured here (2 epochs on 5 250
//! samples): with glibc's defaults (`PDC_ALLOC_DEFAULTS=1`, then the test fails) 24 553,
//! 20 839, 20 839 page faults in the three updates; with the setting 13 103, 1 738, 0.

use learner::{Learner, Shape};
use protocol::config::LearnConfig;

fn minor_faults() -> i64 {
    // SAFETY: getrusage fills the struct it is given.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) };
    usage.ru_minflt
}

fn main() {
    tch::set_num_threads(1); // as in an agent
    let settings_taken =
        std::env::var_os("PDC_ALLOC_DEFAULTS").is_none() && learner::alloc::keep_freed_memory();
    let cfg = LearnConfig {
        hidden: 256,
        rollout_steps: 375,
        epochs: 2,
        minibatches: 1,
        ..Default::default()
    };
    let shape = Shape {
        n_envs: 14,
        input_dim: 46,
        control_dim: 2,
        with_priority: true,
    };
    let mut l = Learner::new(&cfg, shape, 375 * 4, 3, 0).unwrap();
    let inputs: Vec<f32> = (0..14 * 46).map(|i| (i as f32 * 0.37).sin()).collect();
    let (mut controls, mut priorities) = (vec![0.0; 28], vec![0.0; 14]);
    let (rewards, ends) = (vec![-1.0; 14], vec![false; 14]);
    let mut faults = Vec::new();
    for _ in 0..=3 * 375 {
        let before = minor_faults();
        if l.act(&inputs, &mut controls, &mut priorities).is_some() {
            faults.push(minor_faults() - before);
        }
        l.observe(&rewards, &ends, &ends);
    }
    println!("page faults per update: {faults:?} (allocator settings taken: {settings_taken})");
    assert!(settings_taken, "glibc takes the settings");
    let later = faults[1..].iter().max().unwrap();
    assert!(*later < 5_000, "{later} page faults in one update");
    println!("test updates_reuse_freed_memory_without_page_faults ... ok");
}
