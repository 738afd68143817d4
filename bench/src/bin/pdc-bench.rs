//! `pdc-bench [--steps S] [--two-hosts] [--link-delay-ms 0,1,10]`: throughput of whole
//! deployments, and the per-step cost of the IPC round, measured in one run.
//!
//! For each case it runs (1) the same per-step work in one process with no IPC (the
//! processes' own step code: E instances stepped, N random policies acting on their
//! assembled inputs, the network model's deliveries and rounds)
//! and (2) a real deployment through `launch/deploy.sh` (N + 2 processes), and reports
//! both rates and the difference per step: the cost of the IPC round (publish, wake-ups,
//! waits, and the scheduling of N + 2 processes on this machine's cores).
//!
//! With `--two-hosts` it also runs the Coverage N=3 E=14 case as two hosts on this
//! machine (world and arbiter on a, agents on b: `launch/configs/two-hosts.toml`), their
//! gateways linked over TCP on 127.0.0.1, directly or through `launch/linkdelay.py`
//! (each direction delayed by the given milliseconds), and reports steps/s, µs per step
//! against the one-host deployment, and the bytes per step on the link (the gateways'
//! payload, both directions) beside the emulated radio's bytes per step. With `--netns`
//! the direct case runs once more in two network namespaces joined by a veth pair, whose
//! byte counters give the bytes on the wire (Zenoh's framing and TCP/IP included).

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use agent::policy::make_policy;
use agent::process::AgentStep;
use arbiter::process::RadioStep;
use clap::Parser;
use protocol::config::Config;
use protocol::messages::{ActionRecord, DeliveryRecord, ObsRecord};
use world::process::WorldStep;

#[derive(Parser)]
struct Args {
    /// Steps per measurement.
    #[arg(long, default_value_t = 20_000)]
    steps: u64,
    /// Folder for the deployments' run folders.
    #[arg(long, default_value = "runs/bench")]
    out: PathBuf,
    /// Also measure the deployment across two hosts (see above).
    #[arg(long)]
    two_hosts: bool,
    /// One-way link delays of the two-host case, in milliseconds (0: direct).
    #[arg(long, value_delimiter = ',', default_value = "0,1,10")]
    link_delay_ms: Vec<f64>,
    /// Agent counts of the one-host Coverage cases.
    #[arg(long, value_delimiter = ',', default_value = "3,8,16")]
    agents: Vec<usize>,
    /// Instance counts (E) of the one-host Coverage cases.
    #[arg(long, value_delimiter = ',', default_value = "1,14")]
    envs: Vec<usize>,
    /// Only the one-host cases whose name contains this (e.g. "N=3 E=1").
    #[arg(long)]
    only: Option<String>,
    /// Only the two-host case (with --two-hosts).
    #[arg(long)]
    only_two_hosts: bool,
    /// Also run the direct two-host case in two network namespaces joined by a veth pair
    /// (`launch/netns.sh`; needs root), counting the bytes on that wire.
    #[arg(long)]
    netns: bool,
}

struct Case {
    name: String,
    config: &'static str,
    n_agents: usize,
    n_envs: usize,
}

