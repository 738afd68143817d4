//! Evaluation through real processes: a trained run's agents load one checkpoint and act
//! with the mean action; the same checkpoint and seed give the same files.

use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

use tests::*;

const TINY_MULTIWALKER: &[&str] = &[
    "env=\"multiwalker\"",
    "policy.kind=\"learned\"",
    "n_envs=2",
    "steps=200",
    "learn.hidden=16",
    "learn.rollout_steps=50",
    "learn.epochs=2",
    "learn.minibatches=2",
    "learn.checkpoint_every=2",
];

fn evaluate(run: &Path, args: &[&str]) -> Output {
    Command::new(root().join("launch/evaluate.sh"))
        .arg(run)
        .args(args)
        .env("PDC_BIN_DIR", bin_dir())
        .output_within(COMMAND_LIMIT)
}

/// A tiny Multiwalker learning run, trained to its end in the test folder `name`.
fn trained(name: &str) -> std::path::PathBuf {
    trained_with(name, &[])
}

/// The same with `extra` overrides.
fn trained_with(name: &str, extra: &[&str]) -> std::path::PathBuf {
    let run = run_dir(name);
    let sets: Vec<&str> = TINY_MULTIWALKER.iter().chain(extra).copied().collect();
    let o = deploy(&smoke_config(), &run, &sets, Duration::from_secs(180));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    run
}

