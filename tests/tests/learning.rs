//! Learning through real processes: every agent learns in its own process, writes a
//! metrics row per update, checkpoints, and a killed run resumes to exactly the
//! uninterrupted run's results.

use std::process::Stdio;
use std::time::{Duration, Instant};

use tests::*;

/// A tiny learner: small networks, short rollouts, checkpoints every 2 updates.
const TINY: &[&str] = &[
    "policy.kind=\"learned\"",
    "n_envs=4",
    "learn.hidden=16",
    "learn.rollout_steps=50",
    "learn.epochs=2",
    "learn.minibatches=2",
    "learn.checkpoint_every=2",
];

fn tiny(extra: &[&'static str]) -> Vec<&'static str> {
    TINY.iter().chain(extra).copied().collect()
}

#[test]
fn tiny_learning_deployment_writes_a_metrics_row_per_agent_per_update() {
    let out = run_dir("learn-tiny");
    let o = deploy(
        &smoke_config(),
        &out,
        &tiny(&["steps=200"]),
        Duration::from_secs(120),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for agent in 0..3 {
        let (header, rows) = read_csv(&out.join(format!("metrics-agent-{agent}.csv")));
        // Updates at steps 50, 100 and 150 (step 200 is the end).
        assert_eq!(
            column(&header, &rows, "update"),
            vec![1.0, 2.0, 3.0],
            "agent {agent}"
        );
        assert_eq!(
            column(&header, &rows, "env_steps"),
            vec![200.0, 400.0, 600.0]
        );
        for name in [
            "policy_loss",
            "value_loss",
            "entropy",
            "approx_kl",
            "mean_priority",
        ] {
            assert!(
                column(&header, &rows, name).iter().all(|v| v.is_finite()),
                "{name}"
            );
        }
        let levels: f64 = (0..8)
            .map(|l| column(&header, &rows, &format!("level{l}"))[0])
            .sum();
        assert_eq!(levels, 50.0 * 4.0, "one 3-bit level per instance and step");
    }
    // Checkpoints of every process at steps 100 and 200 (the end).
    for role in ["world", "arbiter", "agent-0", "agent-1", "agent-2"] {
        assert_eq!(
            protocol::runtime::checkpoint_steps(&out, role),
            vec![100, 200],
            "{role}"
        );
    }
}

#[test]
fn round_robin_baseline_learns_without_a_priority_dimension() {
    let out = run_dir("learn-rr");
    let o = deploy(
        &smoke_config(),
        &out,
        // `cuda` runs on GPU 0 where libtorch sees one and on the CPU otherwise.
        &tiny(&[
            "steps=120",
            "method=\"round_robin\"",
            "learn.device=\"cuda\"",
        ]),
        Duration::from_secs(120),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let log = std::fs::read_to_string(out.join("logs/agent-0.log")).unwrap();
    assert!(
        log.contains("networks on Cuda(0)") || log.contains("runs on the CPU: libtorch's CUDA"),
        "the agent's log says where its networks run: {log}"
    );
    let (header, rows) = read_csv(&out.join("metrics-agent-0.csv"));
    assert_eq!(rows.len(), 2);
    assert!(column(&header, &rows, "mean_priority")
        .iter()
        .all(|v| v.is_nan()));
    // No penalty: the learned return is the control return.
    let (a, b) = (
        column(&header, &rows, "mean_return"),
        column(&header, &rows, "mean_return_control"),
    );
    assert_eq!(a, b);
}

#[test]
fn killed_and_resumed_run_ends_exactly_like_the_uninterrupted_one() {
    resumed_equals_whole("resume", &tiny(&["steps=1500", "seed=7"]));
}

/// The same with the paper's GRU layer: each agent's memory (its actor's and critic's
/// state per instance) is in its checkpoint, so the resumed run acts as the whole one.
#[test]
fn a_recurrent_run_killed_and_resumed_ends_exactly_like_the_uninterrupted_one() {
    resumed_equals_whole(
        "resume-gru",
        &tiny(&[
            "steps=1500",
            "seed=7",
            "learn.recurrent=true",
            "learn.seq_len=10",
        ]),
    );
}

/// The same with the paper code's learner pieces computed by the recurrent fused engine
/// (LayerNorms, GRU, linear log-std head, per-dimension ratios, value normalisation,
/// Huber loss): it acts and updates in real agent processes, and a resumed run acts as
/// the whole one.
#[test]
fn a_fused_recurrent_run_killed_and_resumed_ends_exactly_like_the_uninterrupted_one() {
    resumed_equals_whole(
        "resume-gru-fused",
        &tiny(&[
            "steps=1500",
            "seed=7",
            "learn.recurrent=true",
            "learn.seq_len=10",
            "learn.input_layer_norm=true",
            "learn.hidden_layer_norm=true",
            "learn.log_std_head=\"linear\"",
            "learn.priority_ratio=\"per_dimension\"",
            "learn.value_norm=true",
            "learn.huber_value_loss=true",
            "learn.update_engine=\"fused\"",
        ]),
    );
}

/// The same on PettingZoo's own Box2D Multiwalker (`physics = "box2d"`): each
/// instance's Python server is killed with its world, and the resumed world replays
/// each unfinished episode from its checkpointed seed and actions.
#[test]
fn a_box2d_multiwalker_run_killed_and_resumed_ends_exactly_like_the_uninterrupted_one() {
    resumed_equals_whole(
        "resume-box2d",
        &tiny(&[
            "env=\"multiwalker\"",
            "physics=\"box2d\"",
            "steps=1500",
            "seed=7",
        ]),
    );
}

/// Runs `sets` whole, and again killed (agent-1) after a common checkpoint and resumed;
/// both must end with the same outputs, bit for bit.
fn resumed_equals_whole(name: &str, sets: &[&str]) {
    let whole = run_dir(&format!("{name}-whole"));
    let o = deploy(&smoke_config(), &whole, sets, Duration::from_secs(300));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    // The same run, killed (agent-1, SIGKILL) once every process has checkpointed a
    // common step from 200 on (not 200 itself: on a loaded machine the poll can miss it
    // before later checkpoints prune it).
    let cut = run_dir(&format!("{name}-cut"));
    let mut child = deploy_command(&smoke_config(), &cut, sets)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let roles = ["world", "arbiter", "agent-0", "agent-1", "agent-2"];
    let common_from_200 = || {
        let steps: Vec<Vec<u64>> = roles
            .iter()
            .map(|r| protocol::runtime::checkpoint_steps(&cut, r))
            .collect();
        steps[0]
            .iter()
            .any(|s| *s >= 200 && steps.iter().all(|v| v.contains(s)))
    };
    while !common_from_200() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no common checkpoint from step 200 on"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "run ended before it could be cut"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let victim = pids(&cut)
        .into_iter()
        .find(|(n, _)| n == "agent-1")
        .unwrap()
        .1;
    std::process::Command::new("kill")
        .args(["-KILL", &victim.to_string()])
        .status()
        .unwrap();
    let o = child.wait_with_output().unwrap();
    assert_eq!(
        o.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        !cut.join("episodes.csv").exists(),
        "the cut run did not finish"
    );

    let resumed = std::process::Command::new(root().join("launch/deploy.sh"))
        .arg("--resume")
        .arg(&cut)
        .env("PDC_BIN_DIR", bin_dir())
        .output_within(COMMAND_LIMIT);
    let stderr = String::from_utf8_lossy(&resumed.stderr);
    assert!(resumed.status.success(), "{stderr}");
    assert!(stderr.contains("resuming"), "{stderr}");

    // Same episodes, same radio, same learning: bit for bit.
    assert_same_outputs(&whole, &cut, 3);
    for agent in 0..3 {
        let (_, rows) = read_csv(&cut.join(format!("metrics-agent-{agent}.csv")));
        assert_eq!(rows.len(), 1500 / 50 - 1);
        let summary = format!("agent-{agent}_summary.toml");
        assert_eq!(
            read_toml(&whole.join(&summary)),
            read_toml(&cut.join(&summary))
        );
    }
    assert!(leftovers(&cut).is_empty());
}

#[test]
fn resume_without_checkpoints_is_a_clear_error() {
    let out = run_dir("resume-none");
    let o = deploy(
        &smoke_config(),
        &out,
        &["steps=50"],
        Duration::from_secs(60),
    );
    assert!(o.status.success());
    let resumed = std::process::Command::new(root().join("launch/deploy.sh"))
        .arg("--resume")
        .arg(&out)
        .env("PDC_BIN_DIR", bin_dir())
        .output_within(COMMAND_LIMIT);
    assert_eq!(resumed.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&resumed.stderr)
        .contains("no step at which all 5 processes have a checkpoint"));
}