fn main() {
    let args = Args::parse();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf();
    // The IPC round as N and E grow (Coverage: its physics costs least, so the
    // deployment's time is mostly the round), then the heavier Formation N = 8.
    let mut cases: Vec<Case> = Vec::new();
    for &n in &args.agents {
        for &e in &args.envs {
            cases.push(Case {
                name: format!("coverage N={n} E={e}"),
                config: "coverage-3-priority.toml",
                n_agents: n,
                n_envs: e,
            });
        }
    }
    cases.push(Case {
        name: "formation N=8 E=14".into(),
        config: "formation-8-priority.toml",
        n_agents: 8,
        n_envs: 14,
    });
    if let Some(only) = &args.only {
        cases.retain(|c| c.name.contains(only.as_str()));
    }
    println!(
        "pdc-bench: random policy, priority method, {} steps per measurement",
        args.steps
    );
    println!(
        "{:<20} {:>14} {:>14} {:>16} {:>14} {:>16}",
        "case", "in-proc st/s", "deploy st/s", "deploy env-st/s", "IPC us/step", "us/step deploy"
    );
    let cases: Vec<Case> = if args.only_two_hosts {
        vec![]
    } else {
        cases.into_iter().collect()
    };
    for case in cases {
        let path = root.join("launch/configs").join(case.config);
        let sets = [
            format!("n_agents={}", case.n_agents),
            format!("n_envs={}", case.n_envs),
            format!("steps={}", args.steps),
            "policy.kind=\"random\"".to_string(),
        ];
        let config = Config::load(&path, &sets).expect("bench config is valid");
        let in_process = in_process_rate(&config);
        let out = root
            .join(&args.out)
            .join(case.name.replace([' ', '='], "_"));
        let _ = std::fs::remove_dir_all(&out);
        let mut cmd = Command::new(root.join("launch/deploy.sh"));
        cmd.arg(&path).arg("--out").arg(&out);
        for s in &sets {
            cmd.arg("--set").arg(s);
        }
        let status = cmd
            .env("PDC_BIN_DIR", root.join("target/release"))
            .status()
            .expect("deploy.sh runs");
        assert!(status.success(), "deployment {} failed", case.name);
        let summary: toml::Table = std::fs::read_to_string(out.join("world_summary.toml"))
            .unwrap()
            .parse()
            .unwrap();
        let deployed = summary["steps_per_s"].as_float().unwrap();
        let per_step_deploy = 1e6 / deployed;
        let ipc = per_step_deploy - 1e6 / in_process;
        println!(
            "{:<20} {:>14.0} {:>14.0} {:>16.0} {:>14.1} {:>16.1}",
            case.name,
            in_process,
            deployed,
            deployed * case.n_envs as f64,
            ipc,
            per_step_deploy
        );
    }
    if args.two_hosts {
        two_hosts(&root, &args);
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port on 127.0.0.1")
}

fn read_summary(path: &std::path::Path) -> toml::Table {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .parse()
        .unwrap()
}

/// Starts `deploy.sh CONFIG SETS` (with `--host` if given, inside network namespace
/// `netns` if given) into `out`.
fn deploy(
    root: &std::path::Path,
    config: &str,
    out: &std::path::Path,
    sets: &[String],
    host: Option<&str>,
    netns: Option<&str>,
) -> std::process::Child {
    let _ = std::fs::remove_dir_all(out);
    let mut cmd = match netns {
        Some(ns) => {
            let mut c = Command::new("ip");
            c.args(["netns", "exec", ns])
                .arg(root.join("launch/deploy.sh"));
            c
        }
        None => Command::new(root.join("launch/deploy.sh")),
    };
    cmd.arg(root.join("launch/configs").join(config))
        .arg("--out")
        .arg(out);
    for s in sets {
        cmd.arg("--set").arg(s);
    }
    if let Some(h) = host {
        cmd.arg("--host").arg(h);
    }
    cmd.env("PDC_BIN_DIR", root.join("target/release"))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("deploy.sh runs")
}

/// The two-host case: one host, then two hosts at each link delay.
fn two_hosts(root: &std::path::Path, args: &Args) {
    println!();
    println!("two hosts on this machine (coverage N=3 E=14, random policy; world+arbiter on a, 3 agents on b)");
    println!(
        "{:<24} {:>8} {:>10} {:>10} {:>15} {:>12} {:>12} {:>13}",
        "case",
        "steps",
        "steps/s",
        "us/step",
        "us/step vs one",
        "link B/step",
        "wire B/step",
        "radio B/step"
    );
    let base = |steps: u64| {
        vec![
            "n_envs=14".to_string(),
            format!("steps={steps}"),
            "policy.kind=\"random\"".to_string(),
        ]
    };
    let out = root.join(&args.out).join("two-hosts");
    let one_out = out.join("one-host");
    let mut one = deploy(root, "smoke.toml", &one_out, &base(args.steps), None, None);
    assert!(
        one.wait().unwrap().success(),
        "the one-host deployment failed"
    );
    let one_rate = read_summary(&one_out.join("world_summary.toml"))["steps_per_s"]
        .as_float()
        .unwrap();
    let radio = read_summary(&one_out.join("arbiter_summary.toml"))["bytes_per_round"]
        .as_float()
        .unwrap()
        * 14.0;
    println!(
        "{:<24} {:>8} {:>10.0} {:>10.1} {:>15} {:>12} {:>12} {:>13.1}",
        "one host (IPC)",
        args.steps,
        one_rate,
        1e6 / one_rate,
        "-",
        "-",
        "-",
        radio
    );
    let mut cases: Vec<(f64, bool)> = args.link_delay_ms.iter().map(|&d| (d, false)).collect();
    if args.netns {
        cases.push((0.0, true));
    }
    for (delay, netns) in cases {
        let baseline = Baseline {
            out: &out,
            one_rate,
            radio,
        };
        two_host_case(root, args, &baseline, delay, netns, &base);
    }
}

/// What every two-host case is set against: the one-host deployment's rate and radio
/// bytes, and the folder the cases write to.
struct Baseline<'a> {
    out: &'a std::path::Path,
    one_rate: f64,
    radio: f64,
}

