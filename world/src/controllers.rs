//! Scripted Multiwalker controllers, built on the 17-value observation: a PD controller
//! holding a standing pose, an open-loop gait tracked by the same PD law, and a
//! closed-loop [`Stepper`] that walks. Used by the physics checks, the fidelity suite and
//! the `multiwalker` tool.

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

/// Where a [`Stepper`] is in its stride.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stride {
    /// Standing on the support leg while the swing leg lifts and swings forward.
    Swing,
    /// The swing leg straightens down ahead until its foot touches the ground.
    Plant,
    /// The old support leg pushes off; then the legs trade roles.
    Push,
}

/// The settings of a [`Stepper`] (angles in the observation's units: knee values are
/// the knee angle + 1).
#[derive(Debug, Clone, Copy)]
pub struct StepperSettings {
    /// Forward speed (observation units, 0.12·vx) above which the support knee stops
    /// bending further and the push ends early.
    pub speed: f32,
    /// Hip target of the swinging leg.
    pub swing_hip: f32,
    /// Knee target of the swinging leg (bent).
    pub swing_knee: f32,
    /// Knee of a planted leg (slightly bent).
    pub support_knee: f32,
    /// The support hip angle below which the swing ends (the support leg is behind).
    pub swing_ends: f32,
    /// Hip target while planting.
    pub plant_hip: f32,
    /// Gains: hip and knee on angle error, on joint speed; hull angle and angular
    /// speed on the hips; vertical speed on the knees.
    pub hip_p: f32,
    pub knee_p: f32,
    pub joint_d: f32,
    pub hull_p: f32,
    pub hull_d: f32,
    pub bounce_d: f32,
    pub scale: f32,
}

/// Settings that walk the package forward on both physics: the best of 40 random
/// settings by Box2D's package displacement over 30 episodes (`MW_WALK` with
/// `multiwalker compare walk`; results/fidelity/walk-search-40.txt).
pub const STEPPER: StepperSettings = StepperSettings {
    speed: 0.2,
    swing_hip: 0.9,
    swing_knee: -0.6,
    support_knee: 0.1,
    swing_ends: 0.1,
    plant_hip: 0.1,
    hip_p: 0.9,
    knee_p: 4.0,
    joint_d: 0.25,
    hull_p: 2.0,
    hull_d: 3.0,
    bounce_d: 15.0,
    scale: 0.5,
};

/// A closed-loop walking controller for one walker: a three-phase stride (swing the
/// free leg forward, plant it, push off the other) switched on the joint angles and
/// the feet's contacts, joints driven by PD laws, the hull kept level through the hips
/// and vertical bounce damped through the knees. The classic way to make a Box2D
/// biped walk without learning; here it gives the suite a policy that carries the
/// package forward, which the open-loop gait does not.
#[derive(Debug, Clone, Copy)]
pub struct Stepper {
    pub settings: StepperSettings,
    stride: Stride,
    /// The swinging leg: 0 left, 1 right.
    swing: usize,
    /// The support knee's target, bent further while the swing lasts.
    support_knee: f32,
}

impl Stepper {
    pub fn new(settings: StepperSettings) -> Self {
        Self {
            settings,
            stride: Stride::Swing,
            swing: 0,
            support_knee: settings.support_knee,
        }
    }

    /// Back to the start of a stride (a new episode).
    pub fn reset(&mut self) {
        *self = Self::new(self.settings);
    }

    pub fn stride(&self) -> Stride {
        self.stride
    }

