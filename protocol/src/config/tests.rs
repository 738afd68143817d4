//! The config's specification: defaults, round trips, overrides, every rejection.

use super::*;

const SMALL: &str = r#"
    env = "coverage"
    n_agents = 3
    steps = 100
    method = "priority"
    slots = 1
"#;

fn load(extra: &[&str]) -> Result<Config, ConfigError> {
    let o: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
    Config::from_toml(SMALL, "test", &o)
}

fn message(extra: &[&str]) -> String {
    load(extra).unwrap_err().to_string()
}

#[test]
fn defaults_fill_in_and_round_trip() {
    let c = load(&[]).unwrap();
    assert_eq!(c.n_envs, 4);
    assert_eq!(c.network.p_loss, 0.2);
    assert_eq!(c.network.delay, 1);
    assert_eq!(c.n_landmarks(), 3);
    let again = Config::from_toml(&c.to_toml(), "again", &[]).unwrap();
    assert_eq!(again, c);
    // The default physics is not written, so configs of runs made before the key
    // existed read the same.
    assert_eq!(c.physics, Physics::Rapier);
    assert!(!c.to_toml().contains("physics"));
    assert_eq!(c.learn.priority_ratio, PriorityRatio::Joint);
    assert!(!c.to_toml().contains("priority_ratio"));
    let separate = load(&["learn.priority_ratio=\"separate\""]).unwrap();
    assert_eq!(separate.learn.priority_ratio, PriorityRatio::Separate);
    assert!(separate.to_toml().contains("priority_ratio = \"separate\""));
    assert_eq!(
        Config::from_toml(&separate.to_toml(), "again", &[]).unwrap(),
        separate
    );
    assert_eq!(c.learn.priority_squash, PrioritySquash::Logistic);
    assert!(!c.to_toml().contains("priority_squash"));
    let clip = load(&["learn.priority_squash=\"clip\""]).unwrap();
    assert_eq!(clip.learn.priority_squash, PrioritySquash::Clip);
    assert_eq!(
        Config::from_toml(&clip.to_toml(), "again", &[]).unwrap(),
        clip
    );
}

#[test]
fn overrides_reach_nested_keys_and_are_validated() {
    let c = load(&["network.p_loss=0.5", "n_envs=14", "network.partitioned=[2]"]).unwrap();
    assert_eq!(c.network.p_loss, 0.5);
    assert_eq!(c.n_envs, 14);
    assert_eq!(c.base_network().partitioned, 0b100);
    assert!(message(&["network.p_loss=1.5"]).contains("network.p_loss = 1.5"));
    assert!(message(&["nonsense"]).contains("no '='"));
}

#[test]
fn invalid_values_are_named() {
    assert!(message(&["slots=3"]).contains("slots = 3"));
    assert!(message(&["slots=0"]).contains("slots = 0"));
    assert!(message(&["n_agents=17", "slots=1"]).contains("supported maximum"));
    assert!(message(&["env=\"hockey\""]).contains("unknown variant"));
    assert!(message(&["network.delay=0"]).contains("network.delay = 0"));
    assert!(message(&["network.silenced=[3]"]).contains("names agent 3"));
    assert!(message(&["typo_key=1"]).contains("unknown field"));
    assert!(message(&["n_envs=65"]).contains("n_envs = 65"));
}

