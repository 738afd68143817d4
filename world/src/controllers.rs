//! Scripted Multiwalker controllers, built on the 17-value observation: a PD controller
//! holding a standing pose, and an open-loop gait tracked by the same PD law. Used by
//! the physics checks and the `multiwalker` tool.

/// PD gains on joint angle (rad) and joint speed (observation units).
const KP: f32 = 4.0;
const KD: f32 = 0.5;

/// Joint targets of the spawn pose: hips at their reference (legs at ∓0.05 rad), knees
/// at their limit −0.1. Held rigidly, this pose tips over within about 2 s: feet 0.21 m
/// wide, 0.2 m apart, under a top-heavy hull and package.
pub const SPAWN_POSE: [f32; 4] = [0.0, -0.1, 0.0, -0.1];
/// The spawn pose with each leg spread 0.1 rad further: stable under the package.
pub const STAND_POSE: [f32; 4] = [-0.1, -0.1, 0.1, -0.1];

/// Actions (4) that drive one walker's joints toward `targets` (rad).
pub fn pd(obs: &[f32], targets: [f32; 4]) -> [f32; 4] {
    // obs: hip L angle 4, speed 5; knee L angle+1 6, speed 7; hip R 9, 10; knee R 11, 12.
    let angles = [obs[4], obs[6] - 1.0, obs[9], obs[11] - 1.0];
    let speeds = [obs[5], obs[7], obs[10], obs[12]];
    let mut a = [0.0; 4];
    for j in 0..4 {
        a[j] = (KP * (targets[j] - angles[j]) - KD * speeds[j]).clamp(-1.0, 1.0);
    }
    a
}

/// Holds [`STAND_POSE`].
pub fn hold(obs: &[f32]) -> [f32; 4] {
    pd(obs, STAND_POSE)
}

/// An open-loop gait: period, hip swing amplitude (rad), knee bend of the swinging leg
/// (rad), and a forward lean of both hips (rad).
#[derive(Debug, Clone, Copy)]
pub struct Gait {
    pub period: u32,
    pub hip_amplitude: f32,
    pub knee_bend: f32,
    pub lean: f32,
    /// Bend each knee while its hip swings backward instead of forward.
    pub bend_on_backswing: bool,
}

impl Gait {
    /// Joint targets at step `t`: the hips swing in antiphase around the stance; each
    /// knee bends while its leg swings forward, and straightens to push.
    pub fn targets(&self, t: u32) -> [f32; 4] {
        let phase = std::f32::consts::TAU * t as f32 / self.period as f32;
        let (s, c) = phase.sin_cos();
        let swing = |forward: bool| {
            if forward != self.bend_on_backswing {
                self.knee_bend
            } else {
                -0.1
            }
        };
        [
            STAND_POSE[0] + self.lean + self.hip_amplitude * s,
            swing(c > 0.0),
            STAND_POSE[2] + self.lean - self.hip_amplitude * s,
            swing(c < 0.0),
        ]
    }
}
