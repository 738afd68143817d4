//! Each documented exit code of the deployment processes, provoked through real
//! processes: 2 (config and arguments), 6 (iceoryx2), 7 (reading or writing a file),
//! 8 (a malformed sample). 3 (a peer died), 4 (a peer went silent) and 5 (start-up
//! incomplete) are provoked in `process_faults.rs`, 130 (terminated) in `supervise.rs`.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use tests::{bin_dir, deploy, leftovers, run_dir, smoke_config, OutputWithin, COMMAND_LIMIT};

/// A prepared run folder of the smoke config (N = 3) with `sets`.
fn prepared(name: &str, sets: &[&str]) -> PathBuf {
    let out = run_dir(name);
    let mut cmd = Command::new(bin_dir().join("deployctl"));
    cmd.arg("prepare")
        .arg(smoke_config())
        .arg("--out")
        .arg(&out);
    for s in sets {
        cmd.arg("--set").arg(s);
    }
    let o = cmd.output_within(COMMAND_LIMIT);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    out
}

fn start(bin: &Path, out: &Path, args: &[&str]) -> Child {
    Command::new(bin)
        .arg("--run-dir")
        .arg(out)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{}: {e}", bin.display()))
}

/// Waits for `child`, killing it and failing past `timeout`.
fn finish(mut child: Child, timeout: Duration) -> Output {
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > timeout {
            let _ = child.kill();
            let o = child.wait_with_output().unwrap();
            panic!(
                "still running after {timeout:?}:\n{}",
                String::from_utf8_lossy(&o.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    child.wait_with_output().unwrap()
}

/// Runs one process of the deployment in `out` to its end (bounded).
fn run(bin: &str, out: &Path, args: &[&str]) -> (Option<i32>, String) {
    let o = finish(
        start(&bin_dir().join(bin), out, args),
        Duration::from_secs(30),
    );
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn clean(out: &Path) {
    let _ = Command::new(bin_dir().join("deployctl"))
        .args(["clean", "--force", "--run-dir"])
        .arg(out)
        .status();
    assert!(leftovers(out).is_empty(), "{:?}", leftovers(out));
}

#[test]
fn exit_2_names_the_bad_argument_or_config_value() {
    let out = prepared("exit-2", &[]);
    let (code, log) = run("agent", &out, &["--id", "3"]);
    assert_eq!(code, Some(2), "{log}");
    assert!(
        log.contains("--id 3: the deployment has agents 0..3"),
        "{log}"
    );

    // A checkpoint to resume from that does not exist is the caller's error.
    let (code, log) = run("world", &out, &["--resume-step", "100"]);
    assert_eq!(code, Some(2), "{log}");
    assert!(
        log.contains("--resume-step 100: world has no checkpoint"),
        "{log}"
    );

    // A run folder whose config is invalid (L >= N).
    let config = out.join("config.toml");
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(&config, text.replace("slots = 1", "slots = 3")).unwrap();
    let (code, log) = run("arbiter", &out, &[]);
    assert_eq!(code, Some(2), "{log}");
    assert!(log.contains("slots = 3"), "{log}");
    clean(&out);
}

/// `physics = "box2d"` whose interpreter cannot run PettingZoo's Multiwalker: the world
/// stops before it joins, naming the interpreter and the script that installs it.
#[test]
fn exit_2_a_box2d_world_without_its_python_names_the_interpreter() {
    let out = prepared(
        "exit-2-box2d",
        &[
            "env=\"multiwalker\"",
            "physics=\"box2d\"",
            "policy.kind=\"random\"",
        ],
    );
    let child = Command::new(bin_dir().join("world"))
        .arg("--run-dir")
        .arg(&out)
        .env("PDC_BOX2D_PYTHON", "/nonexistent/python3")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let o = finish(child, Duration::from_secs(30));
    let log = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{log}");
    assert!(
        log.contains("physics = \"box2d\": cannot start /nonexistent/python3 (PDC_BOX2D_PYTHON)"),
        "{log}"
    );
    assert!(log.contains("launch/setup-box2d.sh"), "{log}");
    clean(&out);
}

/// A Box2D server that dies mid-run (killed here): the world stops with exit 7, naming
/// the server that stopped answering, and the deployment ends with nothing left.
#[test]
fn exit_7_a_box2d_server_that_dies_mid_run_is_named_by_the_world() {
    let out = run_dir("exit-7-box2d");
    let sets = [
        "env=\"multiwalker\"",
        "physics=\"box2d\"",
        "policy.kind=\"random\"",
        "steps=100000",
    ];
    let mut child = tests::deploy_command(&smoke_config(), &out, &sets)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    tests::wait_until_stepping(&mut child, &out, Duration::from_secs(60));
    let world = tests::pids(&out)
        .into_iter()
        .find(|(n, _)| n == "world")
        .unwrap()
        .1;
    let servers = Command::new("pgrep")
        .args(["-P", &world.to_string()])
        .output_within(COMMAND_LIMIT);
    let server = String::from_utf8_lossy(&servers.stdout)
        .lines()
        .next()
        .expect("the world has its Box2D servers")
        .to_string();
    Command::new("kill")
        .args(["-KILL", &server])
        .status()
        .unwrap();
    let o = tests::wait_for_end(child, &out, Duration::from_secs(60));
    assert_eq!(o.status.code(), Some(1));
    let processes = std::fs::read_to_string(out.join("processes.csv")).unwrap();
    assert!(
        processes
            .lines()
            .any(|l| l.starts_with(&format!("world,{world},7,"))),
        "{processes}"
    );
    let log = std::fs::read_to_string(out.join("logs/world.log")).unwrap();
    assert!(log.contains("stopped answering"), "{log}");
    assert!(log.contains("signal: 9"), "{log}");
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
}

#[test]
fn exit_7_says_whether_reading_or_writing_failed() {
    let out = prepared("exit-7", &[]);
    // The world's episode file cannot be created: its temporary name is a folder.
    let blocked = out.join("episodes.csv.partial");
    std::fs::create_dir_all(&blocked).unwrap();
    let (code, log) = run("world", &out, &[]);
    assert_eq!(code, Some(7), "{log}");
    assert!(
        log.contains(&format!("cannot write {}", blocked.display())),
        "{log}"
    );
    std::fs::remove_dir(&blocked).unwrap();

    // A checkpoint that is there but is not one.
    let checkpoints = out.join("checkpoints");
    std::fs::create_dir_all(&checkpoints).unwrap();
    let ckpt = checkpoints.join("arbiter-000000000100.ckpt");
    std::fs::write(&ckpt, b"not a checkpoint").unwrap();
    let (code, log) = run("arbiter", &out, &["--resume-step", "100"]);
    assert_eq!(code, Some(7), "{log}");
    assert!(
        log.contains(&format!("cannot read {}", ckpt.display())),
        "{log}"
    );
    clean(&out);
}

/// World, arbiter and agents 0 and 1 for real, agent 2 a rogue sending `fault` at step 0.
/// Returns each real process's exit code and log. Logs go to files (no pipe can fill);
/// past the bound every process is killed and the test fails with all the logs.
/// A deployment of the smoke config in which `pdc-rogue --fault FAULT` takes the place of
/// agent 2 (or, for `dims`, of the world): the real processes' exit codes and logs.
fn deployment_with_rogue(name: &str, fault: &str) -> Vec<(&'static str, Option<i32>, String)> {
    let out = prepared(
        name,
        &["timeouts.peer_silence_s=5", "timeouts.startup_s=10"],
    );
    let bin = bin_dir();
    let spawn = |label: &str, exe: &Path, args: &[&str]| {
        let log = std::fs::File::create(out.join(format!("{label}.log"))).unwrap();
        Command::new(exe)
            .arg("--run-dir")
            .arg(&out)
            .args(args)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap()
    };
    let rogue_is_world = fault == "dims";
    // The smoke config's dimensions (Coverage: 10-value observations, 2-value controls),
    // for the rogue world's valid step 0.
    let rogue_args = [
        "--id", "2", "--fault", fault, "--hold-s", "30", "--dims", "10,2",
    ];
    let mut rogue = spawn(
        "rogue",
        Path::new(env!("CARGO_BIN_EXE_pdc-rogue")),
        &rogue_args,
    );
    let agent =
        |label: &'static str, id: &str| (label, spawn(label, &bin.join("agent"), &["--id", id]));
    let mut real: Vec<(&'static str, Child)> = Vec::new();
    if !rogue_is_world {
        real.push(("world", spawn("world", &bin.join("world"), &[])));
    }
    real.push(("arbiter", spawn("arbiter", &bin.join("arbiter"), &[])));
    real.push(agent("agent-0", "0"));
    real.push(agent("agent-1", "1"));
    if rogue_is_world {
        real.push(agent("agent-2", "2"));
    }
    let log = |label: &str| std::fs::read_to_string(out.join(format!("{label}.log"))).unwrap();
    let start = Instant::now();
    let mut codes: Vec<Option<Option<i32>>> = vec![None; real.len()];
    while codes.iter().any(Option::is_none) {
        for (i, (_, child)) in real.iter_mut().enumerate() {
            if codes[i].is_none() {
                codes[i] = child.try_wait().unwrap().map(|s| s.code());
            }
        }
        if start.elapsed() > Duration::from_secs(40) {
            for (_, child) in real.iter_mut() {
                let _ = child.kill();
                let _ = child.wait();
            }
            let _ = rogue.kill();
            let _ = rogue.wait();
            let logs: Vec<String> = std::iter::once("rogue")
                .chain(real.iter().map(|(l, _)| *l))
                .map(|l| format!("--- {l}:\n{}", log(l)))
                .collect();
            panic!("not ended within 40 s:\n{}", logs.join("\n"));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = rogue.kill();
    let _ = rogue.wait();
    clean(&out);
    real.iter()
        .zip(codes)
        .map(|((label, _), code)| (*label, code.unwrap(), log(label)))
        .collect()
}

#[test]
fn exit_8_a_non_finite_control_is_named_by_world_and_arbiter() {
    let ended = deployment_with_rogue("exit-8-nan", "nan");
    for (name, code, log) in &ended[..2] {
        assert_eq!(*code, Some(8), "{name}: {log}");
        assert!(
            log.contains(
                "protocol violation: agent 2 sent a non-finite control NaN for instance 0"
            ),
            "{name}: {log}"
        );
    }
    // The rogue acts only once both agents have acted at step 0: they are past their
    // start-up, so they see world and arbiter gone (3), naming whichever their survey
    // finds first (both left, for the same reason).
    for (name, code, log) in &ended[2..] {
        assert_eq!(*code, Some(3), "{name}: {log}");
        assert!(
            log.contains("world (exited or never started)")
                || log.contains("arbiter (exited or never started)"),
            "{name}: {log}"
        );
    }
}

#[test]
fn exit_8_a_sample_of_another_step_is_named() {
    let ended = deployment_with_rogue("exit-8-step", "step");
    for (name, code, log) in &ended[..2] {
        assert_eq!(*code, Some(8), "{name}: {log}");
        assert!(
            log.contains("action sample for step 5, expected step 0"),
            "{name}: {log}"
        );
    }
}

#[test]
fn exit_8_an_observation_of_other_dimensions_is_refused_by_every_agent() {
    // The rogue world states 0-value observations and controls; the smoke config is
    // Coverage N = 3 (10-value observations, 2-value controls).
    let ended = deployment_with_rogue("exit-8-dims", "dims");
    let refusal = "observation sample of an environment with 0-value observations and 0-value controls; this agent was built for 10 and 2";
    // The rogue world sends it at step 1, once every agent has acted at step 0: each
    // agent is in its step loop with the sample already in its buffer, reads it before
    // it looks at its peers, and exits 8 naming it.
    for (name, code, log) in &ended[1..] {
        assert_eq!(*code, Some(8), "{name}: {log}");
        assert!(log.contains(refusal), "{name}: {log}");
        assert!(log.contains("at step 1"), "{name}: {log}");
    }
    // The arbiter reads no dimensions: it sees the agents gone (3), past start-up.
    let (name, code, log) = &ended[0];
    assert_eq!(*code, Some(3), "{name}: {log}");
    assert!(log.contains("peer(s) gone: agent-"), "{name}: {log}");
}

#[test]
fn exit_6_a_service_iceoryx2_cannot_open() {
    let out = prepared("exit-6", &[]);
    let mut rogue = start(
        Path::new(env!("CARGO_BIN_EXE_pdc-rogue")),
        &out,
        &["--id", "0", "--fault", "service", "--hold-s", "30"],
    );
    // The rogue holds pdc/obs under another payload type once it says so.
    let mut line = String::new();
    BufReader::new(rogue.stderr.as_mut().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert!(line.contains("holds pdc/obs"), "{line}");
    let (code, log) = run("world", &out, &[]);
    let _ = rogue.kill();
    let _ = rogue.wait();
    assert_eq!(code, Some(6), "{log}");
    assert!(log.contains("iceoryx2 service pdc/obs"), "{log}");
    clean(&out);
}

/// `deploy.sh` (`deployctl run`) into a run folder that cannot be made: exit 7 (I/O),
/// naming the folder.
#[test]
fn exit_7_a_run_folder_that_cannot_be_written() {
    let dir = run_dir("exit7-run-folder");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("a-file");
    std::fs::write(&file, "").unwrap();
    // Below a regular file no folder can be made, whoever runs the test (root too).
    let out = file.join("run");
    let o = deploy(
        &smoke_config(),
        &out,
        &["steps=10"],
        Duration::from_secs(60),
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(7), "{stderr}");
    assert!(
        stderr.contains(&format!("cannot write run folder {}", out.display())),
        "{stderr}"
    );
}

/// Every binary the workspace builds starts on its own and answers `--help` with exit 0:
/// each finds its shared libraries (libtorch through its RUNPATH, no LD_LIBRARY_PATH).
#[test]
fn every_binary_starts_and_answers_help() {
    let dir = bin_dir();
    for bin in [
        "world",
        "arbiter",
        "agent",
        "deployctl",
        "pdc-experiment",
        "pdc-curves",
        "pdc-plots",
        "pdc-bench",
        "pdc-train-bench",
        "multiwalker",
        "gateway",
    ] {
        let o = Command::new(dir.join(bin))
            .arg("--help")
            .env_remove("LD_LIBRARY_PATH")
            .output()
            .unwrap_or_else(|e| panic!("{bin}: {e}"));
        assert!(
            o.status.success(),
            "{bin} --help: {:?}\n{}",
            o.status,
            String::from_utf8_lossy(&o.stderr)
        );
    }
}