/// Every key the README's config reference lists, given a bad value, is refused with
/// a message naming it (or, for a value of the wrong type, naming the field and what
/// was expected).
#[test]
fn every_documented_key_refuses_a_bad_value_naming_it() {
    let cases: &[(&[&str], &str)] = &[
        (&["env=\"hockey\""], "unknown variant `hockey`"),
        (&["n_agents=1"], "n_agents = 1"),
        (&["n_envs=0"], "n_envs = 0"),
        (&["world_threads=65"], "world_threads = 65"),
        (&["steps=0"], "steps = 0"),
        (&["seed=-1"], "seed"),
        (&["method=\"tdma\""], "unknown variant `tdma`"),
        (&["slots=3"], "slots = 3"),
        (&["episode_steps=0"], "episode_steps = 0"),
        (&["forward_reward=-1.0"], "forward_reward = -1"),
        (&["physics=\"havok\""], "unknown variant `havok`"),
        (&["learn.priority_ratio=\"both\""], "unknown variant `both`"),
        (&["learn.priority_squash=\"tanh\""], "unknown variant `tanh`"),
        (
            &["physics=\"box2d\""],
            "physics = \"box2d\" with env = \"coverage\": only multiwalker has another physics engine",
        ),
        (
            &["physics=\"rapier_uncalibrated\""],
            "physics = \"rapier_uncalibrated\" with env = \"coverage\"",
        ),
        (&["landmarks=0"], "landmarks"),
        (&["policy.kind=\"oracle\""], "unknown variant `oracle`"),
        (&["learn.hidden=0"], "learn.hidden = 0"),
        (&["learn.hidden=5000"], "learn.hidden = 5000"),
        (&["learn.layers=9"], "learn.layers = 9"),
        (&["learn.activation=\"gelu\""], "unknown variant `gelu`"),
        (&["learn.input_layer_norm=1"], "input_layer_norm"),
        (&["learn.lr_actor=0.0"], "learn.lr_actor = 0"),
        (&["learn.lr_critic=-1e-3"], "learn.lr_critic = -0.001"),
        (&["learn.anneal_lr=\"yes\""], "anneal_lr"),
        (&["learn.gamma=1.5"], "learn.gamma = 1.5"),
        (&["learn.gae_lambda=0.0"], "learn.gae_lambda = 0"),
        (&["learn.rollout_steps=0"], "learn.rollout_steps = 0"),
        (&["learn.epochs=0"], "learn.epochs = 0"),
        (&["learn.minibatches=0"], "learn.minibatches = 0"),
        (
            &["learn.rollout_steps=4", "learn.minibatches=9"],
            "learn.minibatches = 9",
        ),
        (
            &["learn.recurrent=true", "learn.rollout_steps=375"],
            "learn.seq_len = 10: with learn.recurrent it must divide learn.rollout_steps = 375",
        ),
        (
            &["learn.recurrent=true", "learn.seq_len=0"],
            "learn.seq_len = 0",
        ),
        (
            &["learn.recurrent=true", "learn.seq_len=50", "learn.minibatches=9"],
            "learn.minibatches = 9: a rollout has only 8 sequences",
        ),
        (&["learn.recurrent=1"], "recurrent"),
        (&["learn.clip=0.0"], "learn.clip = 0"),
        (&["learn.value_clip=-0.2"], "learn.value_clip = -0.2"),
        (&["learn.entropy_coef=-0.01"], "learn.entropy_coef = -0.01"),
        (&["learn.value_coef=nan"], "learn.value_coef = NaN"),
        (&["learn.target_kl=-1.0"], "learn.target_kl = -1"),
        (&["learn.huber_value_loss=2"], "huber_value_loss"),
        (&["learn.max_grad_norm=0.0"], "learn.max_grad_norm = 0"),
        (&["learn.log_std_init=3.0"], "learn.log_std_init = 3"),
        (
            &["learn.log_std_min=0.5", "learn.log_std_max=0.0"],
            "learn.log_std_min = 0.5",
        ),
        (
            &["learn.priority_log_std_max=5.0"],
            "learn.priority_log_std_max = 5",
        ),
        (
            &["learn.log_std_init=-3.0"],
            "outside learn.log_std_min..max",
        ),
        (
            &["learn.priority_log_std_max=-2", "learn.log_std_init=-1"],
            "learn.log_std_init = -1: outside learn.priority_log_std_min..max",
        ),
        (
            &["learn.priority_log_std_init=-3"],
            "learn.priority_log_std_init = -3: outside learn.priority_log_std_min..max = [-2.5, 0.5]",
        ),
        (
            &["learn.priority_log_std_init=9"],
            "learn.priority_log_std_init = 9: must be in [-5, 2]",
        ),
        (&["learn.xi=-0.1"], "learn.xi = -0.1"),
        (&["learn.normalize_obs=\"no\""], "normalize_obs"),
        (&["learn.scale_rewards=0"], "scale_rewards"),
        (&["learn.checkpoint_every=0"], "learn.checkpoint_every = 0"),
        (&["learn.device=\"tpu\""], "unknown variant `tpu`"),
        (&["learn.update_engine=\"jax\""], "unknown variant `jax`"),
        (
            &["learn.update_engine=\"fused\"", "learn.value_norm=true"],
            "learn.update_engine = \"fused\" computes the feed-forward MLP learner on the CPU only: learn.value_norm = true needs learn.update_engine = \"libtorch\"",
        ),
        (
            &[
                "learn.update_engine=\"fused\"",
                "learn.recurrent=true",
                "learn.priority_ratio=\"separate\"",
            ],
            "learn.update_engine = \"fused\" computes the recurrent learner on the CPU only: learn.priority_ratio = \"separate\" needs learn.update_engine = \"libtorch\"",
        ),
        (
            &["learn.update_engine=\"fused\"", "learn.device=\"cuda\""],
            "learn.device = \"cuda\" needs learn.update_engine = \"libtorch\"",
        ),
        (&["learn.nonsense=1"], "unknown field `nonsense`"),
        (&["network.p_loss=-0.1"], "network.p_loss = -0.1"),
        (
            &["network.p_loss_priority=2.0"],
            "network.p_loss_priority = 2",
        ),
        (&["network.p_loss_obs=1.01"], "network.p_loss_obs = 1.01"),
        (&["network.delay=17"], "network.delay = 17"),
        (
            &["network.burst={ p_enter = 0.1, p_exit = 1.5, loss_bad = 1.0 }"],
            "network.burst.p_exit = 1.5",
        ),
        (
            &["network.burst={ p_enter = 0.1 }"],
            "missing field `p_exit`",
        ),
        (&["network.silenced=[5]"], "network.silenced names agent 5"),
        (
            &["network.partitioned=[3]"],
            "network.partitioned names agent 3",
        ),
        (
            &["faults=[{ from_step = 10, p_loss = 1.5 }]"],
            "faults[0].p_loss = 1.5",
        ),
        (
            &["faults=[{ from_step = 10, delay = 0 }]"],
            "faults[0].delay = 0",
        ),
        (
            &["faults=[{ from_step = 10 }, { from_step = 5 }]"],
            "faults[1].from_step = 5",
        ),
        (
            &["faults=[{ from_step = 10, silenced = [7] }]"],
            "faults[0].silenced names agent 7",
        ),
        (&["faults=[{ p_loss = 0.5 }]"], "missing field `from_step`"),
        (&["timeouts.startup_s=0.0"], "timeouts.startup_s = 0"),
        (
            &["timeouts.peer_silence_s=100000.0"],
            "timeouts.peer_silence_s = 100000",
        ),
        (
            &["timeouts.liveness_poll_ms=0"],
            "timeouts.liveness_poll_ms = 0",
        ),
        (&["output.stats_every=0"], "output.stats_every = 0"),
        (&["supervise.restarts=101"], "supervise.restarts = 101"),
    ];
    for (sets, expected) in cases {
        let m = message(sets);
        assert!(
            m.contains(expected),
            "{sets:?}: expected {expected:?} in: {m}"
        );
    }
}

