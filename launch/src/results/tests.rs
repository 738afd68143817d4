use super::*;

#[test]
fn aggregation_aligns_runs_whose_updates_fall_at_different_steps() {
    // Seed a updates every 100 steps, seed b every 150; both are linear in x, b one
    // higher. Binned means of a linear function are the value at the bin's data.
    let a: Series = (1..=12).map(|k| (k as f64 * 100.0, k as f64)).collect();
    let b: Series = (1..=9)
        .map(|k| (k as f64 * 150.0, k as f64 * 1.5 + 1.0))
        .collect();
    let band = aggregate(&[a.clone(), b.clone()], 3);
    assert_eq!(band.x, vec![200.0, 600.0, 1000.0]);
    // Bin (0, 400]: a has 1..4 → 2.5; b has 150, 300 → (2.5 + 4)/2 = 3.25.
    assert!((band.mean[0] - (2.5 + 3.25) / 2.0).abs() < 1e-12);
    let sd = ((2.5f64 - 2.875).powi(2) * 2.0).sqrt();
    assert!((band.std[0] - sd).abs() < 1e-12, "{}", band.std[0]);
    // Bin (800, 1200]: a 9..12 → 10.5; b at 900, 1050, 1200 → 10, 11.5, 13 → 11.5.
    assert!((band.mean[2] - 11.0).abs() < 1e-12, "{}", band.mean[2]);
    assert_eq!(band.n, vec![2, 2, 2]);
    // The shorter run bounds the grid.
    let short: Series = vec![(100.0, 1.0), (300.0, 3.0)];
    let band = aggregate(&[a, short], 3);
    assert_eq!(band.x, vec![50.0, 150.0, 250.0]);
    // The short run has no update in (100, 200]: that bin takes a's value alone.
    assert_eq!(band.n, vec![2, 1, 2], "a bin without an update of a seed");
    assert_eq!(band.mean[1], 2.0);
    assert_eq!(band.std[1], 0.0);
}

#[test]
fn mean_std_is_over_the_finite_values_with_the_sample_std() {
    let (m, s, n) = mean_std(&[9.5, f64::NAN, 19.0]);
    assert!((m - 14.25).abs() < 1e-12);
    assert!((s - (2.0f64 * 4.75f64.powi(2)).sqrt()).abs() < 1e-12);
    assert_eq!(n, 2);
    assert_eq!(mean_std(&[3.0]), (3.0, 0.0, 1));
    let (m, _, n) = mean_std(&[f64::NAN]);
    assert!(m.is_nan() && n == 0);
}

