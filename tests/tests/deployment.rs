//! A real deployment (world, arbiter, N agents as processes over iceoryx2) run through
//! `launch/deploy.sh`, checked from what it wrote.

use std::time::Duration;

use tests::*;

#[test]
fn n3_e4_takes_every_step_and_every_agent_gets_deliveries() {
    let out = run_dir("n3-e4");
    let steps = 400;
    let o = deploy(
        &smoke_config(),
        &out,
        &[
            "n_envs=4",
            &format!("steps={steps}"),
            "output.stats_every=50",
        ],
        Duration::from_secs(60),
    );
    assert!(
        o.status.success(),
        "deploy failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );

    // The config it ran with, defaults filled in.
    let config = read_toml(&out.join("config.toml"));
    assert_eq!(config["steps"].as_integer(), Some(steps));
    assert_eq!(config["network"]["p_loss"].as_float(), Some(0.2));

    // Every step was taken in every instance: 400 steps of 25-step episodes.
    let world = read_toml(&out.join("world_summary.toml"));
    assert_eq!(world["steps"].as_integer(), Some(steps));
    let (header, episodes) = read_csv(&out.join("episodes.csv"));
    assert_eq!(episodes.len(), 4 * 400 / 25);
    assert!(column(&header, &episodes, "length")
        .iter()
        .all(|&l| l == 25.0));
    for env in 0..4 {
        let ends: Vec<f64> = episodes
            .iter()
            .filter(|r| r[0] == env.to_string())
            .map(|r| r[2].parse().unwrap())
            .collect();
        assert_eq!(
            ends,
            (1..=16).map(|k| (25 * k) as f64).collect::<Vec<_>>(),
            "instance {env}"
        );
    }

    // The arbiter ran one round per instance and step, one slot each, and windows cover the run.
    let (header, rows) = read_csv(&out.join("arbiter.csv"));
    assert_eq!(rows.len(), 8);
    assert_eq!(
        column(&header, &rows, "rounds").iter().sum::<f64>(),
        4.0 * 400.0
    );
    assert_eq!(
        column(&header, &rows, "slots_used").iter().sum::<f64>(),
        4.0 * 400.0
    );
    assert_eq!(column(&header, &rows, "step_to").last(), Some(&400.0));
    let arbiter = read_toml(&out.join("arbiter_summary.toml"));
    // N = 3, L = 1: 9 priority bits + one 17-byte frame per round against 3 × 17 bytes.
    assert_eq!(arbiter["bytes_per_round"].as_float(), Some(18.125));
    let saving = arbiter["saving_vs_full"].as_float().unwrap();
    assert!((saving - (1.0 - 18.125 / 51.0)).abs() < 1e-9);

    // Each frame reaches the 2 others with p = 0.8 after a 0.8 priority round, about
    // 1600 × 0.8 × 2/3 ≈ 850 per agent; the seed fixes every draw, so exactly these.
    for (agent, expected) in [(0, 803), (1, 776), (2, 867)] {
        let s = read_toml(&out.join(format!("agent-{agent}_summary.toml")));
        let received = s["frames_received"].as_integer().unwrap();
        assert_eq!(received, expected, "agent {agent}: frames received");
    }
    let (_, procs) = read_csv(&out.join("processes.csv"));
    assert_eq!(procs.len(), 5);
    assert!(procs.iter().all(|p| p[2] == "0"), "{procs:?}");
    // One start, from the beginning, naming this machine's CPU.
    let (header, starts) = read_csv(&out.join("starts.csv"));
    assert_eq!(starts.len(), 1, "{starts:?}");
    let cell = |name: &str| &starts[0][header.iter().position(|c| c == name).unwrap()];
    assert_eq!(cell("from_step"), "0");
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap();
    // x86 Linux names the model; where /proc/cpuinfo has no such line (some ARM
    // kernels), the row says "unknown".
    match cpuinfo
        .lines()
        .find_map(|l| l.strip_prefix("model name"))
        .map(|v| v.trim_start_matches([' ', '\t', ':']).to_string())
    {
        Some(name) => assert!(
            cell("cpu_model").starts_with(&format!("{name} (family ")),
            "cpu_model {:?}, /proc/cpuinfo says {name:?}",
            cell("cpu_model")
        ),
        None => assert_eq!(cell("cpu_model"), "unknown"),
    }
    assert_eq!(
        cell("cpus").parse::<usize>().ok(),
        std::thread::available_parallelism().ok().map(|n| n.get())
    );
    // The float code paths asked for: what this test's environment says (usually none).
    let asked: Vec<String> = ["MKL_CBWR", "ATEN_CPU_CAPABILITY"]
        .iter()
        .filter_map(|v| Some(format!("{v}={}", std::env::var(v).ok()?)))
        .collect();
    assert_eq!(cell("float_env"), &asked.join(" "));
    assert!(
        leftovers(&out).is_empty(),
        "left behind: {:?}",
        leftovers(&out)
    );
}

#[test]
fn round_robin_baseline_runs_without_priority_frames() {
    let out = run_dir("round-robin");
    // With MKL's compatible branch asked for (README: runs across machines), which
    // starts.csv records.
    let child = deploy_command(
        &root().join("launch/configs/formation-8-roundrobin.toml"),
        &out,
        &["steps=100", "n_envs=2", "policy.kind=\"heuristic\""],
    )
    .env("MKL_CBWR", "COMPATIBLE")
    .env_remove("ATEN_CPU_CAPABILITY")
    .stdout(std::process::Stdio::piped())
    .stderr(std::process::Stdio::piped())
    .spawn()
    .unwrap();
    let o = wait_for_end(child, &out, Duration::from_secs(60));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (header, starts) = read_csv(&out.join("starts.csv"));
    let float_env = header.iter().position(|c| c == "float_env").unwrap();
    assert_eq!(starts[0][float_env], "MKL_CBWR=COMPATIBLE");
    let a = read_toml(&out.join("arbiter_summary.toml"));
    assert_eq!(a["priority_sent"].as_integer(), Some(0));
    assert_eq!(
        a["obs_sent"].as_integer(),
        Some(2 * 100 * 2),
        "L1 = 2 slots every round"
    );
    // 2 frames of 17 bytes against 8.
    assert!((a["saving_vs_full"].as_float().unwrap() - 0.75).abs() < 1e-9);
}

#[test]
fn invalid_configs_are_rejected_up_front_with_the_reason() {
    let out = run_dir("invalid");
    for (sets, reason) in [
        (vec!["slots=3"], "slots = 3"),
        (vec!["network.p_loss=1.5"], "network.p_loss = 1.5"),
        (vec!["n_agents=17"], "supported maximum"),
        (vec!["env=\"hockey\""], "unknown variant `hockey`"),
        (vec!["network.delay=0"], "network.delay = 0"),
    ] {
        let o = deploy(&smoke_config(), &out, &sets, Duration::from_secs(20));
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{sets:?}: {stderr}");
        assert!(
            stderr.contains(reason),
            "{sets:?}: expected {reason:?} in {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    let o = deploy(
        &root().join("launch/configs/no-such.toml"),
        &out,
        &[],
        Duration::from_secs(20),
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("config file not found"));
}

/// One deployment per run folder: a second `deploy.sh` into a running one's folder is
/// refused before it touches any file there, naming the holder; Ctrl-C of the first
/// stops everything with 130.
#[test]
fn a_second_deployment_into_a_running_folder_is_refused() {
    use std::process::Stdio;
    use std::time::Instant;
    let out = run_dir("folder-lock");
    let mut first = deploy_command(&smoke_config(), &out, &["steps=1000000"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while pids(&out).len() < 5 {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the first never started"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // iceoryx2's node-counter segment of this deployment is owner-only (iceoryx2 creates
    // it rw-rw-rw-), checked once the run steps (every process has made its node).
    let mgmt_mode = || -> Result<u32, String> {
        use std::os::unix::fs::PermissionsExt;
        let prefix = protocol::services::deployment_prefix(&out);
        let mgmt: Vec<_> = std::fs::read_dir("/dev/shm")
            .unwrap()
            .flatten()
            .filter(|e| {
                let n = e.file_name().to_string_lossy().to_string();
                n.starts_with(&prefix) && n.ends_with(".global_mgmt")
            })
            .collect();
        match mgmt.as_slice() {
            [one] => Ok(one.metadata().unwrap().permissions().mode() & 0o777),
            _ => Err(format!(
                "{} global_mgmt files of this deployment",
                mgmt.len()
            )),
        }
    };
    wait_until_stepping(&mut first, &out, Duration::from_secs(60));
    match mgmt_mode() {
        Ok(0o600) => {}
        other => {
            stop_deployment(&mut first, &out);
            panic!("global_mgmt: {other:?}, expected mode 600");
        }
    }
    let config_before = std::fs::read_to_string(out.join("config.toml")).unwrap();
    let second = deploy_command(&smoke_config(), &out, &["steps=10", "seed=99"])
        .output_within(COMMAND_LIMIT);
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!("in use by pid {}", first.id())),
        "{stderr}"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("config.toml")).unwrap(),
        config_before,
        "the running deployment's config is untouched"
    );
    // Nor can a --resume take the folder while it runs.
    let resume = std::process::Command::new(root().join("launch/deploy.sh"))
        .arg("--resume")
        .arg(&out)
        .env("PDC_BIN_DIR", bin_dir())
        .output_within(COMMAND_LIMIT);
    let stderr = String::from_utf8_lossy(&resume.stderr);
    assert_eq!(resume.status.code(), Some(2), "--resume: {stderr}");
    assert!(
        stderr.contains(&format!("in use by pid {}", first.id())),
        "--resume: {stderr}"
    );
    std::process::Command::new("kill")
        .args(["-INT", &first.id().to_string()])
        .status()
        .unwrap();
    let start = Instant::now();
    let status = loop {
        if let Some(s) = first.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "SIGINT did not stop it"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(status.code(), Some(130));
    assert!(pids(&out).iter().all(|(_, p)| !alive(*p)));
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
}

/// The README's first command: `launch/run.sh` trains the default deployment (Formation
/// N = 3, learning), prints the world's, the arbiter's and the learning summaries and
/// says where its outputs are; and a config path and `--set` pass through. (Prebuilt
/// binaries: the test harness holds cargo's lock, so run.sh's own build is not run here.)
#[test]
fn run_sh_trains_the_default_deployment_and_says_where_its_outputs_are() {
    let out = run_dir("run-sh");
    let o = std::process::Command::new(root().join("launch/run.sh"))
        .args(["--out", out.to_str().unwrap(), "--set", "steps=1000"])
        .env("PDC_BIN_DIR", bin_dir())
        .output_within(COMMAND_LIMIT);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "run.sh failed: {stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let config = read_toml(&out.join("config.toml"));
    assert_eq!(config["env"].as_str(), Some("formation"));
    assert_eq!(config["policy"]["kind"].as_str(), Some("learned"));
    assert_eq!(config["steps"].as_integer(), Some(1000));
    for part in [
        "== world",
        "== arbiter",
        "== learning",
        "mean_episode_return",
    ] {
        assert!(stdout.contains(part), "no {part:?} in: {stdout}");
    }
    assert!(
        stdout.contains(&format!("== outputs in {}", out.display())),
        "{stdout}"
    );
    // 1 000 steps at 100 steps per rollout: an update starts each rollout after the
    // first, at steps 100, 200, ..., 900 (the tenth rollout ends with the run).
    let (_, updates) = read_csv(&out.join("metrics-agent-0.csv"));
    assert_eq!(updates.len(), 9);
}