#[test]
fn a_toml_syntax_error_names_the_file_and_the_line() {
    let e = Config::from_toml("env = \"coverage\"\nn_agents = = 3\n", "bad.toml", &[])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("bad.toml") && e.contains("not valid TOML"),
        "{e}"
    );
    assert!(e.contains("line 2"), "{e}");
}

#[test]
fn missing_file_is_named() {
    let e = Config::load(Path::new("/no/such/config.toml"), &[]).unwrap_err();
    assert!(e.to_string().contains("/no/such/config.toml"), "{e}");
}

#[test]
fn fault_schedule_overrides_base_then_recovers() {
    let text = format!(
        "{SMALL}\n[[faults]]\nfrom_step = 10\np_loss_obs = 0.9\ndelay = 3\n[[faults]]\nfrom_step = 20\n"
    );
    let c = Config::from_toml(&text, "t", &[]).unwrap();
    let s = c.network_schedule();
    assert_eq!(s.len(), 3);
    assert_eq!(
        (
            s[1].0,
            s[1].1.p_loss_obs,
            s[1].1.p_loss_priority,
            s[1].1.delay
        ),
        (10, 0.9, 0.2, 3)
    );
    assert_eq!(s[2].1, c.base_network());
    let unordered = format!("{SMALL}\n[[faults]]\nfrom_step = 10\n[[faults]]\nfrom_step = 5\n");
    let e = Config::from_toml(&unordered, "t", &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("faults[1].from_step"), "{e}");
}

