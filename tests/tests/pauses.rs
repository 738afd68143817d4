//! Pauses shorter than `timeouts.peer_silence_s` are harmless: each role in turn is
//! stopped for 1 s (SIGSTOP, as Ctrl-Z, a debugger or a paused container do) and
//! continued; the run ends normally with the outputs of an unpaused run.

use std::process::{Command, Stdio};
use std::time::Duration;

use tests::*;

const SETS: &[&str] = &["steps=30000", "seed=5"];

fn signal(pid: u32, sig: &str) {
    assert!(Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .unwrap()
        .success());
}

#[test]
fn stopping_each_role_for_a_second_leaves_the_outputs_of_an_unpaused_run() {
    let reference = run_dir("pause-reference");
    let o = deploy(&smoke_config(), &reference, SETS, Duration::from_secs(120));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let out = run_dir("pause-paused");
    let mut child = deploy_command(&smoke_config(), &out, SETS)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_until_stepping(&mut child, &out, Duration::from_secs(30));
    let roles = ["world", "arbiter", "agent-0", "agent-1", "agent-2"];
    let pids = pids(&out);
    let mut paused = 0;
    for role in roles {
        let pid = pids.iter().find(|(n, _)| n == role).expect("a pid").1;
        if !alive(pid) {
            break; // the run ended early: the test needs more steps
        }
        signal(pid, "-STOP");
        std::thread::sleep(Duration::from_secs(1));
        signal(pid, "-CONT");
        paused += 1;
        std::thread::sleep(Duration::from_millis(50));
    }
    let o = wait_for_end(child, &out, Duration::from_secs(120));
    assert!(
        o.status.success(),
        "paused run failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(
        paused,
        roles.len(),
        "every role was paused while the run stepped"
    );
    assert_same_outputs(&reference, &out, 3);
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
}
