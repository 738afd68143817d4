//! The paper code's learner as `--set` overrides of this project's defaults.

/// The paper code's learner (GitHub GQYXYH/etc_ippop, its defaults in
/// `algorithms/mappo/config.py`, the priority method's `r_mappo_pri.py`,
/// `r_actor_critic_dpo_pri.py` and `utils/distributions.py`) as `--set` overrides of this
/// project's defaults: what an experiment file with `learning = "paper"` applies to each
/// of its runs, and what the benchmarks apply to any config. Checked number for number
/// against that code by `learner/src/paper_check.rs` (its fixture in
/// `learner/tests/fixtures/`), by either update engine: libtorch's (the default) and the
/// recurrent fused one (`learn.update_engine = "fused"`, 1.6× faster a deployment here).
///
/// Where it still differs from that code, and why:
/// - T = 380 steps per rollout (14 × 380 samples per update): the code's default is
///   25 × 5 per rollout thread and its command line for the paper is not in the
///   repository; 375 is what the plotted quantity implies, rounded up to a multiple of
///   the code's 10-step chunks, because the code cuts its chunks from the instances laid
///   end to end, so that with 375 some chunks run one instance's GRU state into the
///   next instance's first steps; here every chunk is 10 steps of one instance.
/// - Each agent's critic sees its own input (independent critic, as the code's IPPO).
/// - Its value loss and policy loss mask agents removed after a fall
///   (`active_masks`); here an episode ends on any fall, so there is nothing to mask.
/// - The priority is clamped to [0, 1] by the world's radio here as there, but the
///   code's GRU and heads run in float32 on its own random streams: a run is not the
///   code's run sample for sample, only its learner.
pub const PAPER_LEARN_OVERRIDES: &[&str] = &[
    "learn.hidden=64",
    "learn.layers=2",
    "learn.activation=\"relu\"",
    "learn.input_layer_norm=true",
    "learn.hidden_layer_norm=true",
    "learn.recurrent=true",
    "learn.seq_len=10",
    "learn.sequence_layout=\"interleaved\"",
    "learn.log_std_head=\"linear\"",
    "learn.log_std_init=0",
    "learn.log_std_min=-6",
    "learn.log_std_max=2",
    "learn.priority_log_std_min=-6",
    "learn.priority_log_std_max=2",
    "learn.priority_squash=\"clip\"",
    "learn.priority_ratio=\"per_dimension\"",
    "learn.lr_actor=5e-4",
    "learn.lr_critic=5e-4",
    "learn.adam_eps=1e-5",
    "learn.anneal_lr=false",
    "learn.rollout_steps=380",
    "learn.epochs=15",
    "learn.minibatches=1",
    "learn.clip=0.2",
    "learn.value_clip=0.2",
    "learn.entropy_coef=0.015",
    "learn.value_coef=0.5",
    "learn.target_kl=0",
    "learn.huber_value_loss=true",
    "learn.huber_delta=10",
    "learn.value_norm=true",
    "learn.max_grad_norm=0.1",
    "learn.grad_clip=\"per_network\"",
    "learn.advantage_norm=\"rollout\"",
    "learn.normalize_obs=false",
    "learn.scale_rewards=false",
];

/// `learning = "paper-256"`: a learner near the paper's, without its GRU, that the
/// studies of `results/` named after it ran with. Hidden 256, ReLU,
/// input LayerNorm, lr 7e-4, T = 375, 15 epochs of one minibatch, entropy 0.015, Huber
/// (δ = 1), no annealing, KL limit or log-std bounds, a state-independent log-std, no
/// GRU, no value normalisation, this project's input and reward normalisation.
pub const PAPER_256_LEARN_OVERRIDES: &[&str] = &[
    "learn.hidden=256",
    "learn.activation=\"relu\"",
    "learn.input_layer_norm=true",
    "learn.lr_actor=7e-4",
    "learn.lr_critic=7e-4",
    "learn.rollout_steps=375",
    "learn.epochs=15",
    "learn.minibatches=1",
    "learn.entropy_coef=0.015",
    "learn.huber_value_loss=true",
    "learn.anneal_lr=false",
    "learn.target_kl=0",
    "learn.log_std_min=-20",
    "learn.log_std_max=2",
    "learn.priority_log_std_min=-20",
    "learn.priority_log_std_max=2",
];
