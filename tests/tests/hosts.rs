//! One deployment across two hosts, emulated on this machine: two run folders (two
//! iceoryx2 prefixes, so nothing is shared through shared memory) and two gateways
//! talking Zenoh over TCP on 127.0.0.1. World and arbiter run on host a, the three
//! agents on host b (`launch/configs/two-hosts.toml`).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use tests::*;

fn two_hosts_config() -> PathBuf {
    root().join("launch/configs/two-hosts.toml")
}

/// A free TCP port on 127.0.0.1 for host a's gateway to listen on.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The `--set`s that put host a's listener on `port`, plus `sets`.
fn with_port(port: u16, sets: &[&str]) -> Vec<String> {
    let mut all = vec![
        format!("hosts.a.listen=\"tcp/127.0.0.1:{port}\""),
        format!("hosts.b.connect=\"tcp/127.0.0.1:{port}\""),
    ];
    all.extend(sets.iter().map(|s| s.to_string()));
    all
}

/// Starts host `host`'s share into `out`.
fn start_host(host: &str, out: &Path, sets: &[String]) -> Child {
    let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
    deploy_command(&two_hosts_config(), out, &sets)
        .arg("--host")
        .arg(host)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("launch/deploy.sh starts")
}

/// Both hosts' outputs, in order a, b.
fn both_end(a: (Child, &Path), b: (Child, &Path), timeout: Duration) -> (Output, Output) {
    let b_thread = {
        let (child, out) = (b.0, b.1.to_path_buf());
        std::thread::spawn(move || wait_for_end(child, &out, timeout))
    };
    let oa = wait_for_end(a.0, a.1, timeout);
    (oa, b_thread.join().unwrap())
}

fn log(out: &Path, name: &str) -> String {
    std::fs::read_to_string(out.join("logs").join(format!("{name}.log"))).unwrap_or_default()
}

/// The exit code a host's gateway ended with (its row of `processes.csv`).
fn gateway_code(out: &Path) -> String {
    let (_, rows) = read_csv(&out.join("processes.csv"));
    rows.into_iter()
        .find(|r| r[0] == "gateway")
        .map(|r| r[2].clone())
        .unwrap_or_else(|| panic!("{}: no gateway row", out.display()))
}

fn assert_nothing_left(out: &Path) {
    for (name, pid) in pids(out) {
        assert!(
            !alive(pid),
            "{name} (pid {pid}) of {} still running",
            out.display()
        );
    }
    assert!(leftovers(out).is_empty(), "{:?}", leftovers(out));
}

/// Stand-ins are the gateway's children, not in `pids`: none may outlive the test.
/// Nothing of the deployment is left in any of `outs`: no process, node or stand-in.
fn assert_clean(outs: &[&Path]) {
    for out in outs {
        assert_nothing_left(out);
        assert_no_stand_ins(out);
    }
}

fn assert_no_stand_ins(out: &Path) {
    let run = std::fs::canonicalize(out).unwrap();
    let needle = format!("stand-in\0--run-dir\0{}\0", run.display());
    let left: Vec<String> = std::fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .filter_map(|e| {
            let pid: u32 = e.file_name().to_str()?.parse().ok()?;
            let cmdline = std::fs::read(e.path().join("cmdline")).ok()?;
            (alive(pid) && String::from_utf8_lossy(&cmdline).contains(&needle))
                .then(|| format!("pid {pid}"))
        })
        .collect();
    assert!(left.is_empty(), "stand-ins left: {left:?}");
}

const LEARN: &[&str] = &[
    "policy.kind=\"learned\"",
    "learn.hidden=16",
    "learn.rollout_steps=50",
    "learn.epochs=2",
    "learn.minibatches=2",
    "steps=1500",
    "seed=5",
];