#[test]
fn the_latest_evaluation_of_a_run_is_read() {
    let dir = std::env::temp_dir().join(format!("pdc-evalread-{}", std::process::id()));
    for (step, rows) in [(100, "0,5.0,1.0\n1,7.0,3.0\n"), (20, "0,-50.0,0.0\n")] {
        let d = dir.join(format!("eval-{step}"));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(
            d.join("eval.csv"),
            format!("episode,return,displacement\n{rows}"),
        )
        .unwrap();
    }
    assert_eq!(
        read_evaluation(&dir),
        Some((6.0, 2.0)),
        "eval-100, not eval-20"
    );
    assert_eq!(read_evaluation(&dir.join("eval-20")), None);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn run_names_split_into_setting_method_and_seed() {
    assert_eq!(
        parse_run_name("multiwalker-3-priority-s2"),
        Some(("multiwalker-3".into(), "priority".into(), 2))
    );
    assert_eq!(parse_run_name("logs"), None);
}

#[test]
fn a_metrics_file_reads_into_both_quantities() {
    let dir = std::env::temp_dir().join(format!("pdc-results-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("metrics-agent-0.csv.partial"),
        "update,env_steps,mean_return,mean_return_control,step_reward,step_reward_control\n\
         1,1400,NaN,NaN,0.1,0.2\n2,2800,50.0,55.0,0.2,0.3\n3,42",
    )
    .unwrap();
    let r = read_run(&dir).unwrap();
    assert_eq!(r[&Quantity::Paper], vec![(1400.0, 37.5), (2800.0, 75.0)]);
    assert_eq!(r[&Quantity::EpisodeReturn], vec![(2800.0, 50.0)]);
    assert_eq!(r[&Quantity::PaperControl].len(), 2);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn finals_summarise_the_last_tenth_and_pairs_take_a_t_interval() {
    let dir = std::env::temp_dir().join(format!("pdc-finals-{}", std::process::id()));
    let run = dir.join("mw-3-priority-s1");
    std::fs::create_dir_all(&run).unwrap();
    let mut text = String::from(
        "update,env_steps,step_reward,mean_return,approx_kl,clip_frac,log_std_c0,log_std_c1,log_std_priority,level0,level7\n",
    );
    for u in 1..=20 {
        // The last two of 20 updates are the last tenth.
        let late = u > 18;
        let r = if late { 1.0 } else { 0.0 };
        text.push_str(&format!(
            "{u},{},{r},{},{},0.1,-0.5,{},-1,{},1\n",
            u * 100,
            if late { "5" } else { "NaN" },
            u as f64 / 100.0,
            if late { "0.5" } else { "-3" },
            if late { 3 } else { 0 },
        ));
    }
    std::fs::write(run.join("metrics-agent-0.csv"), text).unwrap();
    let f = run_finals(&run, 0.1).unwrap();
    assert_eq!(
        (f.setting.as_str(), f.method.as_str(), f.seed),
        ("mw-3", "priority", 1)
    );
    assert_eq!((f.env_steps, f.updates), (2000, 2));
    assert_eq!(f.paper, 375.0);
    assert_eq!(f.episode_return, 5.0);
    assert_eq!(f.approx_kl_median, 0.2); // of 0.19 and 0.20, the upper
    assert_eq!((f.log_std_min, f.log_std_max), (-0.5, 0.5));
    assert_eq!(f.levels[0], 0.75);
    // No evaluation and not finished: NaN; then an evaluation and the arbiter's summary.
    assert!(f.eval_return.is_nan() && f.bits_per_round.is_nan());
    std::fs::create_dir_all(run.join("eval-20")).unwrap();
    std::fs::write(
        run.join("eval-20/eval.csv"),
        "episode,env,env_episode,length,return,control_return,ended,displacement,fallen\n\
         0,0,0,500,10.0,11.0,time_limit,2.0,0\n1,1,0,300,20.0,21.0,terminated,4.0,1\n",
    )
    .unwrap();
    std::fs::write(
        run.join("arbiter_summary.toml"),
        "bytes_per_round = 19.25\nfull_bytes_per_round = 102.0\nsaving_vs_full = 0.81\n",
    )
    .unwrap();
    let f = run_finals(&run, 0.1).unwrap();
    assert_eq!((f.eval_return, f.eval_displacement), (15.0, 3.0));
    assert_eq!(f.bits_per_round, 154.0);
    std::fs::remove_dir_all(&dir).unwrap();

    let mk = |method: &str, seed: u64, paper: f64| RunFinals {
        method: method.into(),
        seed,
        paper,
        ..f.clone()
    };
    let rows = paired(&[
        mk("priority", 1, 10.0),
        mk("priority", 2, 20.0),
        mk("roundrobin", 1, 8.0),
        mk("roundrobin", 2, 14.0),
    ]);
    assert_eq!(rows.len(), 3);
    let mean = &rows[2];
    assert_eq!((mean.seed.as_str(), mean.difference), ("mean", 4.0));
    // Differences 2 and 6: sd 2√2, half-width 12.706 · 2√2 / √2.
    assert!(
        (mean.ci_high - (4.0 + 12.706 * 2.0)).abs() < 1e-9,
        "{mean:?}"
    );
    // Any two methods pair the same way, under their own names.
    let engines = paired_by(
        &[
            mk("fused", 1, 10.0),
            mk("fused", 2, 20.0),
            mk("libtorch", 1, 8.0),
            mk("libtorch", 2, 14.0),
        ],
        "fused",
        "libtorch",
    );
    let key = |r: &Paired| {
        (
            r.seed.clone(),
            r.priority,
            r.round_robin,
            r.difference,
            r.ci_high,
        )
    };
    // (NaN bounds of the per-seed rows compare as text.)
    assert_eq!(
        format!("{:?}", engines.iter().map(key).collect::<Vec<_>>()),
        format!("{:?}", rows.iter().map(key).collect::<Vec<_>>())
    );
    assert_eq!(
        paired_header("fused", "libtorch")[2..4],
        ["fused", "libtorch"]
    );
    assert_eq!(paired_header("priority", "roundrobin"), PAIRED_HEADER);
}

#[test]
fn finals_read_back_what_finals_record_wrote() {
    let f = RunFinals {
        setting: "multiwalker-3".into(),
        method: "priority".into(),
        seed: 2,
        env_steps: 1_995_000,
        updates: 38,
        paper: 59.29,
        episode_return: 78.4504,
        approx_kl_median: 0.012,
        clip_frac: 0.1775,
        log_std_min: 1.9924,
        log_std_max: 2.0,
        log_std_priority: f64::NAN,
        levels: [0.9293, 0.0021, 0.0021, 0.002, 0.0019, 0.002, 0.0019, 0.0586],
        eval_return: 131.25,
        eval_displacement: 7.5,
        bits_per_round: 154.0,
    };
    let dir = std::env::temp_dir().join(format!("pdc-finals-read-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("finals.csv");
    let bytes = protocol::tables::csv_bytes(&FINALS_HEADER, [finals_record(&f)]).unwrap();
    std::fs::write(&path, bytes).unwrap();
    let back = read_finals(&path).unwrap();
    assert_eq!(back.len(), 1);
    assert_eq!(finals_record(&back[0]), finals_record(&f));
    // A file of before the evaluation and bandwidth columns reads, those NaN.
    let old = protocol::tables::csv_bytes(&FINALS_HEADER[..20], [finals_record(&f)[..20].to_vec()])
        .unwrap();
    std::fs::write(&path, old).unwrap();
    let back = read_finals(&path).unwrap();
    assert_eq!(back[0].paper, f.paper);
    assert!(back[0].eval_return.is_nan() && back[0].bits_per_round.is_nan());
    // Another file is refused, naming it.
    std::fs::write(&path, "a,b\n1,2\n").unwrap();
    let e = read_finals(&path).unwrap_err().to_string();
    assert!(
        e.contains("finals.csv") && e.contains("FINALS_HEADER"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
