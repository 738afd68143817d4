//! Supervised restart (`supervise.restarts`): a learning run whose agent is killed with
//! SIGKILL twice restarts itself from the last common checkpoint each time, finishes,
//! and its outputs equal an uninterrupted run's bit for bit.

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use tests::*;

const SETS: &[&str] = &[
    "policy.kind=\"learned\"",
    "n_envs=4",
    "learn.hidden=16",
    "learn.rollout_steps=50",
    "learn.epochs=2",
    "learn.minibatches=2",
    "learn.checkpoint_every=2",
    "steps=20000",
    "seed=11",
];

/// The pid of the newest `name` process (restarts append to `pids`).
fn newest_pid(out: &Path, name: &str) -> u32 {
    pids(out)
        .into_iter()
        .rev()
        .find(|(n, _)| n == name)
        .expect("a pid")
        .1
}

#[test]
fn an_agent_killed_twice_is_restarted_from_checkpoints_and_the_run_ends_as_if_uninterrupted() {
    let whole = run_dir("supervise-whole");
    let o = deploy(&smoke_config(), &whole, SETS, Duration::from_secs(300));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let out = run_dir("supervise-killed");
    let sets: Vec<&str> = SETS
        .iter()
        .copied()
        .chain(["supervise.restarts=2"])
        .collect();
    let mut child = deploy_command(&smoke_config(), &out, &sets)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let mut after = 0; // each kill waits for a common checkpoint past the last restart
    let mut seen = Vec::new(); // the newest common checkpoint at each kill
    for kill in 0..2 {
        loop {
            assert!(
                start.elapsed() < Duration::from_secs(240),
                "kill {kill}: no new common checkpoint"
            );
            assert!(
                child.try_wait().unwrap().is_none(),
                "the run ended before kill {kill}: it needs more steps"
            );
            let restarted =
                kill == 0 || pids(&out).iter().filter(|(n, _)| n == "agent-1").count() > kill;
            if restarted && newest_common_checkpoint(&out).is_some_and(|s| s >= after + 200) {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let victim = newest_pid(&out, "agent-1");
        assert!(std::process::Command::new("kill")
            .args(["-KILL", &victim.to_string()])
            .status()
            .unwrap()
            .success());
        after = newest_common_checkpoint(&out).unwrap();
        seen.push(after);
    }
    let o = wait_for_end(child, &out, Duration::from_secs(300));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(
        stderr.contains("restart 1/2 after agent-1 exit code 137"),
        "{stderr}"
    );
    assert!(
        stderr.contains("restart 2/2 after agent-1 exit code 137"),
        "{stderr}"
    );

    // Each restart logged with its cause and the steps lost: it resumed from the newest
    // common checkpoint there was at the kill (or one written in the moment after it),
    // so less than one checkpoint interval (2 updates of 50 steps) is lost.
    let (header, rows) = read_csv(&out.join("restarts.csv"));
    assert_eq!(rows.len(), 2, "{rows:?}");
    for (r, &seen) in rows.iter().zip(&seen) {
        assert_eq!(r[1], "agent-1 exit code 137", "{header:?} {r:?}");
        let (at, from, lost): (u64, u64, u64) = (
            r[2].parse().unwrap(),
            r[3].parse().unwrap(),
            r[4].parse().unwrap(),
        );
        assert_eq!(at - from, lost, "{r:?}");
        assert!(
            from >= seen && lost < 100,
            "{r:?}: the newest common checkpoint at the kill was {seen}"
        );
    }

    assert_same_outputs(&whole, &out, 3);
    for (name, pid) in pids(&out) {
        assert!(!alive(pid), "{name} (pid {pid}) still running");
    }
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
}

#[test]
fn restarts_beyond_the_limit_are_refused_by_the_config() {
    let out = run_dir("supervise-bad");
    let o = deploy(
        &smoke_config(),
        &out,
        &["supervise.restarts=101"],
        Duration::from_secs(30),
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("supervise.restarts = 101"), "{stderr}");
}

/// The supervisor's pid: deploy.sh execs `deployctl run`, which writes it in the lock.
fn supervisor_pid(out: &Path) -> u32 {
    std::fs::read_to_string(out.join(".deploy.lock"))
        .unwrap()
        .trim()
        .parse()
        .unwrap()
}

/// Waits until no process of the deployment runs (zombies count as gone); returns how
/// long that took.
fn all_gone_within(out: &Path, bound: Duration) -> Duration {
    let start = Instant::now();
    while pids(out).iter().any(|(_, pid)| alive(*pid)) {
        assert!(
            start.elapsed() < bound,
            "still running after {bound:?}: {:?}",
            pids(out)
                .into_iter()
                .filter(|(_, p)| alive(*p))
                .collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    start.elapsed()
}

#[test]
fn killing_the_supervisor_stops_every_process_and_frees_the_folder() {
    let out = run_dir("supervise-supervisor-killed");
    let mut child = deploy_command(&smoke_config(), &out, &["steps=100000000"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_until_stepping(&mut child, &out, Duration::from_secs(30));
    let supervisor = supervisor_pid(&out);
    assert_eq!(supervisor, child.id(), "deploy.sh is the supervisor (exec)");
    std::process::Command::new("kill")
        .args(["-KILL", &supervisor.to_string()])
        .status()
        .unwrap();
    let _ = child.wait();
    all_gone_within(&out, Duration::from_secs(5));
    for (name, _) in pids(&out) {
        let log = std::fs::read_to_string(out.join(format!("logs/{name}.log"))).unwrap();
        assert!(
            log.contains("termination requested") && log.contains("exit_code=130"),
            "{name} stopped on the kernel's SIGTERM:\n{log}"
        );
    }
    // Nothing left: the last process to leave, orphaned, cleaned the deployment.
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
    // The lock went with the processes: the folder takes a new deployment.
    let o = deploy(
        &smoke_config(),
        &out,
        &["steps=200"],
        Duration::from_secs(60),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
}

#[test]
fn sigint_stops_a_deployment_started_with_sigint_ignored() {
    let out = run_dir("supervise-sigint-ignored");
    let mut cmd = deploy_command(&smoke_config(), &out, &["steps=100000000"]);
    // As `deploy.sh &` from a non-interactive script starts it.
    // SAFETY: signal() is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        use std::os::unix::process::CommandExt;
        cmd.pre_exec(|| {
            libc::signal(libc::SIGINT, libc::SIG_IGN);
            Ok(())
        });
    }
    let mut child = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_until_stepping(&mut child, &out, Duration::from_secs(30));
    std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let o = wait_for_end(child, &out, Duration::from_secs(20));
    assert_eq!(
        o.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    all_gone_within(&out, Duration::from_secs(1));
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
}

/// SIGTERM, as SIGINT, ends a supervised deployment with 130, and neither is followed by
/// a restart, even with restarts allowed: a stop asked for is not a failure.
#[test]
fn sigterm_and_sigint_give_130_and_never_a_restart() {
    for signal in ["-TERM", "-INT"] {
        let out = run_dir(&format!("supervise-stop{signal}"));
        let mut child = deploy_command(
            &smoke_config(),
            &out,
            &["steps=100000000", "supervise.restarts=3"],
        )
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
        wait_until_stepping(&mut child, &out, Duration::from_secs(30));
        let first: Vec<(String, u32)> = pids(&out);
        std::process::Command::new("kill")
            .args([signal, &child.id().to_string()])
            .status()
            .unwrap();
        let o = wait_for_end(child, &out, Duration::from_secs(20));
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(130), "{signal}: {stderr}");
        assert!(
            !stderr.contains("restart"),
            "{signal} was followed by a restart: {stderr}"
        );
        // The processes that ran are the first ones: none was started again.
        assert_eq!(pids(&out), first, "{signal}: {stderr}");
        all_gone_within(&out, Duration::from_secs(1));
        assert!(
            leftovers(&out).is_empty(),
            "{signal}: {:?}",
            leftovers(&out)
        );
    }
}

/// The grace watchdog: a process that ignores SIGTERM is killed 5 s after it, and named.
/// agent-1 is a wrapper that ignores SIGTERM and stays (the real agent under it leaves
/// when its peers do).
#[test]
fn a_process_ignoring_sigterm_is_killed_five_seconds_later_and_named() {
    let out = run_dir("supervise-ignores-term");
    let bins = out.with_extension("bin");
    let _ = std::fs::remove_dir_all(&bins);
    std::fs::create_dir_all(&bins).unwrap();
    for name in ["world", "arbiter", "deployctl"] {
        std::os::unix::fs::symlink(bin_dir().join(name), bins.join(name)).unwrap();
    }
    let wrapper = bins.join("agent");
    std::fs::write(
        &wrapper,
        format!(
            "#!/bin/sh\ncase \" $* \" in *\" --id 1 \"*) ;; *) exec '{real}' \"$@\" ;; esac\ntrap '' TERM\n'{real}' \"$@\"\nsleep 60\n",
            real = bin_dir().join("agent").display()
        ),
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&wrapper, std::fs::Permissions::from_mode(0o755)).unwrap();
    let mut child = deploy_command(&smoke_config(), &out, &["steps=100000000"])
        .env("PDC_BIN_DIR", &bins)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_until_stepping(&mut child, &out, Duration::from_secs(30));
    let started = Instant::now();
    std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    let o = wait_for_end(child, &out, Duration::from_secs(30));
    let took = started.elapsed();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(130), "{stderr}");
    assert!(
        stderr.contains("agent-1 (pid")
            && stderr.contains("did not stop within 5 s of SIGTERM: killed"),
        "{stderr}"
    );
    assert!(
        took >= Duration::from_secs(5) && took < Duration::from_secs(15),
        "stopped after {took:?}: {stderr}"
    );
    all_gone_within(&out, Duration::from_secs(5));
    let _ = std::fs::remove_dir_all(&bins);
}

/// Every process of a run killed with -9 at once (the supervisor too) leaves dead
/// iceoryx2 nodes behind; a deployment into the same folder cleans them and runs.
#[test]
fn a_deploy_after_every_process_was_killed_cleans_what_they_left_and_runs() {
    let out = run_dir("supervise-all-killed");
    let mut child = deploy_command(&smoke_config(), &out, &["steps=100000000"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_until_stepping(&mut child, &out, Duration::from_secs(30));
    let mut victims: Vec<String> = pids(&out).iter().map(|(_, p)| p.to_string()).collect();
    victims.push(supervisor_pid(&out).to_string());
    std::process::Command::new("kill")
        .arg("-KILL")
        .args(&victims)
        .status()
        .unwrap();
    let _ = child.wait();
    all_gone_within(&out, Duration::from_secs(5));
    assert!(
        !leftovers(&out).is_empty(),
        "a kill -9 of every process leaves its shared memory behind"
    );
    let o = deploy(
        &smoke_config(),
        &out,
        &["steps=200"],
        Duration::from_secs(60),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
}