#[test]
fn a_learning_run_across_two_hosts_gives_the_outputs_of_one_host() {
    let one = run_dir("hosts-one");
    let o = deploy(&smoke_config(), &one, LEARN, Duration::from_secs(300));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let (a, b) = (run_dir("hosts-a"), run_dir("hosts-b"));
    let sets = with_port(free_port(), LEARN);
    // b first: its gateway keeps trying until a's listens.
    let hb = start_host("b", &b, &sets);
    std::thread::sleep(Duration::from_millis(300));
    let ha = start_host("a", &a, &sets);
    let (oa, ob) = both_end((ha, &a), (hb, &b), Duration::from_secs(300));
    let (ea, eb) = (
        String::from_utf8_lossy(&oa.stderr),
        String::from_utf8_lossy(&ob.stderr),
    );
    assert!(oa.status.success(), "host a: {ea}\nhost b: {eb}");
    assert!(ob.status.success(), "host b: {eb}\nhost a: {ea}");
    assert!(ea.contains("processes started on host a"), "{ea}");

    // The world's and arbiter's outputs on a, the agents' on b: each equal to one
    // host's, bit for bit (timings aside).
    for file in ["episodes.csv", "arbiter.csv"] {
        assert_eq!(read_csv(&a.join(file)), read_csv(&one.join(file)), "{file}");
        assert!(!b.join(file).exists(), "{file} on host b");
    }
    for agent in 0..3 {
        let file = format!("metrics-agent-{agent}.csv");
        let (h1, r1) = read_csv(&one.join(&file));
        let (hb, rb) = read_csv(&b.join(&file));
        assert_eq!(h1, hb);
        assert_eq!(without_timing(r1), without_timing(rb), "agent {agent}");
        assert!(!a.join(&file).exists());
    }
    // Each gateway counted what crossed: a sends observations and deliveries, b actions.
    let (h, rows) = read_csv(&a.join("gateway.csv"));
    let messages = |rows: &[Vec<String>], dir: &str, service: &str| -> u64 {
        let r = rows
            .iter()
            .find(|r| r[0] == dir && r[1] == service)
            .unwrap();
        r[h.iter().position(|c| c == "messages").unwrap()]
            .parse()
            .unwrap()
    };
    assert_eq!(messages(&rows, "sent", "obs"), 1501, "{rows:?}");
    assert_eq!(messages(&rows, "sent", "delivery"), 1500, "{rows:?}");
    assert_eq!(messages(&rows, "received", "actions"), 3 * 1501, "{rows:?}");
    let (_, rows_b) = read_csv(&b.join("gateway.csv"));
    assert_eq!(messages(&rows_b, "sent", "actions"), 3 * 1501, "{rows_b:?}");
    assert_eq!(messages(&rows_b, "received", "obs"), 1501, "{rows_b:?}");
    assert_clean(&[&a, &b]);
}

/// Starts both hosts on the smoke config, long enough to be killed mid-run, and waits
/// until they step.
fn start_stepping(name: &str, sets: &[&str]) -> (Child, PathBuf, Child, PathBuf) {
    start_stepping_on(free_port(), name, sets)
}

/// [`start_stepping`] with host a's gateway listening on `port`.
fn start_stepping_on(port: u16, name: &str, sets: &[&str]) -> (Child, PathBuf, Child, PathBuf) {
    let (a, b) = (run_dir(&format!("{name}-a")), run_dir(&format!("{name}-b")));
    let sets = with_port(port, sets);
    let mut ha = start_host("a", &a, &sets);
    let hb = start_host("b", &b, &sets);
    wait_until_stepping(&mut ha, &a, Duration::from_secs(60));
    (ha, a, hb, b)
}

const LONG: &[&str] = &["steps=100000000"];

/// Starts both hosts, kills host b's process `victim` (kill -9) once they step, and
/// waits for both to stop: their stderr (a, b), folders (a, b). Both supervisors must
/// report a failure within 15 s, and nothing may be left on either host.
fn kill_on_b(name: &str, victim: &str) -> (String, String, PathBuf, PathBuf) {
    let (ha, a, hb, b) = start_stepping(name, LONG);
    let pid = pids(&b).into_iter().find(|(n, _)| n == victim).unwrap().1;
    let killed = Instant::now();
    assert!(Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()
        .unwrap()
        .success());
    let (oa, ob) = both_end((ha, &a), (hb, &b), Duration::from_secs(60));
    let took = killed.elapsed();
    eprintln!("both hosts stopped {took:?} after the kill of {victim}");
    let (ea, eb) = (
        String::from_utf8_lossy(&oa.stderr).into_owned(),
        String::from_utf8_lossy(&ob.stderr).into_owned(),
    );
    assert_eq!(oa.status.code(), Some(1), "{ea}");
    assert_eq!(ob.status.code(), Some(1), "{eb}");
    assert!(
        took < Duration::from_secs(15),
        "both hosts took {took:?} to stop"
    );
    assert_clean(&[&a, &b]);
    (ea, eb, a, b)
}

