//! `pdc-train-bench [--updates U]`: training throughput of real deployments, environment
//! steps per second including the PPO updates, at the paper's configuration and at this
//! project's defaults; where the time goes (rollout vs update, from agent 0's metrics);
//! and the update's arithmetic rate against this machine's single-thread matmul rate.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use clap::Parser;
use protocol::config::{Config, PAPER_256_LEARN_OVERRIDES, PAPER_LEARN_OVERRIDES};
use tch::{Device, Kind, Tensor};

#[derive(Parser)]
struct Args {
    /// PPO updates per case.
    #[arg(long, default_value_t = 3)]
    updates: u64,
    /// Folder for the deployments' run folders.
    #[arg(long, default_value = "runs/train-bench")]
    out: PathBuf,
    /// Only the cases whose name contains this.
    #[arg(long)]
    only: Option<String>,
    /// The binaries the deployments run (default: this checkout's `target/release`);
    /// another build's folder times that build in the same sitting, for a ratio.
    #[arg(long)]
    bin_dir: Option<PathBuf>,
}

const DEFAULTS: &[&str] = &[];

/// The update's minibatch steps by the fused engine (the recurrent one for the paper
/// code's learner).
const FUSED: &[&str] = &["learn.update_engine=\"fused\""];

/// Every case: its name, its config file, its learning overrides (none: this project's
/// defaults) and extra overrides.
type Case = (
    &'static str,
    &'static str,
    &'static [&'static str],
    &'static [&'static str],
);

fn cases() -> [Case; 17] {
    [
        (
            "multiwalker N=3 paper-256",
            "multiwalker-3-priority.toml",
            PAPER_256_LEARN_OVERRIDES,
            &[],
        ),
        (
            "multiwalker N=3 paper code",
            "multiwalker-3-priority.toml",
            PAPER_LEARN_OVERRIDES,
            &[],
        ),
        (
            "multiwalker N=3 paper code fused",
            "multiwalker-3-priority.toml",
            PAPER_LEARN_OVERRIDES,
            FUSED,
        ),
        (
            "multiwalker N=3 defaults",
            "multiwalker-3-priority.toml",
            DEFAULTS,
            &[],
        ),
        (
            "multiwalker N=3 defaults fused",
            "multiwalker-3-priority.toml",
            DEFAULTS,
            FUSED,
        ),
        (
            "multiwalker N=6 defaults",
            "multiwalker-6-priority.toml",
            DEFAULTS,
            &[],
        ),
        (
            "multiwalker N=6 defaults fused",
            "multiwalker-6-priority.toml",
            DEFAULTS,
            FUSED,
        ),
        (
            "formation N=8 paper-256",
            "formation-8-priority.toml",
            PAPER_256_LEARN_OVERRIDES,
            &[],
        ),
        (
            "formation N=8 paper code",
            "formation-8-priority.toml",
            PAPER_LEARN_OVERRIDES,
            &[],
        ),
        (
            "formation N=8 paper code fused",
            "formation-8-priority.toml",
            PAPER_LEARN_OVERRIDES,
            FUSED,
        ),
        (
            "formation N=8 defaults",
            "formation-8-priority.toml",
            DEFAULTS,
            &[],
        ),
        (
            "formation N=8 defaults fused",
            "formation-8-priority.toml",
            DEFAULTS,
            FUSED,
        ),
        (
            "coverage N=3 paper-256",
            "coverage-3-priority.toml",
            PAPER_256_LEARN_OVERRIDES,
            &[],
        ),
        (
            "coverage N=3 paper code",
            "coverage-3-priority.toml",
            PAPER_LEARN_OVERRIDES,
            &[],
        ),
        (
            "coverage N=3 paper code fused",
            "coverage-3-priority.toml",
            PAPER_LEARN_OVERRIDES,
            FUSED,
        ),
        (
            "coverage N=3 defaults",
            "coverage-3-priority.toml",
            DEFAULTS,
            &[],
        ),
        (
            "coverage N=3 defaults fused",
            "coverage-3-priority.toml",
            DEFAULTS,
            FUSED,
        ),
    ]
}