/// The link between the two hosts: its addresses and ports, each host's network
/// namespace (with `netns`), and the delaying relay (with a delay).
struct Link {
    addr_a: &'static str,
    ns_a: Option<String>,
    ns_b: Option<String>,
    port_a: u16,
    port_b: u16,
    relay: Option<std::process::Child>,
}

fn open_link(root: &std::path::Path, tag: &str, delay: f64, netns: bool) -> Link {
    if netns {
        let up = Command::new(root.join("launch/netns.sh"))
            .args(["up", tag])
            .status();
        assert!(
            up.is_ok_and(|s| s.success()),
            "launch/netns.sh up failed (root needed)"
        );
    }
    let (addr_a, ns_a, ns_b) = if netns {
        (
            "10.77.0.1",
            Some(format!("pdc-{tag}-a")),
            Some(format!("pdc-{tag}-b")),
        )
    } else {
        ("127.0.0.1", None, None)
    };
    let port_a = free_port();
    let mut relay = None;
    let port_b = if delay > 0.0 {
        let port = free_port();
        relay = Some(
            Command::new("python3")
                .arg(root.join("launch/linkdelay.py"))
                .args([port.to_string(), port_a.to_string(), delay.to_string()])
                .spawn()
                .expect("python3 runs launch/linkdelay.py"),
        );
        std::thread::sleep(std::time::Duration::from_millis(500));
        port
    } else {
        port_a
    };
    Link {
        addr_a,
        ns_a,
        ns_b,
        port_a,
        port_b,
        relay,
    }
}

/// The bytes that crossed the veth pair per step, and the namespaces taken down.
fn netns_bytes_per_step(root: &std::path::Path, tag: &str, steps: u64) -> String {
    let bytes = Command::new(root.join("launch/netns.sh"))
        .args(["bytes", tag])
        .output()
        .unwrap();
    let _ = Command::new(root.join("launch/netns.sh"))
        .args(["down", tag])
        .status();
    let total: f64 = String::from_utf8_lossy(&bytes.stdout)
        .split_whitespace()
        .filter_map(|v| v.parse::<f64>().ok())
        .sum();
    format!("{:.1}", total / (steps + 1) as f64)
}