#[test]
fn a_remote_agent_killed_stops_both_hosts_naming_it() {
    let (ea, eb, a, _) = kill_on_b("hosts-kill-agent", "agent-1");
    // Host a's processes name the remote agent as a local one would be named.
    let world = log(&a, "world") + &log(&a, "arbiter");
    assert!(world.contains("agent-1 (died)"), "{world}");
    assert!(ea.contains("exit code 3"), "{ea}");
    assert!(eb.contains("agent-1 (pid"), "{eb}");
}

#[test]
fn the_remote_gateway_killed_stops_both_hosts() {
    let (_, _, a, b) = kill_on_b("hosts-kill-gateway", "gateway");
    // Host a's gateway names the host it lost; its processes the roles that ran there.
    let gateway = log(&a, "gateway");
    assert!(gateway.contains("host b's gateway is gone"), "{gateway}");
    assert_eq!(
        gateway_code(&a),
        "3",
        "host a's gateway: a host lost: {gateway}"
    );
    assert!(log(&a, "world").contains("(died)"), "{}", log(&a, "world"));
    // Host b's agents lose the world and arbiter they reached through it.
    assert!(
        log(&b, "agent-0").contains("(died)"),
        "{}",
        log(&b, "agent-0")
    );
}

/// Both hosts stepping, then a rogue Zenoh peer on host a's link sending `frame` as
/// host b's actions: host a's gateway must refuse it, exit `code`, and say why, and
/// both hosts stop with nothing left.
fn a_bad_frame_from_the_link(name: &str, frame: &str, code: &str, says: &str) {
    let port = free_port();
    let (ha, a, hb, b) = start_stepping_on(port, name, LONG);
    let mut rogue = Command::new(env!("CARGO_BIN_EXE_pdc-rogue-host"))
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .args(["--key", "pdc/pdc/data/b/actions", "--frame", frame])
        .args(["--n-envs", "4"]) // two-hosts.toml's
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let (oa, ob) = both_end((ha, &a), (hb, &b), Duration::from_secs(60));
    let _ = rogue.kill();
    let _ = rogue.wait();
    let (ea, eb) = (
        String::from_utf8_lossy(&oa.stderr),
        String::from_utf8_lossy(&ob.stderr),
    );
    assert_eq!(oa.status.code(), Some(1), "{ea}");
    assert_eq!(ob.status.code(), Some(1), "{eb}");
    let gateway = log(&a, "gateway");
    assert_eq!(gateway_code(&a), code, "host a's gateway: {gateway}");
    assert!(
        gateway.contains("a actions frame from another host") && gateway.contains(says),
        "{gateway}"
    );
    assert_clean(&[&a, &b]);
}

#[test]
fn a_frame_of_the_wrong_length_stops_the_gateway_with_exit_6() {
    a_bad_frame_from_the_link(
        "hosts-short-frame",
        "short",
        "6",
        "the hosts run different builds or configs",
    );
}

#[test]
fn a_frame_that_breaks_the_protocol_stops_the_gateway_with_exit_8() {
    a_bad_frame_from_the_link("hosts-priority-frame", "priority", "8", "priority 9");
}

