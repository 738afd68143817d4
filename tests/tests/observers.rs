//! Outside observers: `launch/observe.py` (iceoryx2's PyPI client) attaches to a running
//! deployment through the run folder's `iceoryx2.toml`, four at once, prints what the
//! wire carries, and leaves the run's outputs exactly those of an unobserved run.

use std::process::{Command, Stdio};
use std::time::Duration;

use tests::*;

const SETS: &[&str] = &["steps=40000", "seed=3"];
const OBSERVERS: usize = 4; // protocol::services::OBSERVERS

/// The tests that start four Python observers beside a deployment run one at a time:
/// side by side on two cores, eight interpreters starting at once starve the runs.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn python() -> std::path::PathBuf {
    std::env::var_os("PDC_PYTHON")
        .map(Into::into)
        .unwrap_or_else(|| root().join(".venv/bin/python"))
}

/// One `observe.py` line: `step S: levels [l0 l1 l2] delivered ...`.
fn parse(line: &str) -> Option<(u64, Vec<u8>)> {
    let rest = line.strip_prefix("step ")?;
    let (step, rest) = rest.split_once(": levels [")?;
    let (levels, _) = rest.split_once(']')?;
    let levels = levels
        .split(' ')
        .map(|l| l.parse().ok())
        .collect::<Option<Vec<u8>>>()?;
    Some((step.parse().ok()?, levels))
}

/// The smoke run of `SETS` without observers, to compare an observed one with.
fn unobserved_run(name: &str) -> std::path::PathBuf {
    let reference = run_dir(name);
    let o = deploy(&smoke_config(), &reference, SETS, Duration::from_secs(180));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    reference
}

/// A smoke deployment into `run_dir(name)`, once it steps.
fn stepping_run(name: &str, sets: &[&str]) -> (std::path::PathBuf, std::process::Child) {
    let out = run_dir(name);
    let mut child = deploy_command(&smoke_config(), &out, sets)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_until_stepping(&mut child, &out, Duration::from_secs(30));
    (out, child)
}

#[test]
fn four_observers_print_the_wire_and_do_not_change_the_run() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let reference = unobserved_run("observe-reference");
    let (out, child) = stepping_run("observe-observed", SETS);
    let observers: Vec<_> = (0..OBSERVERS)
        .map(|_| {
            Command::new(python())
                .arg(root().join("launch/observe.py"))
                .arg(&out)
                .args(["--every", "50", "--lines", "5", "--wait-s", "20"])
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .expect("python with iceoryx2 (launch/setup.sh installs it)")
        })
        .collect();
    for observer in observers {
        let o = observer.wait_with_output().unwrap();
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "observer failed: {stdout}{}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(stdout.contains("attached to"), "{stdout}");
        let lines: Vec<(u64, Vec<u8>)> = stdout.lines().filter_map(parse).collect();
        assert_eq!(lines.len(), 5, "{stdout}");
        for w in lines.windows(2) {
            assert!(w[0].0 < w[1].0, "steps increase: {stdout}");
        }
        for (step, levels) in &lines {
            assert_eq!(step % 50, 0, "{stdout}");
            assert_eq!(levels.len(), 3, "one level per agent: {stdout}");
            assert!(levels.iter().all(|&l| l <= 7), "3-bit levels: {stdout}");
        }
    }

    let o = wait_for_end(child, &out, Duration::from_secs(180));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "observed run failed: {stderr}");
    assert!(
        stderr.contains(&format!("{}", out.join("iceoryx2.toml").display())),
        "deploy.sh says where the iceoryx2 config is: {stderr}"
    );
    assert_same_outputs(&reference, &out, 3);
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
}

#[test]
fn an_observer_of_a_folder_without_a_deployment_exits_2_naming_it() {
    let out = run_dir("observe-nothing");
    let o = Command::new(python())
        .arg(root().join("launch/observe.py"))
        .arg(&out)
        .args(["--wait-s", "0.5"])
        .output_within(COMMAND_LIMIT);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("iceoryx2.toml: not found"), "{stderr}");
}