/// One two-host deployment: over a direct link, a delayed one (`delay` ms each way
/// through `launch/linkdelay.py`), or two network namespaces (`netns`); prints its row.
fn two_host_case(
    root: &std::path::Path,
    args: &Args,
    baseline: &Baseline,
    delay: f64,
    netns: bool,
    base: &dyn Fn(u64) -> Vec<String>,
) {
    let Baseline {
        out,
        one_rate,
        radio,
    } = *baseline;
    // A delayed link is slow by design: fewer steps keep the case near a minute.
    let steps = if delay > 0.0 {
        ((20_000.0 / delay) as u64).min(args.steps)
    } else {
        args.steps
    };
    let tag = format!("b{}", std::process::id() % 100_000);
    let link = open_link(root, &tag, delay, netns);
    let mut sets = base(steps);
    sets.push(format!(
        "hosts.a.listen=\"tcp/{}:{}\"",
        link.addr_a, link.port_a
    ));
    sets.push(format!(
        "hosts.b.connect=\"tcp/{}:{}\"",
        link.addr_a, link.port_b
    ));
    let name = if netns {
        "netns".to_string()
    } else {
        format!("delay-{delay}ms")
    };
    let out_a = out.join(format!("{name}-a"));
    let out_b = out.join(format!("{name}-b"));
    let mut b = deploy(
        root,
        "two-hosts.toml",
        &out_b,
        &sets,
        Some("b"),
        link.ns_b.as_deref(),
    );
    let mut a = deploy(
        root,
        "two-hosts.toml",
        &out_a,
        &sets,
        Some("a"),
        link.ns_a.as_deref(),
    );
    let (sa, sb) = (a.wait().unwrap(), b.wait().unwrap());
    let wire = if netns {
        netns_bytes_per_step(root, &tag, steps)
    } else {
        "-".to_string()
    };
    if let Some(mut r) = link.relay {
        let _ = r.kill();
        let _ = r.wait();
    }
    assert!(
        sa.success() && sb.success(),
        "the two-host deployment at {delay} ms failed (logs in {})",
        out.display()
    );
    let rate = read_summary(&out_a.join("world_summary.toml"))["steps_per_s"]
        .as_float()
        .unwrap();
    let (header, rows) =
        protocol::tables::read_csv(&out_a.join("gateway.csv")).expect("gateway.csv");
    let col = header.iter().position(|c| c == "payload_bytes").unwrap();
    let link: f64 = rows
        .iter()
        .map(|r| r.get(col).unwrap().parse::<f64>().unwrap())
        .sum();
    println!(
        "{:<24} {:>8} {:>10.0} {:>10.1} {:>15.1} {:>12.1} {:>12} {:>13.1}",
        if netns {
            "two hosts, netns veth".to_string()
        } else {
            format!("two hosts, {delay} ms link")
        },
        steps,
        rate,
        1e6 / rate,
        1e6 / rate - 1e6 / one_rate,
        link / (steps + 1) as f64,
        wire,
        radio
    );
}

/// Steps per second of the deployment's per-step work done in one process: the real
/// step code of world, arbiter and agents (`process::WorldStep`, `RadioStep`,
/// `AgentStep`), in the order of the step protocol, with the samples in plain buffers.
fn in_process_rate(config: &Config) -> f64 {
    let (n, e) = (config.n_agents, config.n_envs);
    let mut world = WorldStep::new(config).expect("the world's instances build");
    let mut radio = RadioStep::new(config);
    let mut agents: Vec<AgentStep> = (0..n)
        .map(|i| AgentStep::new(config, i, make_policy(config, i).expect("scripted policy")))
        .collect();
    let mut obs = vec![ObsRecord::default(); e * n];
    let mut delivery = vec![DeliveryRecord::default(); e * n];
    let mut actions = vec![ActionRecord::default(); e];
    let start = Instant::now();
    for t in 0..config.steps {
        world.observe(&mut obs);
        radio.deliver(t, &mut delivery);
        for (i, agent) in agents.iter_mut().enumerate() {
            agent.take_observation(&obs);
            agent.take_delivery(&delivery);
            if agent.begin_step(t, false) {
                agent.observe();
            }
            agent.act(&mut actions);
            world.take_controls(i, &actions);
            radio.take_action(i, &actions);
        }
        radio.end_episodes(&obs);
        radio
            .round(t, |_, _, _| Ok(()))
            .expect("no report to write");
        world.step(|_| {});
    }
    config.steps as f64 / start.elapsed().as_secs_f64()
}