    /// This step's four actions from the walker's observation.
    pub fn act(&mut self, obs: &[f32]) -> [f32; 4] {
        let s = self.settings;
        // Per leg k: hip angle 4+5k, speed 5+5k, knee angle+1 6+5k, speed 7+5k,
        // contact 8+5k.
        let (swing, support) = (self.swing, 1 - self.swing);
        let leg = |k: usize, i: usize| obs[4 + 5 * k + i];
        let mut hip_target = [None; 2];
        let mut knee_target = [None; 2];
        if self.stride == Stride::Swing {
            hip_target[swing] = Some(s.swing_hip);
            knee_target[swing] = Some(s.swing_knee);
            self.support_knee += if obs[2] > s.speed { 0.06 } else { 0.03 };
            self.support_knee = self.support_knee.min(s.support_knee);
            knee_target[support] = Some(self.support_knee);
            if leg(support, 0) < s.swing_ends {
                self.stride = Stride::Plant;
            }
        }
        if self.stride == Stride::Plant {
            hip_target[swing] = Some(s.plant_hip);
            knee_target[swing] = Some(s.support_knee);
            knee_target[support] = Some(self.support_knee);
            if leg(swing, 4) > 0.5 {
                self.stride = Stride::Push;
                self.support_knee = leg(swing, 2).min(s.support_knee);
            }
        }
        if self.stride == Stride::Push {
            knee_target[swing] = Some(self.support_knee);
            knee_target[support] = Some(1.0);
            if leg(support, 2) > 0.88 || obs[2] > 1.2 * s.speed {
                self.stride = Stride::Swing;
                self.swing = support;
            }
        }
        let mut a = [0.0f32; 4];
        for k in 0..2 {
            let (hip, knee) = (2 * k, 2 * k + 1);
            if let Some(t) = hip_target[k] {
                a[hip] = s.hip_p * (t - leg(k, 0)) - s.joint_d * leg(k, 1);
            }
            if let Some(t) = knee_target[k] {
                a[knee] = s.knee_p * (t - leg(k, 2)) - s.joint_d * leg(k, 3);
            }
            a[hip] += s.hull_p * obs[0] + s.hull_d * obs[1];
            a[knee] -= s.bounce_d * obs[3];
        }
        a.map(|x| (s.scale * x).clamp(-1.0, 1.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An observation of a level, still walker with these legs: (hip angle, knee angle
    /// + 1, foot contact) per leg.
    fn standing(legs: [(f32, f32, bool); 2]) -> [f32; 17] {
        let mut obs = [0.0f32; 17];
        for (k, (hip, knee, contact)) in legs.into_iter().enumerate() {
            obs[4 + 5 * k] = hip;
            obs[6 + 5 * k] = knee;
            obs[8 + 5 * k] = if contact { 1.0 } else { 0.0 };
        }
        obs
    }

    /// A stride goes swing → plant (the support leg has rotated behind) → push (the
    /// swing foot touches down) → swing on the other leg (the old support knee is
    /// straight); each phase drives the joints it names.
    #[test]
    fn a_stride_goes_swing_plant_push_and_trades_legs() {
        let mut s = Stepper::new(STEPPER);
        // Support (right) hip still ahead: the left leg swings forward, knee bent.
        let a = s.act(&standing([(0.0, 0.5, false), (0.4, 0.9, true)]));
        assert_eq!(s.stride(), Stride::Swing);
        assert!(
            a[0] > 0.0 && a[1] < 0.0,
            "swing: hip forward, knee bends: {a:?}"
        );
        // The support hip falls behind `swing_ends`: plant the swing leg.
        s.act(&standing([(0.8, 0.0, false), (0.0, 0.9, true)]));
        assert_eq!(s.stride(), Stride::Plant);
        // Its foot touches down: push off the old support leg, whose knee straightens.
        let a = s.act(&standing([(0.1, 0.1, true), (0.0, 0.5, true)]));
        assert_eq!(s.stride(), Stride::Push);
        assert!(a[3] > 0.0, "push: the support knee extends: {a:?}");
        // Straight: the legs trade roles, the right one swings now.
        let a = s.act(&standing([(0.1, 0.1, true), (0.0, 0.95, true)]));
        assert_eq!(s.stride(), Stride::Swing);
        let a2 = s.act(&standing([(0.3, 0.1, true), (0.0, 0.9, true)]));
        assert!(
            a2[2] > 0.0 && a2[3] < 0.0,
            "the right leg swings: {a:?} {a2:?}"
        );
        s.reset();
        assert_eq!(s.stride(), Stride::Swing);
    }

    /// The hull is kept level through the hips: a nose-down hull (negative angle)
    /// turns the hips' actions the same way on both legs.
    #[test]
    fn the_hips_level_the_hull() {
        let level = standing([(0.3, 0.9, true), (0.3, 0.9, true)]);
        let mut tilted = level;
        tilted[0] = -0.2;
        let a = Stepper::new(STEPPER).act(&level);
        let b = Stepper::new(STEPPER).act(&tilted);
        assert!(b[0] < a[0] && b[2] < a[2], "{a:?} {b:?}");
    }
}
