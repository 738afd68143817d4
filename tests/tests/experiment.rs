//! The experiment runner through real deployments: a grid of runs, J at a time; a
//! runner killed with SIGKILL takes its deployments down with it, and a restart resumes
//! every run to exactly the files of an uninterrupted experiment.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use tests::*;

/// Two seeds of a tiny learning deployment, checkpoints every 2 updates of 50 steps.
fn experiment_file(dir: &Path) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join("tiny.toml");
    let text = format!(
        "name = \"tiny\"\nconfigs = [{:?}]\nseeds = [3, 4]\nset = [\n{}]\n",
        smoke_config().display().to_string(),
        [
            "policy.kind=\"learned\"",
            "n_envs=4",
            "steps=1000",
            "learn.hidden=16",
            "learn.rollout_steps=50",
            "learn.epochs=2",
            "learn.minibatches=2",
            "learn.checkpoint_every=2",
        ]
        .iter()
        .map(|s| format!("  {s:?},\n"))
        .collect::<String>()
    );
    std::fs::write(&path, text).unwrap();
    path
}

fn runner(exp: &Path, runs_root: &Path, extra: &[&str]) -> Command {
    let mut cmd = Command::new(root().join("launch/experiment.sh"));
    cmd.arg(exp)
        .args(["--jobs", "2", "--progress-every", "1"])
        .args(extra)
        .env("PDC_BIN_DIR", bin_dir())
        .env("PDC_RUNS_ROOT", runs_root);
    cmd
}