/// The paper-setting configs carry the setting only: their learning is this
/// project's defaults (ξ aside), and the paper's learning configuration applies to
/// each of them as a valid set of overrides.
#[test]
fn paper_setting_configs_use_the_default_learning_and_take_the_paper_overrides() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch/configs");
    let sets: Vec<String> = PAPER_LEARN_OVERRIDES
        .iter()
        .map(|s| s.to_string())
        .collect();
    for name in [
        "coverage-3-priority",
        "coverage-3-roundrobin",
        "formation-8-priority",
        "formation-8-roundrobin",
        "multiwalker-3-priority",
        "multiwalker-3-roundrobin",
        "multiwalker-6-priority",
        "multiwalker-6-roundrobin",
    ] {
        let path = dir.join(format!("{name}.toml"));
        let file = Config::load(&path, &[]).unwrap();
        let defaults = LearnConfig {
            xi: file.learn.xi,
            ..LearnConfig::default()
        };
        assert_eq!(file.learn, defaults, "{name}");
        let paper = Config::load(&path, &sets).unwrap();
        assert_eq!(
            (
                paper.learn.hidden,
                paper.learn.epochs,
                paper.learn.recurrent
            ),
            (64, 15, true),
            "{name}"
        );
        assert_eq!(paper.learn.log_std_head, LogStdHead::Linear, "{name}");
        assert_eq!(paper.learn.target_kl, 0.0, "{name}");
        let old: Vec<String> = PAPER_256_LEARN_OVERRIDES
            .iter()
            .map(|s| s.to_string())
            .collect();
        let old = Config::load(&path, &old).unwrap();
        assert_eq!(
            (old.learn.hidden, old.learn.recurrent),
            (256, false),
            "{name}"
        );
    }
}

#[test]
fn the_priority_head_may_start_below_the_controls() {
    let sets = [
        "learn.priority_log_std_max=-2",
        "learn.priority_log_std_init=-2",
        "learn.log_std_init=-1",
    ];
    let c = load(&sets).unwrap();
    assert_eq!(c.learn.initial_priority_log_std(), -2.0);
    assert_eq!(load(&[]).unwrap().learn.initial_priority_log_std(), -0.5);
    let again = Config::from_toml(&c.to_toml(), "again", &[]).unwrap();
    assert_eq!(again, c);
}

/// The paper code's learner keys: each reads and writes back, an unknown value is
/// refused naming it, and at their defaults the enums are not written (so the configs
/// of runs made before them read the same).
#[test]
fn the_paper_code_learner_keys_round_trip_and_refuse_unknown_values() {
    let sets: Vec<String> = PAPER_LEARN_OVERRIDES
        .iter()
        .map(|s| s.to_string())
        .collect();
    let c = load(&sets.iter().map(String::as_str).collect::<Vec<_>>()).unwrap();
    let l = &c.learn;
    assert_eq!(l.log_std_head, LogStdHead::Linear);
    assert_eq!(l.grad_clip, GradClip::PerNetwork);
    assert_eq!(l.advantage_norm, AdvantageNorm::Rollout);
    assert_eq!(l.sequence_layout, SequenceLayout::Interleaved);
    assert_eq!(l.priority_ratio, PriorityRatio::PerDimension);
    assert!(l.value_norm && l.hidden_layer_norm && !l.normalize_obs && !l.scale_rewards);
    assert_eq!(
        (l.huber_delta, l.max_grad_norm, l.lr_actor),
        (10.0, 0.1, 5e-4)
    );
    let again = Config::from_toml(&c.to_toml(), "again", &[]).unwrap();
    assert_eq!(again, c);
    let defaults = load(&[]).unwrap().to_toml();
    for key in [
        "log_std_head",
        "grad_clip",
        "advantage_norm",
        "sequence_layout",
    ] {
        assert!(!defaults.contains(key), "{key} written at its default");
    }
    for (set, named) in [
        ("learn.log_std_head=\"tanh\"", "tanh"),
        ("learn.grad_clip=\"both\"", "both"),
        ("learn.sequence_layout=\"shuffled\"", "shuffled"),
    ] {
        let e = load(&[set]).unwrap_err().to_string();
        assert!(e.contains(named), "{set}: {e}");
    }
    for set in ["learn.huber_delta=0", "learn.adam_eps=-1"] {
        let e = load(&[set]).unwrap_err().to_string();
        assert!(e.contains("must be positive"), "{set}: {e}");
    }
}