/// `run` evaluated twice (3 episodes, seed 9) into its `eval-a` and `eval-b`.
fn evaluated_twice(run: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let (a, b) = (run.join("eval-a"), run.join("eval-b"));
    for out in [&a, &b] {
        let args = [
            "--episodes",
            "3",
            "--seed",
            "9",
            "--out",
            out.to_str().unwrap(),
        ];
        let o = evaluate(run, &args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    (a, b)
}

#[test]
fn evaluation_is_deterministic_and_reports_episodes_and_a_trace() {
    let run = trained("eval-trained");

    let (a, b) = evaluated_twice(&run);
    for file in ["eval.csv", "trace.csv", "episodes.csv", "arbiter.csv"] {
        assert_eq!(read_csv(&a.join(file)), read_csv(&b.join(file)), "{file}");
    }
    let (header, rows) = read_csv(&a.join("eval.csv"));
    assert_eq!(rows.len(), 3, "the episodes asked for");
    for name in [
        "return",
        "control_return",
        "length",
        "ended",
        "displacement",
        "fallen",
    ] {
        assert!(header.contains(&name.to_string()), "{name}");
    }
    // The penalty-included return is below the control return (ξ·a_p > 0).
    let ret = column(&header, &rows, "return");
    let ctl = column(&header, &rows, "control_return");
    assert!(ret.iter().zip(&ctl).all(|(r, c)| r < c), "{ret:?} {ctl:?}");
    assert!(column(&header, &rows, "displacement")
        .iter()
        .all(|d| d.is_finite()));

    let (header, rows) = read_csv(&a.join("trace.csv"));
    assert_eq!(
        header,
        [
            "step",
            "agent",
            "a_p",
            "level",
            "slot",
            "heard",
            "x",
            "y",
            "package_x",
            "hull_x"
        ]
    );
    // Three agents per step, one slot per step (L = 1), from step 0.
    assert_eq!(rows.len() % 3, 0);
    assert_eq!(rows[0][0], "0");
    let slots = column(&header, &rows, "slot");
    for step in slots.chunks(3) {
        assert_eq!(step.iter().sum::<f64>(), 1.0, "one slot a round");
    }
    // The mean action: nothing sampled, so each level is the quantised a_p (the trace
    // rounds a_p to 5 decimals: at a level boundary either side is right).
    for (a_p, level) in column(&header, &rows, "a_p")
        .iter()
        .zip(column(&header, &rows, "level"))
    {
        let scaled = a_p * 8.0;
        let at_boundary = (scaled - scaled.round()).abs() < 1e-3;
        assert!(
            level == scaled.floor().min(7.0) || (at_boundary && level == scaled.round() - 1.0),
            "a_p {a_p}, level {level}"
        );
    }
    // The traced episode drawn every second step, the same in both evaluations, and
    // turned into a GIF with one image per frame.
    let frames = |d: &Path| {
        let mut f: Vec<_> = std::fs::read_dir(d.join("frames"))
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        f.sort();
        f
    };
    let traced_steps = rows.len() / 3;
    assert_eq!(frames(&a).len(), traced_steps.div_ceil(2));
    assert_eq!(frames(&a)[0], "frame-0000.svg");
    for f in frames(&a) {
        assert_eq!(
            std::fs::read(a.join("frames").join(&f)).unwrap(),
            std::fs::read(b.join("frames").join(&f)).unwrap(),
            "{f}"
        );
    }
    let o = Command::new(bin_dir().join("pdc-plots"))
        .args(["animation", a.to_str().unwrap(), "--out"])
        .arg(&a)
        .args(["--name", "episode", "--every", "1"])
        .output_within(COMMAND_LIMIT);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let gif = std::fs::read(a.join("episode.gif")).unwrap();
    assert_eq!(&gif[..6], b"GIF89a");
    assert!(String::from_utf8_lossy(&o.stdout).contains(&format!("({} frames", frames(&a).len())));

    // Nothing learned or checkpointed during the evaluation.
    assert!(!a.join("metrics-agent-0.csv").exists());
    assert!(!a.join("checkpoints").exists());

    // Another seed: other episodes.
    let c = run.join("eval-c");
    let o = evaluate(
        &run,
        &[
            "--episodes",
            "3",
            "--seed",
            "10",
            "--out",
            c.to_str().unwrap(),
        ],
    );
    assert!(o.status.success());
    assert_ne!(
        read_csv(&a.join("trace.csv")),
        read_csv(&c.join("trace.csv"))
    );
}

#[test]
fn evaluating_a_missing_checkpoint_is_a_config_error() {
    let run = trained("eval-missing");
    // Refused before any process starts (it was each agent's discovery, which under load
    // raced with deploy.sh stopping the others: 1 failure in 20 stress runs).
    let o = evaluate(&run, &["--checkpoint", "77"]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("no checkpoint of step 77 for agent-0"),
        "{stderr}"
    );
    assert!(!run.join("eval-77").exists(), "nothing written");
    // A scripted run has nothing to evaluate: refused before anything starts.
    let scripted = run_dir("eval-scripted");
    let o = deploy(
        &smoke_config(),
        &scripted,
        &["steps=20"],
        Duration::from_secs(60),
    );
    assert!(o.status.success());
    let o = evaluate(&scripted, &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no checkpoint of every process"));
}

/// The round-robin baseline pays no priority penalty in evaluation, as in training:
/// each episode's return is its control return (it was 0.025 per step lower: ξ times
/// the baseline's placeholder a_p = 0.5).
#[test]
fn a_round_robin_evaluation_returns_the_control_return() {
    let run = trained_with("eval-rr", &["method=\"round_robin\""]);
    let (a, _) = evaluated_twice(&run);
    let (header, rows) = read_csv(&a.join("eval.csv"));
    let ret = column(&header, &rows, "return");
    let ctl = column(&header, &rows, "control_return");
    assert_eq!(ret.len(), 3);
    assert!(
        ret.iter().zip(&ctl).all(|(r, c)| (r - c).abs() < 1e-9),
        "{ret:?} {ctl:?}"
    );
}

#[test]
fn a_recurrent_run_evaluates_deterministically_from_an_empty_memory_per_episode() {
    let run = trained_with("eval-gru", &["learn.recurrent=true", "learn.seq_len=10"]);
    let (a, b) = evaluated_twice(&run);
    for file in ["eval.csv", "trace.csv", "episodes.csv"] {
        assert_eq!(read_csv(&a.join(file)), read_csv(&b.join(file)), "{file}");
    }
    assert_eq!(read_csv(&a.join("eval.csv")).1.len(), 3);
}

#[test]
fn the_launchers_run_on_without_a_box2d_venv_and_find_one_that_exists() {
    // launch/bins.sh, which evaluate.sh, experiment.sh and reproduce.sh source under
    // `set -e`, in a checkout without .venv-box2d (a fresh clone before
    // launch/setup-box2d.sh): it must not end its caller; with one, it exports it.
    let checkout = run_dir("bins-without-venv");
    std::fs::create_dir_all(checkout.join("launch")).unwrap();
    std::fs::copy(
        root().join("launch/bins.sh"),
        checkout.join("launch/bins.sh"),
    )
    .unwrap();
    let source = |dir: &Path| {
        Command::new("bash")
            .arg("-c")
            .arg("set -euo pipefail; source launch/bins.sh test; echo \"reached ${PDC_BOX2D_PYTHON:-none}\"")
            .current_dir(dir)
            .env("PDC_BIN_DIR", bin_dir())
            .env_remove("PDC_BOX2D_PYTHON")
            .output_within(COMMAND_LIMIT)
    };
    let o = source(&checkout);
    assert_eq!(
        String::from_utf8_lossy(&o.stdout).trim(),
        "reached none",
        "{o:?}"
    );
    let python = checkout.join(".venv-box2d/bin/python");
    std::fs::create_dir_all(python.parent().unwrap()).unwrap();
    std::fs::write(&python, "#!/bin/sh\n").unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&python, std::fs::Permissions::from_mode(0o755)).unwrap();
    let o = source(&checkout);
    assert_eq!(
        String::from_utf8_lossy(&o.stdout).trim(),
        format!("reached {}", python.display()),
        "{o:?}"
    );
}
