use super::*;

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn temp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pdc-exp-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

const CONFIG: &str = "env = \"coverage\"\nn_agents = 3\nn_envs = 2\nsteps = 400\nmethod = \"priority\"\nslots = 1\n[policy]\nkind = \"learned\"\n";

#[test]
fn a_grid_is_configs_times_seeds_with_overrides_in_order() {
    let d = temp("grid");
    write(&d, "a.toml", CONFIG);
    write(&d, "b.toml", &CONFIG.replace("priority", "round_robin"));
    let exp = write(
        &d,
        "e.toml",
        "name = \"t\"\nconfigs = [\"a.toml\", \"b.toml\"]\nseeds = [1, 2]\nlearning = \"paper\"\nset = [\"steps=800\"]\n",
    );
    let e = load(&exp, &d.join("runs"), &["network.p_loss=0.4".into()]).unwrap();
    let names: Vec<&str> = e.runs.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(names, ["a-s1", "a-s2", "b-s1", "b-s2"]);
    let r = &e.runs[3];
    assert_eq!(r.config.seed, 2);
    assert_eq!(r.config.steps, 800);
    assert_eq!(
        (r.config.learn.hidden, r.config.learn.recurrent),
        (64, true),
        "the paper code's learner"
    );
    assert_eq!(r.config.network.p_loss, 0.4);
    assert_eq!(r.dir, d.join("runs/t/b-s2"));
    assert_eq!(r.env_steps(), 1600);
    assert_eq!(r.overrides.last().unwrap(), "seed=2");
    let first = write(
        &d,
        "f.toml",
        "name = \"f\"\nconfigs = [\"a.toml\"]\nseeds = [1]\nlearning = \"paper-256\"\n",
    );
    let f = load(&first, &d.join("runs"), &[]).unwrap();
    let l = &f.runs[0].config.learn;
    assert_eq!((l.hidden, l.recurrent), (256, false), "the first reading");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn bad_experiments_are_refused_with_a_reason() {
    let d = temp("bad");
    write(&d, "a.toml", CONFIG);
    let cases = [
        (
            "name = \"a b\"\nconfigs = [\"a.toml\"]\nseeds = [1]\n",
            "name",
        ),
        ("name = \"t\"\nconfigs = []\nseeds = [1]\n", "at least one"),
        (
            "name = \"t\"\nconfigs = [\"a.toml\"]\nseeds = [1, 1]\n",
            "twice",
        ),
        (
            "name = \"t\"\nconfigs = [\"nope.toml\"]\nseeds = [1]\n",
            "nope.toml",
        ),
        (
            "name = \"t\"\nconfigs = [\"a.toml\"]\nseeds = [1]\nlearning = \"x\"\n",
            "`paper`",
        ),
        (
            "name = \"t\"\nconfigs = [\"a.toml\"]\nseeds = [1]\nset = [\"slots=3\"]\n",
            "slots",
        ),
    ];
    for (text, needle) in cases {
        let exp = write(&d, "e.toml", text);
        let err = load(&exp, &d, &[]).unwrap_err().to_string();
        assert!(err.contains(needle), "{text}: {err}");
    }
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn state_is_read_from_the_folder() {
    let d = temp("state");
    write(&d, "a.toml", CONFIG);
    let exp = write(
        &d,
        "e.toml",
        "name = \"t\"\nconfigs = [\"a.toml\"]\nseeds = [1]\n",
    );
    let e = load(&exp, &d.join("runs"), &[]).unwrap();
    let run = &e.runs[0];
    assert_eq!(state(run).unwrap(), RunState::Fresh);
    crate::prepare::prepare(&run.config_path, &run.dir, &run.overrides).unwrap();
    assert_eq!(state(run).unwrap(), RunState::Fresh, "no checkpoint yet");
    let ck = run.dir.join("checkpoints");
    std::fs::create_dir_all(&ck).unwrap();
    for role in ["world", "arbiter", "agent-0", "agent-1", "agent-2"] {
        std::fs::write(ck.join(format!("{role}-{:012}.ckpt", 200)), b"x").unwrap();
    }
    std::fs::write(ck.join(format!("world-{:012}.ckpt", 300)), b"x").unwrap();
    assert_eq!(state(run).unwrap(), RunState::Resumable(200));
    assert_eq!(deploy_args(run, &RunState::Resumable(200))[0], "--resume");
    write(
        &run.dir,
        "metrics-agent-0.csv.partial",
        "update,steps,env_steps\n1,100,200\n2,200,400\n",
    );
    assert_eq!(env_steps_done(run, &RunState::Resumable(200)), 400);
    assert!(!is_finished(&run.dir));
    for f in summary_files(3) {
        write(&run.dir, &f, "");
    }
    assert_eq!(state(run).unwrap(), RunState::Finished);
    assert!(
        is_finished(&run.dir) && !is_finished(&d),
        "from the folder alone"
    );
    assert_eq!(env_steps_done(run, &RunState::Finished), 800);

    // Another experiment file of the same name (a seed added) shares the folder: its
    // finished run is listed, its unfinished one and the logs folder are not.
    let more = write(
        &d,
        "e45.toml",
        "name = \"t\"\nconfigs = [\"a.toml\"]\nseeds = [4, 5]\n",
    );
    let m = load(&more, &d.join("runs"), &[]).unwrap();
    for r in &m.runs {
        crate::prepare::prepare(&r.config_path, &r.dir, &r.overrides).unwrap();
    }
    std::fs::create_dir_all(e.dir.join("logs")).unwrap();
    for f in summary_files(3) {
        write(&m.runs[1].dir, &f, "");
    }
    assert_eq!(
        finished_runs(&e).unwrap(),
        [run.dir.clone(), m.runs[1].dir.clone()]
    );
    assert_eq!(finished_runs(&m).unwrap(), finished_runs(&e).unwrap());

    // The experiment changed under the folder: refused, naming the difference.
    let changed = load(&exp, &d.join("runs"), &["steps=500".into()]).unwrap();
    let err = state(&changed.runs[0]).unwrap_err().to_string();
    assert!(
        err.contains("another config") && err.contains("steps"),
        "{err}"
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn slurm_scripts_group_runs_by_cpus_and_resume_through_the_runner() {
    let d = temp("slurm");
    write(&d, "a.toml", CONFIG);
    write(
        &d,
        "b.toml",
        &CONFIG.replace("n_agents = 3", "n_agents = 4"),
    );
    let exp = write(
        &d,
        "e.toml",
        "name = \"t\"\nconfigs = [\"a.toml\", \"b.toml\"]\nseeds = [1, 2]\n",
    );
    let e = load(&exp, &d.join("runs"), &[]).unwrap();
    let scripts = slurm_scripts(&e, &exp, Path::new("/repo"), Path::new("/runs"), &[]);
    assert_eq!(scripts.len(), 2);
    let (name, body) = &scripts[0];
    assert_eq!(name, "slurm-5cpu.sh");
    assert!(body.contains("#SBATCH --array=0,1\n"), "{body}");
    assert!(body.contains("#SBATCH --cpus-per-task=5\n"));
    assert!(body.contains("#SBATCH --requeue"));
    assert!(
        body.contains("cd /repo\nexport PDC_RUNS_ROOT=/runs\n"),
        "{body}"
    );
    assert!(body.contains("--task \"$SLURM_ARRAY_TASK_ID\""));
    assert!(scripts[1].1.contains("#SBATCH --array=2,3\n"));

    // submit.sh submits each array, then the command after them, dependent on all.
    let paths = [
        PathBuf::from("/runs/t/slurm-5cpu.sh"),
        PathBuf::from("/runs/t/slurm-6cpu.sh"),
    ];
    let submit = submit_script(&e, &paths, Some("echo done"));
    assert!(submit.contains("ids+=($(sbatch --parsable '/runs/t/slurm-5cpu.sh'))\n"));
    assert!(submit.contains("ids+=($(sbatch --parsable '/runs/t/slurm-6cpu.sh'))\n"));
    assert!(
        submit.contains("sbatch --dependency=afterok:$deps ")
            && submit.ends_with("--wrap \"echo done\"\n"),
        "{submit}"
    );
    let alone = submit_script(&e, &paths, None);
    assert!(!alone.contains("--dependency"), "{alone}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn progress_line_reads_like_a_sentence() {
    let l = progress_line("f4", 3, 2, 24, 12_300_000, 240_000_000, 9_800.0);
    assert_eq!(
        l,
        "experiment f4: 3/24 runs done, 2 running, 12.30M/240.00M env steps, 9800 env steps/s, about 6.5 h left"
    );
    assert_eq!(human_duration(42.0), "42 s");
    assert_eq!(human_duration(601.0), "11 min");
}

/// Every experiment file the project ships loads: its configs exist, its overrides and
/// its learning set are valid for each of them.
#[test]
fn every_shipped_experiment_file_loads() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments");
    let root = temp("shipped");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let e = load(&path, &root, &[]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(!e.runs.is_empty(), "{}", path.display());
            n += 1;
        }
    }
    assert!(n >= 20, "{n} experiment files");
}