fn main() {
    tch::set_num_threads(1);
    let args = Args::parse();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf();
    let bin_dir = args
        .bin_dir
        .clone()
        .unwrap_or_else(|| root.join("target/release"));
    println!("binaries: {}", bin_dir.display());
    let gflops = matmul_gflops();
    println!("single-thread f32 matmul (5250x256 @ 256x256): {gflops:.1} GFLOP/s");
    let cases = cases();
    println!(
        "{:<26} {:>12} {:>10} {:>10} {:>12} {:>14}",
        "case", "env-steps/s", "rollout s", "update s", "update GF/s", "% of matmul"
    );
    for (name, file, learn, extra) in cases {
        if args.only.as_deref().is_some_and(|o| !name.contains(o)) {
            continue;
        }
        let config_path = root.join("launch/configs").join(file);
        // The configs in launch/configs carry the paper's settings; "defaults" resets
        // every [learn] key to this project's defaults.
        let mut sets: Vec<String> = vec![
            "n_envs=14".into(),
            "policy.kind=\"learned\"".into(),
            "learn.checkpoint_every=1000000".into(),
        ];
        let mut config = Config::load(&config_path, &[]).expect("valid config");
        if learn.is_empty() {
            config.learn = Default::default();
            sets.extend(default_learn_sets());
        }
        sets.extend(learn.iter().chain(extra.iter()).map(|s| s.to_string()));
        let probe = Config::load(&config_path, &sets).expect("valid overrides");
        let t = probe.learn.rollout_steps as u64;
        sets.push(format!("steps={}", t * args.updates + 1));
        let out = root.join(&args.out).join(name.replace([' ', '='], "_"));
        let _ = std::fs::remove_dir_all(&out);
        let mut cmd = Command::new(root.join("launch/deploy.sh"));
        cmd.arg(&config_path).arg("--out").arg(&out);
        for s in &sets {
            cmd.arg("--set").arg(s);
        }
        let status = cmd
            .env("PDC_BIN_DIR", &bin_dir)
            .stderr(std::process::Stdio::null())
            .status()
            .unwrap();
        assert!(
            status.success(),
            "{name}: deployment failed, see {}",
            out.display()
        );
        let world: toml::Table = std::fs::read_to_string(out.join("world_summary.toml"))
            .unwrap()
            .parse()
            .unwrap();
        let rate = world["env_steps_per_s"].as_float().unwrap();
        let (rollout_s, update_s) = mean_times(&out.join("metrics-agent-0.csv"));
        let flop = update_flop(&probe);
        let update_gflops = flop / update_s / 1e9;
        println!(
            "{name:<26} {rate:>12.0} {rollout_s:>10.3} {update_s:>10.3} {update_gflops:>12.2} {:>13.1}%",
            100.0 * update_gflops / gflops
        );
    }
}

/// Every [learn] key at this project's default, as overrides.
fn default_learn_sets() -> Vec<String> {
    let d = toml::Value::try_from(protocol::config::LearnConfig::default()).unwrap();
    d.as_table()
        .unwrap()
        .iter()
        .map(|(k, v)| format!("learn.{k}={v}"))
        .collect()
}

/// Mean rollout and update seconds per update of one agent (first update dropped: warm-up).
fn mean_times(metrics: &Path) -> (f64, f64) {
    let (header, rows) = protocol::tables::read_csv(metrics)
        .unwrap_or_else(|e| panic!("{}: {e}", metrics.display()));
    let col = |name| {
        let v = protocol::tables::column(&header, &rows, name)
            .unwrap_or_else(|| panic!("{}: no column {name}", metrics.display()));
        let v = if v.len() > 1 { &v[1..] } else { &v[..] };
        v.iter().sum::<f64>() / v.len() as f64
    };
    (col("rollout_s"), col("update_s"))
}

/// Arithmetic of one agent's update: forward and backward (≈ 3 × forward) of actor and
/// critic over every sample of every epoch; a forward costs 2 FLOP per weight and sample
/// (the GRU's two `3H × H` products included, and the linear log-std head's).
fn update_flop(c: &Config) -> f64 {
    let (i, h, l) = (
        agent::policy::Layout::of(c).input_dim() as f64,
        c.learn.hidden as f64,
        c.learn.layers as f64,
    );
    let actions = (c.dims().control + 1) as f64;
    let gru = if c.learn.recurrent { 6.0 * h * h } else { 0.0 };
    let weights = |out: f64| i * h + (l - 1.0) * h * h + gru + h * out;
    let actor_out = match c.learn.log_std_head {
        protocol::config::LogStdHead::Linear => 2.0 * actions,
        protocol::config::LogStdHead::Parameter => actions,
    };
    let samples = (c.learn.rollout_steps * c.n_envs * c.learn.epochs) as f64;
    6.0 * (weights(actor_out) + weights(1.0)) * samples
}

/// Single-thread matmul rate on a batch shaped like a paper-sized minibatch.
fn matmul_gflops() -> f64 {
    let a = Tensor::randn([5250, 256], (Kind::Float, Device::Cpu));
    let b = Tensor::randn([256, 256], (Kind::Float, Device::Cpu));
    let _ = a.matmul(&b);
    let reps = 50;
    let start = Instant::now();
    for _ in 0..reps {
        let _ = a.matmul(&b);
    }
    2.0 * 5250.0 * 256.0 * 256.0 * reps as f64 / start.elapsed().as_secs_f64() / 1e9
}
