//! Fault injection through the arbiter in real deployments.

use std::time::Duration;

use tests::*;

#[test]
fn every_priority_frame_lost_means_round_robin_every_round() {
    let out = run_dir("all-priority-lost");
    let o = deploy(
        &smoke_config(),
        &out,
        &["steps=200", "network.p_loss_priority=1.0"],
        Duration::from_secs(60),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (header, rows) = read_csv(&out.join("arbiter.csv"));
    let rounds = column(&header, &rows, "rounds");
    let fallbacks = column(&header, &rows, "fallbacks");
    assert_eq!(rounds, fallbacks, "every round of every window fell back");
    assert_eq!(fallbacks.iter().sum::<f64>(), 4.0 * 200.0);
    // Round-robin still serves everyone: each agent hears both others.
    for agent in 0..3 {
        let s = read_toml(&out.join(format!("agent-{agent}_summary.toml")));
        let from = s["frames_from"].as_array().unwrap();
        for (j, count) in from.iter().enumerate() {
            if j != agent {
                assert!(
                    count.as_integer().unwrap() > 100,
                    "agent {agent} from {j}: {count}"
                );
            }
        }
    }
}

#[test]
fn partitioned_agent_receives_nothing_and_reaches_nobody() {
    let out = run_dir("partitioned");
    let o = deploy(
        &smoke_config(),
        &out,
        &["steps=200", "network.partitioned=[2]"],
        Duration::from_secs(60),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cut = read_toml(&out.join("agent-2_summary.toml"));
    assert_eq!(cut["frames_received"].as_integer(), Some(0));
    for agent in 0..2 {
        let s = read_toml(&out.join(format!("agent-{agent}_summary.toml")));
        let from: Vec<i64> = s["frames_from"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_integer().unwrap())
            .collect();
        assert_eq!(from[2], 0, "agent {agent} heard the partitioned agent");
        assert!(
            from[1 - agent] > 50,
            "agent {agent} still hears the other: {from:?}"
        );
    }
}

#[test]
fn scheduled_burst_raises_loss_only_while_it_lasts() {
    let out = run_dir("burst");
    std::fs::create_dir_all(&out).unwrap();
    let config = out.with_extension("toml");
    let base = std::fs::read_to_string(smoke_config()).unwrap();
    std::fs::write(
        &config,
        format!(
            "{base}\n[[faults]]\nfrom_step = 200\np_loss = 0.8\n\n[[faults]]\nfrom_step = 400\n"
        ),
    )
    .unwrap();
    let o = deploy(
        &config,
        &out,
        &["steps=600", "output.stats_every=50", "n_envs=8"],
        Duration::from_secs(60),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (header, rows) = read_csv(&out.join("arbiter.csv"));
    let from = column(&header, &rows, "step_from");
    let prio = column(&header, &rows, "priority_loss_rate");
    let obs = column(&header, &rows, "obs_loss_rate");
    for i in 0..rows.len() {
        let in_burst = (200.0..400.0).contains(&from[i]);
        // 50 steps × 8 instances × 3 agents = 1200 priority frames per window:
        // sigma ≈ 0.012 at p = 0.2, so these bounds are far outside chance.
        if in_burst {
            assert!(
                prio[i] > 0.7 && obs[i] > 0.6,
                "window at {}: {} {}",
                from[i],
                prio[i],
                obs[i]
            );
        } else {
            assert!(
                prio[i] < 0.3 && obs[i] < 0.35,
                "window at {}: {} {}",
                from[i],
                prio[i],
                obs[i]
            );
        }
    }
}
