//! Process faults: a killed agent is named by everyone else; concurrent deployments.

use std::process::Stdio;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use tests::*;

fn now_ms() -> u128 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_millis()
}

/// `unix_ms` of the process's exit record (its last ERROR line, written by
/// `protocol::runtime::exit_with`).
fn exit_record_ms(log: &str) -> Option<u128> {
    let line = log
        .lines()
        .rev()
        .find(|l| l.contains(" ERROR ") && l.contains("unix_ms="))?;
    let rest = &line[line.find("unix_ms=")? + "unix_ms=".len()..];
    rest.split(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}

#[test]
fn killing_an_agent_makes_the_others_exit_naming_it_within_two_seconds() {
    let out = run_dir("kill-agent");
    let mut child = deploy_command(&smoke_config(), &out, &["steps=100000000"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_until_stepping(&mut child, &out, Duration::from_secs(30));
    let victim = pids(&out)
        .into_iter()
        .find(|(n, _)| n == "agent-1")
        .expect("agent-1 pid")
        .1;
    let killed_at = now_ms();
    assert!(std::process::Command::new("kill")
        .args(["-KILL", &victim.to_string()])
        .status()
        .unwrap()
        .success());

    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "deploy.sh did not end after the kill"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let o = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("agent-1"), "{stderr}");

    let (_, procs) = read_csv(&out.join("processes.csv"));
    assert_eq!(procs.len(), 5, "{procs:?}");
    for p in &procs {
        let (name, code, ended): (&str, i32, u128) =
            (&p[0], p[2].parse().unwrap(), p[3].parse().unwrap());
        if name == "agent-1" {
            assert_eq!(code, 137, "killed by SIGKILL");
            continue;
        }
        assert_eq!(code, 3, "{name} should exit with 3 (peer gone): {procs:?}");
        let log = std::fs::read_to_string(out.join(format!("logs/{name}.log"))).unwrap();
        // Timed from the process's own exit record, not from when deploy.sh reaped it
        // (bash's sequential `wait -n` lags on a loaded machine).
        let gave_up =
            exit_record_ms(&log).unwrap_or_else(|| panic!("{name}: no exit record:\n{log}"));
        assert!(
            gave_up <= ended + 50,
            "{name}: record {gave_up} after reaping {ended}"
        );
        assert!(
            gave_up - killed_at < 2000,
            "{name} took {} ms to notice",
            gave_up - killed_at
        );
        assert!(
            log.contains("agent-1 (died)"),
            "{name}'s log does not name agent-1:\n{log}"
        );
    }
    for (name, pid) in pids(&out) {
        assert!(!alive(pid), "{name} (pid {pid}) still running");
    }
    assert!(
        leftovers(&out).is_empty(),
        "left behind: {:?}",
        leftovers(&out)
    );
}

#[test]
fn two_deployments_at_once_both_complete_correctly() {
    let dirs = [run_dir("concurrent-a"), run_dir("concurrent-b")];
    let children: Vec<_> = dirs
        .iter()
        .enumerate()
        .map(|(i, out)| {
            deploy_command(
                &smoke_config(),
                out,
                &["steps=600", &format!("seed={}", 10 + i)],
            )
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
        })
        .collect();
    for (child, out) in children.into_iter().zip(&dirs) {
        let o = child.wait_with_output().unwrap();
        assert!(
            o.status.success(),
            "{}: {}",
            out.display(),
            String::from_utf8_lossy(&o.stderr)
        );
        let (_, episodes) = read_csv(&out.join("episodes.csv"));
        assert_eq!(episodes.len(), 4 * 600 / 25);
        let a = read_toml(&out.join("arbiter_summary.toml"));
        assert_eq!(a["rounds"].as_integer(), Some(4 * 600));
        assert!(leftovers(out).is_empty());
    }
    // Different seeds: the two runs really were separate deployments.
    let r: Vec<f64> = dirs
        .iter()
        .map(|d| {
            read_toml(&d.join("world_summary.toml"))["mean_episode_return"]
                .as_float()
                .unwrap()
        })
        .collect();
    assert_ne!(r[0], r[1]);
}

#[test]
fn a_peer_that_never_starts_is_named_at_startup() {
    // Start world and arbiter by hand, without agents: both must give up naming them.
    let out = run_dir("missing-peer");
    let bin = bin_dir();
    let prep = std::process::Command::new(bin.join("deployctl"))
        .args(["prepare"])
        .arg(smoke_config())
        .arg("--out")
        .arg(&out)
        .args(["--set", "timeouts.startup_s=1"])
        .output_within(COMMAND_LIMIT);
    assert!(prep.status.success());
    let world = std::process::Command::new(bin.join("world"))
        .arg("--run-dir")
        .arg(&out)
        .output_within(COMMAND_LIMIT);
    assert_eq!(world.status.code(), Some(5));
    let log = String::from_utf8_lossy(&world.stderr);
    assert!(
        log.contains("agent-0 (exited or never started)") && log.contains("arbiter"),
        "{log}"
    );
    let _ = std::process::Command::new(bin.join("deployctl"))
        .arg("clean")
        .arg("--run-dir")
        .arg(&out)
        .arg("--force")
        .status();
    assert!(leftovers(&out).is_empty());
}

/// A frozen agent (SIGSTOP) is named by everyone who stops for silence, also by those
/// that waited on it only through another process (agent-2 waits on the world, which
/// waits on agent-1). Three times, as the fault was intermittent.
#[test]
fn a_frozen_agent_is_named_as_the_silent_one_by_everyone() {
    for attempt in 0..3 {
        let out = run_dir(&format!("frozen-agent-{attempt}"));
        let mut child = deploy_command(
            &smoke_config(),
            &out,
            &["steps=100000000", "timeouts.peer_silence_s=3"],
        )
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
        wait_until_stepping(&mut child, &out, Duration::from_secs(30));
        let frozen = pids(&out)
            .into_iter()
            .find(|(n, _)| n == "agent-1")
            .unwrap()
            .1;
        std::process::Command::new("kill")
            .args(["-STOP", &frozen.to_string()])
            .status()
            .unwrap();
        let start = Instant::now();
        while child.try_wait().unwrap().is_none() {
            if start.elapsed() > Duration::from_secs(30) {
                stop_deployment(&mut child, &out);
                panic!("the deployment did not stop for the frozen agent");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = std::process::Command::new("kill")
            .args(["-KILL", &frozen.to_string()])
            .stderr(Stdio::null())
            .status();
        let o = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{stderr}");
        let (_, procs) = read_csv(&out.join("processes.csv"));
        for p in procs.iter().filter(|p| p[0] != "agent-1") {
            let log = std::fs::read_to_string(out.join(format!("logs/{}.log", p[0]))).unwrap();
            let last = log
                .lines()
                .rev()
                .find(|l| l.contains("ERROR"))
                .unwrap_or("");
            assert!(
                last.contains("from agent-1 (alive but silent)"),
                "attempt {attempt}: {} (exit {}) does not name agent-1: {last}",
                p[0],
                p[2]
            );
            assert_eq!(p[2], "4", "attempt {attempt}: {} exits 4: {procs:?}", p[0]);
        }
        assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
    }
}