fn finish(mut child: Child, timeout: Duration) -> Output {
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > timeout {
            let _ = child.kill();
            panic!("the experiment did not finish within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}

/// Runs an experiment to its end (bounded), its output captured.
fn run_to_end(mut cmd: Command) -> Output {
    let child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    finish(child, Duration::from_secs(400))
}

/// Whether every process of the run in `dir` has a checkpoint at one common step.
fn has_common_checkpoint(dir: &Path) -> bool {
    newest_common_checkpoint(dir).is_some()
}

#[test]
fn a_killed_experiment_resumes_to_the_uninterrupted_files() {
    let base = run_dir("experiment");
    let exp = experiment_file(&base);

    let whole_root = base.join("whole");
    let o = run_to_end(runner(&exp, &whole_root, &[]));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(stderr.contains("2/2 runs finished"), "{stderr}");
    assert!(
        stderr.contains("experiment tiny: 0/2 runs done, 2 running"),
        "one progress line: {stderr}"
    );

    // Again: nothing to do.
    let again = runner(&exp, &whole_root, &[]).output_within(COMMAND_LIMIT);
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(again.status.success(), "{stderr}");
    assert!(
        stderr.contains("2 run(s) already finished, skipped"),
        "{stderr}"
    );

    // The same experiment, its runner killed with SIGKILL once both runs checkpointed.
    let cut_root = base.join("cut");
    let runs: Vec<PathBuf> = ["smoke-s3", "smoke-s4"]
        .iter()
        .map(|r| cut_root.join("tiny").join(r))
        .collect();
    let mut child = runner(&exp, &cut_root, &[])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while !runs.iter().all(|r| has_common_checkpoint(r)) {
        assert!(start.elapsed() < Duration::from_secs(200), "no checkpoints");
        assert!(child.try_wait().unwrap().is_none(), "ended before the cut");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    // Its deployments notice (the death signal reaches deploy.sh, which stops them).
    let killed = Instant::now();
    for r in &runs {
        while pids(r).iter().any(|(_, p)| alive(*p)) {
            assert!(
                killed.elapsed() < Duration::from_secs(20),
                "{}: processes outlived their runner: {:?}",
                r.display(),
                pids(r)
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        assert!(!r.join("world_summary.toml").exists(), "cut before the end");
    }
    let o = run_to_end(runner(&exp, &cut_root, &[]));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert_eq!(stderr.matches("resumed from step").count(), 2, "{stderr}");

    for run in ["smoke-s3", "smoke-s4"] {
        let a = whole_root.join("tiny").join(run);
        let b = cut_root.join("tiny").join(run);
        for file in ["episodes.csv", "arbiter.csv"] {
            assert_eq!(
                read_csv(&a.join(file)),
                read_csv(&b.join(file)),
                "{run} {file}"
            );
        }
        for agent in 0..3 {
            let file = format!("metrics-agent-{agent}.csv");
            let (ha, ra) = read_csv(&a.join(&file));
            let (hb, rb) = read_csv(&b.join(&file));
            assert_eq!(ha, hb);
            assert_eq!(ra.len(), 1000 / 50 - 1);
            assert_eq!(
                without_timing(ra),
                without_timing(rb),
                "{run} agent {agent}"
            );
        }
        // starts.csv: the uninterrupted run started once, the cut one twice, its second
        // start from the step the runner said it resumed from.
        let (_, whole_starts) = read_csv(&a.join("starts.csv"));
        assert_eq!(whole_starts.len(), 1, "{run}: {whole_starts:?}");
        let (header, cut_starts) = read_csv(&b.join("starts.csv"));
        let from = header.iter().position(|c| c == "from_step").unwrap();
        assert_eq!(cut_starts.len(), 2, "{run}: {cut_starts:?}");
        assert_eq!(cut_starts[0][from], "0");
        let resumed = &cut_starts[1][from];
        assert!(
            resumed != "0" && stderr.contains(&format!("resumed from step {resumed} of")),
            "{run}: second start from {resumed}: {stderr}"
        );
        assert!(leftovers(&b).is_empty());
    }
    // Two seeds, two different runs.
    assert_ne!(
        read_csv(&whole_root.join("tiny/smoke-s3/episodes.csv")),
        read_csv(&whole_root.join("tiny/smoke-s4/episodes.csv"))
    );
}

#[test]
fn a_second_runner_of_the_same_experiment_is_refused() {
    let base = run_dir("experiment-lock");
    let exp = experiment_file(&base);
    let root = base.join("runs");
    let first = runner(&exp, &root, &[])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let lock = root.join("tiny/.runner.lock");
    let start = Instant::now();
    while std::fs::read_to_string(&lock)
        .unwrap_or_default()
        .is_empty()
    {
        assert!(start.elapsed() < Duration::from_secs(30));
        std::thread::sleep(Duration::from_millis(20));
    }
    let second = runner(&exp, &root, &[]).output_within(COMMAND_LIMIT);
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!("in use by another runner (pid {})", first.id())),
        "{stderr}"
    );
    // Ctrl-C of the first: it stops its deployments and exits 130.
    send_sigint(first.id());
    let o = finish(first, Duration::from_secs(60));
    assert_eq!(o.status.code(), Some(130));
    for run in ["smoke-s3", "smoke-s4"] {
        let dir = root.join("tiny").join(run);
        assert!(pids(&dir).iter().all(|(_, p)| !alive(*p)), "{run}");
    }
}

fn send_sigint(pid: u32) {
    Command::new("kill")
        .args(["-INT", &pid.to_string()])
        .status()
        .unwrap();
}

#[test]
fn list_shows_each_runs_state_and_slurm_writes_one_task_per_run() {
    let base = run_dir("experiment-list");
    let exp = experiment_file(&base);
    let root = base.join("runs");
    let o = runner(&exp, &root, &["--list"]).output_within(COMMAND_LIMIT);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success());
    assert!(
        stdout.contains("smoke-s3: Fresh, 0/4000 env steps"),
        "{stdout}"
    );
    let o = runner(&exp, &root, &["--slurm"]).output_within(COMMAND_LIMIT);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let script_path = root.join("tiny/slurm-5cpu.sh");
    let script = std::fs::read_to_string(&script_path).unwrap();
    assert!(script.contains("#SBATCH --array=0,1\n"), "{script}");
    // The task body, run here as Slurm would run array tasks 0 and 1 (twice for task 0:
    // a requeued task whose run already finished skips it).
    for task in ["0", "1", "0"] {
        let o = Command::new("bash")
            .arg(&script_path)
            .env("SLURM_ARRAY_TASK_ID", task)
            .env("PDC_BIN_DIR", bin_dir())
            .output_within(COMMAND_LIMIT);
        assert!(
            o.status.success(),
            "task {task}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    for run in ["smoke-s3", "smoke-s4"] {
        assert!(
            root.join("tiny")
                .join(run)
                .join("world_summary.toml")
                .exists(),
            "{run}"
        );
    }
    let o = runner(&exp, &root, &["--list"]).output_within(COMMAND_LIMIT);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("smoke-s3: Finished, 4000/4000"), "{stdout}");
}

/// `launch/reproduce.sh --slurm` writes one job array per CPU count and a `submit.sh`
/// that submits them and then the report job, dependent on all of them. Run here with a
/// stand-in `sbatch` on PATH that records its arguments and answers job ids 101, 102, …
#[test]
fn reproduce_for_slurm_submits_every_array_then_a_dependent_report() {
    let dir = run_dir("reproduce-slurm");
    std::fs::create_dir_all(dir.join("bin")).unwrap();
    let log = dir.join("sbatch.log");
    let fake = dir.join("bin/sbatch");
    std::fs::write(
        &fake,
        format!(
            "#!/usr/bin/env bash\necho \"$@\" >> {log:?}\nn=$(wc -l < {log:?})\necho $((100 + n))\n"
        ),
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();

    let reproduce = |args: &[&str]| {
        Command::new(root().join("launch/reproduce.sh"))
            .args(args)
            .env("PDC_BIN_DIR", bin_dir())
            .env("PDC_RUNS_ROOT", dir.join("runs"))
            .env("PDC_RESULTS", dir.join("results"))
            .output_within(COMMAND_LIMIT)
    };
    let o = reproduce(&["--budget", "full", "--slurm"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let runs = dir.join("runs/figure4");
    // Coverage/Multiwalker-3 (5 CPUs), Multiwalker-6 (8), Formation-8 (10).
    for cpus in [5, 8, 10] {
        assert!(runs.join(format!("slurm-{cpus}cpu.sh")).exists(), "{cpus}");
    }
    let path = std::env::var("PATH").unwrap();
    let o = Command::new(runs.join("submit.sh"))
        .env("PATH", format!("{}:{path}", dir.join("bin").display()))
        .output_within(COMMAND_LIMIT);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let calls = std::fs::read_to_string(&log).unwrap();
    let calls: Vec<&str> = calls.lines().collect();
    assert_eq!(calls.len(), 4, "{calls:?}");
    assert!(calls[..3].iter().all(|c| c.starts_with("--parsable ")));
    let report = calls[3];
    assert!(
        report.contains("--dependency=afterok:101:102:103"),
        "{report}"
    );
    assert!(
        report.contains("launch/reproduce.sh --experiment '")
            && report.contains("launch/experiments/figure4.toml' --episodes 28 --report"),
        "{report}"
    );
    assert!(report.contains(&format!("PDC_RUNS_ROOT='{}'", dir.join("runs").display())));

    // Bad arguments are refused before anything runs.
    let o = reproduce(&["--budget", "huge"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--budget must be short or full"));
}

/// `pdc-plots` on a tiny real experiment (one setting, both methods, two seeds):
/// `figure4`, `bandwidth` and `finals` write their files, and the finals' paper
/// quantity is the runs' own metrics read by hand (375 × the mean step reward of the
/// last tenth of agent 0's updates).
#[test]
fn pdc_plots_reads_a_tiny_experiment_as_its_runs_wrote_it() {
    let base = run_dir("experiment-plots");
    std::fs::create_dir_all(&base).unwrap();
    let smoke = std::fs::read_to_string(smoke_config()).unwrap();
    for (name, method) in [
        ("tiny-priority", "priority"),
        ("tiny-roundrobin", "round_robin"),
    ] {
        let text = smoke.replace("method = \"priority\"", &format!("method = \"{method}\""));
        std::fs::write(base.join(format!("{name}.toml")), text).unwrap();
    }
    let exp = base.join("plots.toml");
    let sets = [
        "policy.kind=\"learned\"",
        "n_envs=4",
        "steps=1000",
        "learn.hidden=16",
        "learn.rollout_steps=50",
        "learn.epochs=2",
        "learn.minibatches=2",
    ];
    std::fs::write(
        &exp,
        format!(
            "name = \"plots\"\nconfigs = [\"tiny-priority.toml\", \"tiny-roundrobin.toml\"]\nseeds = [1, 2]\nset = {sets:?}\n"
        ),
    )
    .unwrap();
    let runs_root = base.join("runs");
    let o = run_to_end(runner(&exp, &runs_root, &[]));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let exp_dir = runs_root.join("plots");
    let out = base.join("results");
    // Figures need a font (launch/test.sh installs Debian's fonts-dejavu-core); without
    // one pdc-plots must say so.
    let font = std::env::var("PDC_FONT")
        .unwrap_or_else(|_| "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf".into());
    let has_font = Path::new(&font).exists();
    for args in [
        vec!["figure4", "--name", "tiny", "--bins", "5"],
        vec!["bandwidth"],
        vec!["finals"],
    ] {
        let o = Command::new(bin_dir().join("pdc-plots"))
            .args(&args)
            .arg(&exp_dir)
            .arg("--out")
            .arg(&out)
            .output_within(COMMAND_LIMIT);
        let stderr = String::from_utf8_lossy(&o.stderr);
        if args[0] == "figure4" && !has_font {
            eprintln!("no font at {font}: figure4 checked for its message only");
            assert!(!o.status.success() && stderr.contains("font"), "{stderr}");
            continue;
        }
        assert!(o.status.success(), "pdc-plots {args:?}: {stderr}");
    }
    let mut files = vec!["bandwidth.csv", "finals.csv", "paired.csv"];
    if has_font {
        files.extend(["tiny.csv", "tiny.svg"]);
    }
    for file in files {
        assert!(out.join(file).exists(), "{file} written");
    }
    let (header, rows) = read_csv(&out.join("finals.csv"));
    assert_eq!(rows.len(), 4, "{rows:?}");
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    for row in &rows {
        let run = format!("tiny-{}-s{}", row[col("method")], row[col("seed")]);
        let (mh, mrows) = read_csv(&exp_dir.join(&run).join("metrics-agent-0.csv"));
        let rewards = column(&mh, &mrows, "step_reward");
        let k = (rewards.len() as f64 * 0.1).ceil() as usize;
        let by_hand = 375.0 * rewards[rewards.len() - k..].iter().sum::<f64>() / k as f64;
        let written: f64 = row[col("paper")].parse().unwrap();
        assert!(
            (written - by_hand).abs() < 1e-3,
            "{run}: {written} vs {by_hand}"
        );
    }
    let (_, paired) = read_csv(&out.join("paired.csv"));
    assert_eq!(paired.len(), 3, "two seeds and their mean: {paired:?}");
    if !has_font {
        return;
    }

    // A run whose folder is lost (another machine, a runs root that did not survive) is
    // drawn from the per-seed curves of the earlier output with `--keep`, and only then.
    let (_, kept_runs) = read_csv(&out.join("tiny-runs.csv"));
    assert_eq!(kept_runs.len(), 4, "{kept_runs:?}");
    assert!(out.join("tiny-seeds.csv").exists());
    std::fs::rename(exp_dir.join("tiny-priority-s2"), base.join("lost")).unwrap();
    let priority_seeds = |keep: bool| -> Vec<String> {
        let again = base.join(format!("again-{keep}"));
        let mut cmd = Command::new(bin_dir().join("pdc-plots"));
        cmd.args(["figure4", "--name", "tiny", "--bins", "5"])
            .arg(&exp_dir)
            .arg("--out")
            .arg(&again);
        if keep {
            cmd.arg("--keep").arg(&out);
        }
        let o = cmd.output_within(COMMAND_LIMIT);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let (header, rows) = read_csv(&again.join("tiny.csv"));
        let col = |name: &str| header.iter().position(|h| h == name).unwrap();
        rows.iter()
            .filter(|r| r[col("method")] == "priority" && r[col("quantity")] == "paper")
            .map(|r| r[col("seeds")].clone())
            .collect()
    };
    let without = priority_seeds(false);
    assert!(
        !without.is_empty() && without.iter().all(|n| n == "1"),
        "{without:?}"
    );
    let with = priority_seeds(true);
    assert!(
        !with.is_empty() && with.iter().all(|n| n == "2"),
        "{with:?}"
    );
    // The bandwidth table counts the lost run from the earlier finals.csv, and only then.
    for (keep, seeds) in [(false, "1"), (true, "2")] {
        let again = base.join(format!("bandwidth-{keep}"));
        let mut cmd = Command::new(bin_dir().join("pdc-plots"));
        cmd.arg("bandwidth").arg(&exp_dir).arg("--out").arg(&again);
        if keep {
            cmd.arg("--keep").arg(out.join("finals.csv"));
        }
        let o = cmd.output_within(COMMAND_LIMIT);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let (header, rows) = read_csv(&again.join("bandwidth.csv"));
        let col = |name: &str| header.iter().position(|h| h == name).unwrap();
        let priority: Vec<&Vec<String>> = rows
            .iter()
            .filter(|r| r[col("method")] == "priority")
            .collect();
        assert_eq!(priority.len(), 1, "{rows:?}");
        assert_eq!(priority[0][col("seeds")], seeds, "keep {keep}: {rows:?}");
    }
    // With every folder lost, full communication (and so the saving) comes from the
    // bandwidth.csv beside the kept finals, as the folders had it.
    let full_bits = |dir: &Path| -> Vec<String> {
        let (header, rows) = read_csv(&dir.join("bandwidth.csv"));
        let col = header
            .iter()
            .position(|h| h == "full_bits_per_round")
            .unwrap();
        rows.iter().map(|r| r[col].clone()).collect()
    };
    let nothing_here = base.join("no-folders");
    std::fs::create_dir_all(&nothing_here).unwrap();
    let again = base.join("bandwidth-all-lost");
    let o = Command::new(bin_dir().join("pdc-plots"))
        .arg("bandwidth")
        .arg(&nothing_here)
        .arg("--out")
        .arg(&again)
        .arg("--keep")
        .arg(out.join("finals.csv"))
        .output_within(COMMAND_LIMIT);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (earlier, kept) = (full_bits(&out), full_bits(&again));
    assert!(
        earlier.len() == 2 && earlier.iter().all(|b| b.parse::<f64>().unwrap() > 0.0),
        "{earlier:?}"
    );
    assert_eq!(kept, earlier);
    // With --finished-only, a run that has not finished (no arbiter summary yet) is in
    // neither file, and its seed is not paired; the kept, finished run still is.
    std::fs::rename(
        exp_dir.join("tiny-roundrobin-s1/arbiter_summary.toml"),
        base.join("summary-away.toml"),
    )
    .unwrap();
    let again = base.join("finished-only");
    let o = Command::new(bin_dir().join("pdc-plots"))
        .arg("finals")
        .arg(&exp_dir)
        .arg("--out")
        .arg(&again)
        .arg("--keep")
        .arg(out.join("finals.csv"))
        .arg("--finished-only")
        .output_within(COMMAND_LIMIT);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (header, rows) = read_csv(&again.join("finals.csv"));
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let mut runs: Vec<String> = rows
        .iter()
        .map(|r| format!("{}-s{}", r[col("method")], r[col("seed")]))
        .collect();
    runs.sort();
    assert_eq!(
        runs,
        ["priority-s1", "priority-s2", "roundrobin-s2"],
        "{rows:?}"
    );
    let (header, paired) = read_csv(&again.join("paired.csv"));
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    assert!(
        paired.iter().all(|r| r[col("seed")] != "1"),
        "seed 1 is unpaired: {paired:?}"
    );
    assert!(paired.iter().any(|r| r[col("seed")] == "2"), "{paired:?}");
}

/// Waits (bounded) until the run folder `run` has a common checkpoint at step `min_step`
/// or later, then stops `child` by SIGTERM, as a stretch of work or Slurm ends it, and
/// checks it exited 130. Returns the newest common checkpoint seen before the signal.
fn sigterm_past_checkpoint(mut child: Child, run: &Path, min_step: u64) -> u64 {
    let start = Instant::now();
    while newest_common_checkpoint(run).is_none_or(|s| s < min_step) {
        assert!(start.elapsed() < Duration::from_secs(200), "no checkpoints");
        assert!(
            child.try_wait().unwrap().is_none(),
            "ended before the SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let seen = newest_common_checkpoint(run).unwrap();
    assert!(Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap()
        .success());
    let o = finish(child, Duration::from_secs(60));
    assert_eq!(
        o.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    seen
}

/// `launch/reproduce.sh --experiment` on a tiny real grid (two settings, both methods,
/// two seeds): it trains every run, evaluates each, and writes Figure 4 (whose CSV is
/// the runs' own metrics), Figure 5 and the animation of the Multiwalker run, the
/// bandwidth table and the evaluations; the same command again on the same runs root,
/// and `--report`, then redraw from what is there without training or evaluating
/// anything again (issue 30's `reproduce.sh --budget full` rerun, at a tiny budget), and
/// `--report` evaluates and tables a seed that another experiment file of the same name
/// added to the folder, but not a run still under way.
#[test]
fn reproduce_trains_evaluates_and_draws_a_tiny_grid() {
    let base = run_dir("reproduce-tiny");
    std::fs::create_dir_all(&base).unwrap();
    let settings = ["coverage-3", "multiwalker-3"];
    let configs: Vec<String> = settings
        .iter()
        .flat_map(|s| ["priority", "roundrobin"].map(|m| format!("{s}-{m}.toml")))
        .map(|f| root().join("launch/configs").join(f).display().to_string())
        .collect();
    let sets = [
        "policy.kind=\"learned\"",
        "n_envs=4",
        "steps=200",
        "learn.hidden=16",
        "learn.rollout_steps=50",
        "learn.epochs=2",
        "learn.minibatches=2",
    ];
    let exp = base.join("tiny-grid.toml");
    std::fs::write(
        &exp,
        format!("name = \"tiny-grid\"\nconfigs = {configs:?}\nseeds = [1, 2]\nset = {sets:?}\n"),
    )
    .unwrap();
    let (runs_root, results_root) = (base.join("runs"), base.join("results"));
    let reproduce = |args: &[&str]| {
        let child = Command::new(root().join("launch/reproduce.sh"))
            .args(["--experiment", exp.to_str().unwrap(), "--episodes", "2"])
            .args(args)
            .env("PDC_BIN_DIR", bin_dir())
            .env("PDC_RUNS_ROOT", &runs_root)
            .env("PDC_RESULTS", &results_root)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        finish(child, Duration::from_secs(600))
    };
    let o = reproduce(&["--jobs", "2"]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let (runs, results) = (runs_root.join("tiny-grid"), results_root.join("tiny-grid"));
    assert!(
        stderr.contains(&format!("runs in {}", runs.display())),
        "it says where the runs go: {stderr}"
    );
    let font = std::env::var("PDC_FONT")
        .unwrap_or_else(|_| "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf".into());
    assert!(
        Path::new(&font).exists(),
        "no font at {font}: launch/test.sh installs fonts-dejavu-core"
    );
    let mut files = vec![
        "figure4.csv".to_string(),
        "figure4.svg".into(),
        "bandwidth.csv".into(),
        "figure5-multiwalker-3.svg".into(),
        "animation-multiwalker-3.gif".into(),
    ];
    for s in settings {
        for m in ["priority", "roundrobin"] {
            for seed in [1, 2] {
                files.push(format!("eval-{s}-{m}-s{seed}.csv"));
            }
        }
    }
    let missing: Vec<&String> = files.iter().filter(|f| !results.join(f).exists()).collect();
    let have: Vec<_> = std::fs::read_dir(&results)
        .map(|d| d.flatten().map(|e| e.file_name()).collect())
        .unwrap_or_default();
    assert!(
        missing.is_empty(),
        "missing {missing:?}; there are {have:?}"
    );
    // Each evaluation has its two episodes.
    let (_, eval) = read_csv(&results.join("eval-multiwalker-3-priority-s1.csv"));
    assert_eq!(eval.len(), 2, "{eval:?}");

    // Figure 4's CSV against the runs' metrics, by hand: at 1 bin a curve is the mean
    // over seeds of each run's mean paper quantity (375 × step reward) over its updates.
    let plots = Command::new(bin_dir().join("pdc-plots"))
        .args([
            "figure4",
            runs.to_str().unwrap(),
            "--bins",
            "1",
            "--name",
            "one-bin",
        ])
        .arg("--out")
        .arg(&base)
        .output_within(COMMAND_LIMIT);
    assert!(
        plots.status.success(),
        "{}",
        String::from_utf8_lossy(&plots.stderr)
    );
    let (header, rows) = read_csv(&base.join("one-bin.csv"));
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let mut checked = 0;
    for row in rows.iter().filter(|r| r[col("quantity")] == "paper") {
        let (setting, method) = (&row[col("setting")], &row[col("method")]);
        let by_hand = [1, 2]
            .iter()
            .map(|seed| {
                let run = runs.join(format!("{setting}-{method}-s{seed}"));
                let run = if run.exists() {
                    run
                } else {
                    runs.join(format!("{setting}-{}-s{seed}", method.replace('_', "")))
                };
                let (h, r) = read_csv(&run.join("metrics-agent-0.csv"));
                let rewards = column(&h, &r, "step_reward");
                375.0 * rewards.iter().sum::<f64>() / rewards.len() as f64
            })
            .sum::<f64>()
            / 2.0;
        let written: f64 = row[col("mean")].parse().unwrap();
        assert!(
            (written - by_hand).abs() < 1e-3,
            "{setting} {method}: figure {written}, metrics {by_hand}"
        );
        assert_eq!(row[col("seeds")], "2");
        checked += 1;
    }
    assert_eq!(checked, 4, "two settings × two methods: {rows:?}");

    // The same command again on the same runs root (a later stretch of work, the grid
    // done) and then --report: neither trains nor evaluates again; both draw anew.
    let trained = |run: &str| {
        std::fs::metadata(runs.join(run).join("metrics-agent-0.csv"))
            .unwrap()
            .modified()
            .unwrap()
    };
    let watched = ["coverage-3-priority-s1", "multiwalker-3-roundrobin-s2"];
    let before = watched.map(trained);
    for args in [&["--jobs", "2"][..], &["--report"]] {
        std::fs::remove_file(results.join("figure4.csv")).unwrap();
        let o = reproduce(args);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{args:?}: {stderr}");
        assert!(!stderr.contains("evaluating"), "{args:?}: {stderr}");
        assert!(results.join("figure4.csv").exists(), "{args:?} drew");
        assert_eq!(before, watched.map(trained), "{args:?} trained nothing");
    }

    // A seed added to one setting by another experiment file of the same name shares the
    // folder: once it has run, --report evaluates it (and only it) and tables it.
    let more = base.join("tiny-grid-s3.toml");
    std::fs::write(
        &more,
        format!(
            "name = \"tiny-grid\"\nconfigs = {:?}\nseeds = [3]\nset = {sets:?}\n",
            &configs[..1]
        ),
    )
    .unwrap();
    let o = Command::new(root().join("launch/experiment.sh"))
        .arg(&more)
        .env("PDC_BIN_DIR", bin_dir())
        .env("PDC_RUNS_ROOT", &runs_root)
        .output_within(Duration::from_secs(300));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = reproduce(&["--report"]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert_eq!(stderr.matches("evaluating").count(), 1, "{stderr}");
    assert!(stderr.contains("coverage-3-priority-s3"), "{stderr}");
    assert!(results.join("eval-coverage-3-priority-s3.csv").exists());
    let (header, rows) = read_csv(&results.join("finals.csv"));
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    assert!(
        rows.iter().any(|r| r[col("seed")] == "3"),
        "seed 3 in the finals: {rows:?}"
    );

    // A run still under way (here stopped by SIGTERM past a checkpoint, as a stretch of
    // work ends) is not tabled: --report says so, exits 1, and the finals and paired
    // differences stay those of the finished runs.
    let longer: Vec<&str> = sets
        .iter()
        .map(|s| {
            if s.starts_with("steps=") {
                "steps=4000"
            } else {
                s
            }
        })
        .chain(["learn.checkpoint_every=1"])
        .collect();
    let under_way = base.join("tiny-grid-s4.toml");
    std::fs::write(
        &under_way,
        format!(
            "name = \"tiny-grid\"\nconfigs = {:?}\nseeds = [4]\nset = {longer:?}\n",
            &configs[..1]
        ),
    )
    .unwrap();
    let run4 = runs.join("coverage-3-priority-s4");
    let child = Command::new(root().join("launch/experiment.sh"))
        .arg(&under_way)
        .env("PDC_BIN_DIR", bin_dir())
        .env("PDC_RUNS_ROOT", &runs_root)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    sigterm_past_checkpoint(child, &run4, 0);
    let o = reproduce(&["--report"]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains(&format!("{} has not finished", run4.display())),
        "{stderr}"
    );
    assert!(!stderr.contains("evaluating"), "{stderr}");
    let (header, rows) = read_csv(&results.join("finals.csv"));
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let seeds: Vec<&str> = rows.iter().map(|r| r[col("seed")].as_str()).collect();
    assert!(
        !seeds.contains(&"4"),
        "the run under way is not tabled: {rows:?}"
    );
    assert!(seeds.contains(&"3"), "the finished runs are: {rows:?}");
}

/// A Slurm task preempted while its run is under way: Slurm sends the batch script
/// SIGTERM (`--signal=B:TERM`, and on preemption) and, with `--requeue`, runs the same
/// script again. Done here as Slurm does it, to the task script `--slurm` wrote: the
/// requeued task resumes from the newest common checkpoint there was at the SIGTERM,
/// losing at most one checkpoint interval (2 updates of 50 steps), and ends with the
/// files of a task that was never interrupted.
#[test]
fn a_slurm_task_preempted_mid_run_resumes_losing_at_most_one_checkpoint_interval() {
    let base = run_dir("experiment-preempt");
    let exp = experiment_file(&base);
    let task = |root: &Path| {
        let o = runner(&exp, root, &["--slurm"]).output_within(COMMAND_LIMIT);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let mut cmd = Command::new("bash");
        cmd.arg(root.join("tiny/slurm-5cpu.sh"))
            .env("SLURM_ARRAY_TASK_ID", "0")
            .env("PDC_BIN_DIR", bin_dir())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        cmd
    };
    let whole = base.join("whole");
    let o = finish(task(&whole).spawn().unwrap(), Duration::from_secs(300));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let cut = base.join("cut");
    let run = cut.join("tiny/smoke-s3");
    // Past its second common checkpoint, so that a checkpoint, not the start, is resumed.
    let seen = sigterm_past_checkpoint(task(&cut).spawn().unwrap(), &run, 200);
    assert!(
        !run.join("world_summary.toml").exists(),
        "stopped before the end"
    );
    // Where the world was when it was told to stop.
    let world = std::fs::read_to_string(run.join("logs/world.log")).unwrap();
    let reached: u64 = world
        .split("termination requested (SIGINT/SIGTERM) while ")
        .nth(1)
        .and_then(|rest| rest.split(" at step ").nth(1))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("the world's log names no step: {world}"));

    let o = finish(task(&cut).spawn().unwrap(), Duration::from_secs(300));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let from: u64 = stderr
        .split("resumed from step ")
        .nth(1)
        .and_then(|rest| rest.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("the requeued task did not resume: {stderr}"));
    assert!(
        from >= seen,
        "resumed from {from}, the newest checkpoint at the SIGTERM was {seen}"
    );
    assert!(
        reached >= from && reached - from <= 100,
        "reached step {reached}, resumed from {from}: more than one interval lost"
    );
    let a = whole.join("tiny/smoke-s3");
    for file in ["episodes.csv", "arbiter.csv"] {
        assert_eq!(read_csv(&a.join(file)), read_csv(&run.join(file)), "{file}");
    }
    for agent in 0..3 {
        let file = format!("metrics-agent-{agent}.csv");
        assert_eq!(
            without_timing(read_csv(&a.join(&file)).1),
            without_timing(read_csv(&run.join(&file)).1),
            "agent {agent}"
        );
    }
    assert!(leftovers(&run).is_empty(), "{:?}", leftovers(&run));
}