/// Four observers hold every seat the services leave for outside subscribers: a fifth
/// is told so and exits 6 (observe.py's documented iceoryx2-failure code), with no
/// Python traceback, and the run goes on.
#[test]
fn a_fifth_observer_is_refused_with_a_message_and_exit_6() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let (out, mut child) = stepping_run("observe-fifth", &["steps=100000000"]);
    let mut seated = Vec::new();
    for k in 0..OBSERVERS {
        let log = out.join(format!("observer-{k}.out"));
        let observer = Command::new(python())
            .arg(root().join("launch/observe.py"))
            .arg(&out)
            .args(["--every", "1000", "--wait-s", "20"])
            .stdout(std::fs::File::create(&log).unwrap())
            .stderr(Stdio::null())
            .spawn()
            .expect("python with iceoryx2 (launch/setup.sh installs it)");
        seated.push((observer, log));
    }
    // Each prints "attached to" once it holds its three subscriptions.
    let start = std::time::Instant::now();
    while !seated
        .iter()
        .all(|(_, log)| std::fs::read_to_string(log).is_ok_and(|t| t.contains("attached to")))
    {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the four observers did not all attach within 30 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let fifth = Command::new(python())
        .arg(root().join("launch/observe.py"))
        .arg(&out)
        .args(["--wait-s", "20"])
        .output_within(COMMAND_LIMIT);
    let stderr = String::from_utf8_lossy(&fifth.stderr);
    assert_eq!(fifth.status.code(), Some(6), "{stderr}");
    assert!(
        stderr.contains("room for 4 observers") && !stderr.contains("Traceback"),
        "{stderr}"
    );
    assert!(child.try_wait().unwrap().is_none(), "the run goes on");
    for (mut observer, _) in seated {
        let _ = observer.kill();
        let _ = observer.wait();
    }
    stop_deployment(&mut child, &out);
}

/// A stopped observer (SIGSTOP) never stalls the run: the deployment ends with the
/// outputs of an unobserved one while it is frozen; a second observer that kept
/// running sees the end and exits 0 by itself, with no iceoryx2 complaint; once the
/// frozen one is gone, `deployctl clean` leaves nothing.
#[test]
fn a_stopped_observer_never_stalls_the_run_and_a_live_one_sees_its_end() {
    let _serial = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let reference = unobserved_run("observe-stopped-reference");
    let (out, child) = stepping_run("observe-stopped", SETS);
    let observer = |name: &str| {
        Command::new(python())
            .arg(root().join("launch/observe.py"))
            .arg(&out)
            .args(["--every", "100", "--wait-s", "20", "--idle-s", "3"])
            .stdout(std::fs::File::create(out.join(format!("{name}.out"))).unwrap())
            .stderr(std::fs::File::create(out.join(format!("{name}.err"))).unwrap())
            .spawn()
            .expect("python with iceoryx2 (launch/setup.sh installs it)")
    };
    let (mut frozen, mut live) = (observer("frozen"), observer("live"));
    let start = std::time::Instant::now();
    while !["frozen", "live"].iter().all(|n| {
        std::fs::read_to_string(out.join(format!("{n}.out")))
            .is_ok_and(|t| t.contains("attached to"))
    }) {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "observers did not attach"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    Command::new("kill")
        .args(["-STOP", &frozen.id().to_string()])
        .status()
        .unwrap();
    let o = wait_for_end(child, &out, Duration::from_secs(180));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_same_outputs(&reference, &out, 3);
    // The live observer finds no sample for --idle-s and ends well.
    let ended = std::time::Instant::now();
    let status = loop {
        if let Some(s) = live.try_wait().unwrap() {
            break s;
        }
        assert!(
            ended.elapsed() < Duration::from_secs(20),
            "the live observer did not end"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let err = std::fs::read_to_string(out.join("live.err")).unwrap();
    assert!(status.success(), "live observer: {err}");
    assert!(!err.contains("static storage"), "live observer: {err}");
    let _ = frozen.kill();
    let _ = frozen.wait();
    let _ = Command::new(bin_dir().join("deployctl"))
        .args(["clean", "--run-dir"])
        .arg(&out)
        .arg("--force")
        .status();
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
}
