//! What the learner's integration tests share: the small learner shape most of them
//! build. (Each file's `LearnConfig` differs on purpose: sizes and switches per test.)

use learner::Shape;

/// Four instances, three inputs, two controls and the priority head.
pub const SMALL: Shape = Shape {
    n_envs: 4,
    input_dim: 3,
    control_dim: 2,
    with_priority: true,
};