#[test]
fn a_two_second_partition_shorter_than_peer_silence_is_survived() {
    // The smoke run, with host b's gateway stopped (SIGSTOP) for 2 s mid-run: nothing
    // crosses, both sides wait (peer_silence_s = 60), and the run ends as one host's.
    let one = run_dir("hosts-pause-one");
    let sets = ["steps=4000"];
    let o = deploy(&smoke_config(), &one, &sets, Duration::from_secs(120));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (ha, a, hb, b) = start_stepping("hosts-pause", &sets);
    let gateway = pids(&b)
        .into_iter()
        .find(|(n, _)| n == "gateway")
        .unwrap()
        .1;
    let signal = |s: &str| {
        assert!(Command::new("kill")
            .args([s, &gateway.to_string()])
            .status()
            .unwrap()
            .success())
    };
    signal("-STOP");
    let rows_before = std::fs::read_to_string(a.join("arbiter.csv.partial"))
        .unwrap()
        .lines()
        .count();
    std::thread::sleep(Duration::from_secs(2));
    let rows_during = std::fs::read_to_string(a.join("arbiter.csv.partial"))
        .unwrap_or_default()
        .lines()
        .count();
    signal("-CONT");
    let (oa, ob) = both_end((ha, &a), (hb, &b), Duration::from_secs(120));
    let (ea, eb) = (
        String::from_utf8_lossy(&oa.stderr),
        String::from_utf8_lossy(&ob.stderr),
    );
    assert!(oa.status.success(), "host a: {ea}\nhost b: {eb}");
    assert!(ob.status.success(), "host b: {eb}\nhost a: {ea}");
    assert!(
        rows_during <= rows_before + 1,
        "host a kept stepping while cut off: {rows_before} -> {rows_during}"
    );
    for file in ["episodes.csv", "arbiter.csv"] {
        assert_eq!(read_csv(&a.join(file)), read_csv(&one.join(file)), "{file}");
    }
    for out in [&a, &b] {
        assert_nothing_left(out);
    }
}

#[test]
fn hosts_are_started_by_name_from_one_config() {
    let out = run_dir("hosts-no-host");
    let o = deploy(&two_hosts_config(), &out, &[], Duration::from_secs(30));
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("places its processes on hosts a, b: start each host's share with --host NAME"),
        "{e}"
    );

    let o = deploy_command(&two_hosts_config(), &out, &[])
        .arg("--host")
        .arg("c")
        .output_within(COMMAND_LIMIT);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("--host c: no such host in [hosts] (hosts: a, b)"),
        "{e}"
    );

    // Two hosts started from different configs refuse to link, naming it.
    let (a, b) = (run_dir("hosts-other-a"), run_dir("hosts-other-b"));
    let port = free_port();
    let ha = start_host("a", &a, &with_port(port, &["seed=1"]));
    let hb = start_host("b", &b, &with_port(port, &["seed=2"]));
    let (oa, ob) = both_end((ha, &a), (hb, &b), Duration::from_secs(90));
    assert_eq!(oa.status.code(), Some(1));
    assert_eq!(ob.status.code(), Some(1));
    let gateways = log(&a, "gateway") + &log(&b, "gateway");
    assert!(gateways.contains("runs another config"), "{gateways}");
    // The gateway that found the other config exits 2 (bad config), naming it.
    for out in [&a, &b] {
        if log(out, "gateway").contains("runs another config") {
            assert_eq!(gateway_code(out), "2", "{}", log(out, "gateway"));
        }
    }
    assert_clean(&[&a, &b]);
}

