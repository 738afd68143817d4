//! `cargo bench -p learner`: one agent's learner in one process, no IPC and no physics:
//! the time of acting (one batched forward of actor and critic for E inputs, sampling,
//! storing) and of one PPO update, for each paper setting's input shape at this
//! project's defaults and at the paper's learning configuration. Inputs are random; the
//! arithmetic does not depend on them. One libtorch thread, as in an agent process.
//!
//! `cargo bench -p learner --bench learner -- formation` runs only the cases whose name
//! contains it (`--exact` for the case of that name alone); `-- --updates 20` times 20
//! updates per case instead of 3.

use std::path::PathBuf;
use std::time::Instant;

use learner::{Learner, Shape};
use protocol::config::{Config, PAPER_256_LEARN_OVERRIDES, PAPER_LEARN_OVERRIDES};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() {
    tch::set_num_threads(1);
    let _ = learner::alloc::keep_freed_memory(); // as an agent process does
                                                 // `cargo bench` passes `--bench`; a bare word filters cases, `--updates U` sets how
                                                 // many updates are timed (default 3).
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut filter = String::new();
    let mut updates = 3;
    let mut exact = false;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--updates" => {
                updates = it
                    .next()
                    .and_then(|u| u.parse().ok())
                    .expect("--updates takes a number")
            }
            "--exact" => exact = true,
            a if !a.starts_with('-') => filter = a.to_string(),
            _ => {}
        }
    }
    let configs = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../launch/configs");
    println!(
        "{:<28} {:>8} {:>10} {:>10} {:>12} {:>14}",
        "case", "samples", "act us", "update s", "us/sample", "env-steps/s/1"
    );
    // The paper code's learner with its update by the recurrent fused engine.
    let paper_code_fused: Vec<&str> = PAPER_LEARN_OVERRIDES
        .iter()
        .copied()
        .chain(["learn.update_engine=\"fused\""])
        .collect();
    for (env, file) in [
        ("coverage N=3", "coverage-3-priority.toml"),
        ("formation N=8", "formation-8-priority.toml"),
        ("multiwalker N=3", "multiwalker-3-priority.toml"),
    ] {
        for (label, sets) in [
            ("defaults", &[][..]),
            ("defaults fused", &["learn.update_engine=\"fused\""][..]),
            ("defaults GRU", &["learn.recurrent=true"][..]),
            ("paper-256", PAPER_256_LEARN_OVERRIDES),
            ("paper code", PAPER_LEARN_OVERRIDES),
            ("paper code fused", &paper_code_fused[..]),
        ] {
            let name = format!("{env} {label}");
            if !name.contains(&filter) || (exact && name != filter) {
                continue;
            }
            // The paper-setting configs carry the paper's [learn]; reset it to the
            // defaults first so that "defaults" means this project's defaults.
            let mut cfg = Config::load(&configs.join(file), &[]).expect("config");
            cfg.learn = Default::default();
            let mut cfg =
                Config::from_toml(&cfg.to_toml(), file, &sets_owned(sets)).expect("overrides");
            cfg.learn.device = protocol::config::ComputeDevice::Cpu;
            bench_case(&name, &cfg, updates);
        }
    }
}

fn sets_owned(sets: &[&str]) -> Vec<String> {
    sets.iter().map(|s| s.to_string()).collect()
}

fn bench_case(name: &str, cfg: &Config, updates: usize) {
    let shape = Shape {
        n_envs: cfg.n_envs,
        // The agent's input: local observation, 4 relative values and a mask bit per agent.
        input_dim: cfg.dims().obs + 5 * cfg.n_agents,
        control_dim: cfg.dims().control,
        with_priority: true,
    };
    let t = cfg.learn.rollout_steps;
    let mut learner = Learner::new(&cfg.learn, shape, (t * (updates + 1)) as u64, 7, 0).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let e = shape.n_envs;
    let mut inputs = vec![0.0f32; e * shape.input_dim];
    let mut controls = vec![0.0f32; e * shape.control_dim];
    let mut priorities = vec![0.0f32; e];
    let rewards = vec![-1.0f32; e];
    let ends = vec![false; e];
    let (mut act_s, mut acts, mut update_s) = (0.0, 0usize, Vec::new());
    // One rollout to warm up, then `updates` measured ones.
    for _ in 0..=(updates * t) {
        inputs
            .iter_mut()
            .for_each(|x| *x = rng.random_range(-1.0..1.0));
        let started = Instant::now();
        let stats = learner.act(&inputs, &mut controls, &mut priorities);
        let elapsed = started.elapsed().as_secs_f64();
        match stats {
            Some(s) => update_s.push(s.update_s),
            None if learner.updates() > 0 => {
                act_s += elapsed;
                acts += 1;
            }
            None => {}
        }
        learner.observe(&rewards, &ends, &ends);
    }
    let update = update_s[1..].iter().sum::<f64>() / (update_s.len() - 1) as f64;
    let act = act_s / acts as f64;
    let samples = t * e;
    let per_sample = (update + act * t as f64) / samples as f64;
    println!(
        "{:<28} {:>8} {:>10.1} {:>10.4} {:>12.2} {:>14.0}",
        name,
        samples,
        act * 1e6,
        update,
        per_sample * 1e6,
        1.0 / per_sample
    );
}