#[test]
fn a_host_started_alone_stops_naming_the_host_that_never_came_up() {
    let out = run_dir("hosts-alone");
    let started = std::time::Instant::now();
    let a = start_host(
        "a",
        &out,
        &with_port(free_port(), &["timeouts.startup_s=3"]),
    );
    let o = wait_for_end(a, &out, Duration::from_secs(60));
    assert_eq!(
        o.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let gateway = log(&out, "gateway");
    assert!(
        gateway.contains("while host(s) b had not come up"),
        "{gateway}"
    );
    assert_eq!(
        gateway_code(&out),
        "5",
        "the gateway's own start-up code: {gateway}"
    );
    // Across hosts neither a --resume nor supervised restarts are taken.
    let resume = Command::new(root().join("launch/deploy.sh"))
        .arg("--resume")
        .arg(&out)
        .args(["--host", "a"])
        .env("PDC_BIN_DIR", bin_dir())
        .output_within(COMMAND_LIMIT);
    let e = String::from_utf8_lossy(&resume.stderr);
    assert_eq!(resume.status.code(), Some(2), "{e}");
    assert!(e.contains("--resume with --host"), "{e}");
    let restarts = deploy_command(
        &two_hosts_config(),
        &run_dir("hosts-restarts"),
        &["supervise.restarts=1"],
    )
    .args(["--host", "a"])
    .output_within(COMMAND_LIMIT);
    let e = String::from_utf8_lossy(&restarts.stderr);
    assert_eq!(restarts.status.code(), Some(2), "{e}");
    assert!(e.contains("supervise.restarts = 1 with [hosts]"), "{e}");
    // The local processes' own startup wait ran out first (exit 5), naming host b's.
    // (world or arbiter, whichever's wait ends first; the other sees it gone).
    let local = log(&out, "world") + &log(&out, "arbiter");
    assert!(
        local.contains("missing: agent-0") && local.contains("exit_code=5"),
        "{local}"
    );
    assert!(started.elapsed() < Duration::from_secs(30));
    assert_clean(&[&out]);
}

/// Runs `launch/netns.sh ARGS`; false when it fails (not root, no `ip`).
fn netns(args: &[&str]) -> bool {
    Command::new(root().join("launch/netns.sh"))
        .args(args)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

#[test]
fn across_two_network_namespaces_the_run_is_one_hosts() {
    // Two network namespaces joined by a veth pair: host a has only 10.77.0.1, host b
    // only 10.77.0.2; the gateways can reach each other only over that wire. Needs
    // root (`ip netns add`). As root (CI) a failure to make them fails the test; not as
    // root it is skipped, and says so.
    let tag = format!("t{}", std::process::id() % 100_000);
    if !netns(&["up", &tag]) {
        netns(&["down", &tag]);
        // SAFETY: geteuid has no preconditions.
        let root_user = unsafe { libc::geteuid() } == 0;
        assert!(
            !root_user,
            "launch/netns.sh up failed as root: ip(8) missing (Debian's iproute2) or network namespaces unavailable"
        );
        eprintln!("SKIPPED across_two_network_namespaces_the_run_is_one_hosts: launch/netns.sh up needs root and ip(8)");
        return;
    }
    let one = run_dir("hosts-netns-one");
    let o = deploy(&smoke_config(), &one, &[], Duration::from_secs(120));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (a, b) = (run_dir("hosts-netns-a"), run_dir("hosts-netns-b"));
    let sets = [
        "hosts.a.listen=\"tcp/10.77.0.1:7447\"".to_string(),
        "hosts.b.connect=\"tcp/10.77.0.1:7447\"".to_string(),
    ];
    let start_in = |ns: &str, host: &str, out: &Path| {
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", ns])
            .arg(root().join("launch/deploy.sh"));
        cmd.arg(two_hosts_config())
            .arg("--out")
            .arg(out)
            .arg("--host")
            .arg(host);
        for s in &sets {
            cmd.arg("--set").arg(s);
        }
        cmd.env("PDC_BIN_DIR", bin_dir())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let hb = start_in(&format!("pdc-{tag}-b"), "b", &b);
    let ha = start_in(&format!("pdc-{tag}-a"), "a", &a);
    let (oa, ob) = both_end((ha, &a), (hb, &b), Duration::from_secs(120));
    let wire = Command::new(root().join("launch/netns.sh"))
        .args(["bytes", &tag])
        .output_within(COMMAND_LIMIT);
    netns(&["down", &tag]);
    let (ea, eb) = (
        String::from_utf8_lossy(&oa.stderr),
        String::from_utf8_lossy(&ob.stderr),
    );
    assert!(oa.status.success(), "host a: {ea}\nhost b: {eb}");
    assert!(ob.status.success(), "host b: {eb}\nhost a: {ea}");
    for file in ["episodes.csv", "arbiter.csv"] {
        assert_eq!(read_csv(&a.join(file)), read_csv(&one.join(file)), "{file}");
    }
    // Everything crossed the veth pair: at least the gateways' payload went over it.
    let (h, rows) = read_csv(&a.join("gateway.csv"));
    let col = h.iter().position(|c| c == "payload_bytes").unwrap();
    let payload: u64 = rows.iter().map(|r| r[col].parse::<u64>().unwrap()).sum();
    let on_wire: u64 = String::from_utf8_lossy(&wire.stdout)
        .split_whitespace()
        .map(|v| v.parse::<u64>().unwrap())
        .sum();
    assert!(
        on_wire > payload && payload > 0,
        "wire {on_wire} B, payload {payload} B"
    );
    assert_clean(&[&a, &b]);
}

/// Starts host b connecting through `launch/linkdelay.py` (no delay), which cuts the
/// link `cut_at` s after b's gateway connects, for `cut_for` s.
fn start_with_cut(
    name: &str,
    sets: &[&str],
    cut_at: f64,
    cut_for: f64,
) -> (Child, PathBuf, Child, PathBuf, Child) {
    let (a, b) = (run_dir(&format!("{name}-a")), run_dir(&format!("{name}-b")));
    let (port_a, port_relay) = (free_port(), free_port());
    let relay = Command::new("python3")
        .arg(root().join("launch/linkdelay.py"))
        .args([port_relay.to_string(), port_a.to_string(), "0".into()])
        .args([
            "--cut-at",
            &cut_at.to_string(),
            "--cut-for",
            &cut_for.to_string(),
        ])
        .spawn()
        .expect("python3 runs launch/linkdelay.py");
    let mut all = vec![
        format!("hosts.a.listen=\"tcp/127.0.0.1:{port_a}\""),
        format!("hosts.b.connect=\"tcp/127.0.0.1:{port_relay}\""),
    ];
    all.extend(sets.iter().map(|s| s.to_string()));
    let ha = start_host("a", &a, &all);
    let hb = start_host("b", &b, &all);
    (ha, a, hb, b, relay)
}

#[test]
fn a_partition_longer_than_peer_silence_stops_both_hosts_with_exit_4() {
    // The link is cut for 12 s, 5 s into the run (time for host a to step first, also on
    // a loaded machine, where 2 s was seen not to suffice); peer_silence_s = 3: both sides name
    // their silent peers (alive: their stand-ins are, and the link's lease of 8 s has not
    // run out when they give up) and stop; nothing is left on either host.
    let (ha, a, hb, b, mut relay) = start_with_cut(
        "hosts-cut",
        &["steps=100000000", "timeouts.peer_silence_s=3"],
        5.0,
        12.0,
    );
    let (oa, ob) = both_end((ha, &a), (hb, &b), Duration::from_secs(60));
    let _ = relay.kill();
    let _ = relay.wait();
    let (ea, eb) = (
        String::from_utf8_lossy(&oa.stderr),
        String::from_utf8_lossy(&ob.stderr),
    );
    assert_eq!(oa.status.code(), Some(1), "{ea}");
    assert_eq!(ob.status.code(), Some(1), "{eb}");
    assert!(ea.contains("failed with exit code 4"), "{ea}");
    assert!(eb.contains("failed with exit code 4"), "{eb}");
    let world = log(&a, "world") + &log(&a, "arbiter");
    assert!(world.contains("alive but silent"), "{world}");
    assert!(
        log(&b, "agent-0").contains("alive but silent"),
        "{}",
        log(&b, "agent-0")
    );
    assert!(
        std::fs::read_to_string(a.join("arbiter.csv.partial")).is_ok_and(|s| s.lines().count() > 2),
        "host a never stepped"
    );
    assert_clean(&[&a, &b]);
}

#[test]
fn a_two_second_cut_of_the_link_is_survived() {
    // The same link cut for 2 s only (peer_silence_s = 60): the run ends as one host's.
    let one = run_dir("hosts-cut2-one");
    let sets = ["steps=20000"];
    let o = deploy(&smoke_config(), &one, &sets, Duration::from_secs(120));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (ha, a, hb, b, mut relay) = start_with_cut("hosts-cut2", &sets, 1.0, 2.0);
    let (oa, ob) = both_end((ha, &a), (hb, &b), Duration::from_secs(120));
    let _ = relay.kill();
    let _ = relay.wait();
    let (ea, eb) = (
        String::from_utf8_lossy(&oa.stderr),
        String::from_utf8_lossy(&ob.stderr),
    );
    assert!(oa.status.success(), "host a: {ea}\nhost b: {eb}");
    assert!(ob.status.success(), "host b: {eb}\nhost a: {ea}");
    for file in ["episodes.csv", "arbiter.csv"] {
        assert_eq!(read_csv(&a.join(file)), read_csv(&one.join(file)), "{file}");
    }
    // The run spanned the cut: it took longer than the cut itself.
    let summary = read_toml(&a.join("world_summary.toml"));
    let secs = summary
        .get("wall_s")
        .or_else(|| summary.get("seconds"))
        .and_then(|v| v.as_float());
    if let Some(secs) = secs {
        assert!(secs > 2.0, "the run took {secs} s: it did not span the cut");
    }
    for out in [&a, &b] {
        assert_nothing_left(out);
    }
}
