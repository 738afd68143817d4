//! Multiwalker on rapier2d: a port of PettingZoo's `multiwalker_v9` (Box2D) in the
//! paper's variant — no lidar, no neighbour entries.
//!
//! N bipedal walkers carry a long package over a random terrain. Units are Box2D's:
//! metres (PettingZoo's pixel constants / [`SCALE`]), seconds, one physics step of
//! 1/50 s per environment step, gravity (0, −10).
//!
//! # Observation (17 values per walker)
//!
//! | index | value |
//! |---|---|
//! | 0 | hull angle (rad) |
//! | 1 | 2 · hull angular velocity / 50 |
//! | 2, 3 | 0.12 · vx, 0.08 · vy of the hull (m/s scaled as PettingZoo) |
//! | 4–8 | left leg: hip angle, hip speed / 4, knee angle + 1, knee speed / 6, lower-leg ground contact (0/1) |
//! | 9–13 | right leg: the same |
//! | 14, 15 | (package x − hull x) / package_length, (package y − hull y) / package_length |
//! | 16 | package angle |
//!
//! Actions (4, clipped to [−1, 1]): `[hip L, knee L, hip R, knee R]`; each motor runs at
//! target speed `SPEED · sign(a)` with torque capped at `80 · |a|`.
//!
//! Payload: the hull's absolute x, y, vx, vy.
//!
//! # Reward (per walker, shared as the mean)
//!
//! `Δ(−5 · |hull angle|) + forward_reward · 130 · Δ(package x) / SCALE`; −10 for a walker
//! that fell; −100 for everyone when any walker falls (terminate on fall), the package
//! touches anything but a hull, or the package goes behind x = 0 — all of which end the
//! episode. The package passing `(200 − 10) · TERRAIN_STEP` ends it without bonus.
//!
//! # Differences from PettingZoo that remain
//!
//! - Spawn pose: PettingZoo creates each upper leg with its top 0.53 m above its hip
//!   anchor and lets Box2D's position solver close the gap, which in its first two steps
//!   pushes the feet into the ground and bends the knees; rapier would instead launch
//!   the walker. The port starts from the pose Box2D reaches after those two steps
//!   ([`Spawn::Settled`], [`SETTLED`]), at rest, so its episodes begin two Box2D steps
//!   in; [`Spawn::Lifted`] is the former spawn (straight legs, hull raised 0.53 m).
//! - Solver: rapier's TGS solver with 3 substeps of 8 Gauss–Seidel passes, not Box2D's
//!   180 velocity / 60 position iterations, calibrated against PettingZoo with the
//!   fidelity suite (`world::fidelity`, `results/fidelity/REPORT.md`): more passes let
//!   the motors move the legs under the heavy hull (a 20:1 mass ratio to the legs) as
//!   Box2D's do; with rapier's default single pass the joint limits give way (14 % of
//!   joint-steps under random actions more than 0.05 rad past a limit). Motors are
//!   velocity motors with a large damping factor, their force capped at 80·|a|
//!   (checked: an unloaded joint reaches its target speed in a few steps). Box2D's
//!   joint limits act only from the step after a joint reaches them, so its knees
//!   overshoot theirs by up to 0.12 rad under the PD laws; rapier's hold
//!   ([`SolverTuning::late_limits`] imitates Box2D's rule; it did not bring the
//!   statistics closer).
//! - The terrain is one polyline collider instead of 199 edge fixtures (same vertices).
//! - No 1e-3 Gaussian noise on the package angle (the observation is deterministic).
//! - Contacts are read from rapier's active contact pairs after each step (state), not
//!   Box2D's begin/end callbacks; a fallen walker stays fallen until the reset.

use rand_chacha::ChaCha8Rng;
use rapier2d::prelude::*;

use crate::env::{Dims, EnvError, Environment, EpisodeFacts};

mod build;
pub mod render;
mod settings;

pub use settings::{SettledPose, SolverTuning, Spawn, TuningError, SETTLED};

/// Pixels per metre of PettingZoo's constants.
pub const SCALE: f32 = 30.0;
/// Environment steps (and physics steps) per second.
pub const FPS: f32 = 50.0;
pub const MOTORS_TORQUE: f32 = 80.0;
pub const SPEED_HIP: f32 = 4.0;
pub const SPEED_KNEE: f32 = 6.0;
/// Hull outline, pixels, clockwise as listed by PettingZoo.
pub const HULL_POLY: [(f32, f32); 5] = [
    (-30.0, 9.0),
    (6.0, 9.0),
    (34.0, 1.0),
    (34.0, -8.0),
    (-30.0, -8.0),
];
pub const LEG_DOWN: f32 = -8.0 / SCALE;
pub const LEG_W: f32 = 8.0 / SCALE;
pub const LEG_H: f32 = 34.0 / SCALE;
pub const TERRAIN_STEP: f32 = 14.0 / SCALE;
pub const TERRAIN_LENGTH: usize = 200;
pub const TERRAIN_HEIGHT: f32 = 400.0 / SCALE / 4.0;
pub const TERRAIN_GRASS: usize = 10;
pub const TERRAIN_STARTPAD: usize = 20;
pub const FRICTION: f32 = 2.5;
pub const WALKER_SEPARATION: usize = 10;
/// Hip joint limits (rad), relative to the 0.05 rad spawn angle.
pub const HIP_LIMITS: [f32; 2] = [-0.8, 1.1];
/// Knee joint limits (rad).
pub const KNEE_LIMITS: [f32; 2] = [-1.6, -0.1];
/// Extra height of the joint-consistent spawn (see the module docs).
const SPAWN_LIFT: f32 = -2.0 * LEG_DOWN;
/// The first value of a snapshot: bumped when the state's layout changes. Snapshots
/// before the calibration began with the walker count (2 to 16), never this.
const SNAPSHOT_FORMAT: u32 = 1_000_002;
/// Velocity-motor damping factor: large, so the soft motor acts like Box2D's hard one.
const MOTOR_FACTOR: f32 = 1.0e4;

/// Settings of a Multiwalker instance.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MultiwalkerParams {
    pub n_walkers: usize,
    /// Weight of the package's forward progress (PettingZoo 1.0; the paper 5).
    pub forward_reward: f32,
    pub fall_reward: f32,
    pub terminate_reward: f32,
    /// Solver iterations (substeps) per step (rapier's default 4; calibrated 3).
    pub solver_iterations: usize,
    /// Gauss–Seidel passes per solver iteration (rapier's default 1; calibrated 8). More
    /// passes let a motor move a leg against the hull's weight (a 20:1 mass ratio) as
    /// far as Box2D's 180 velocity iterations do; fewer than 4 let the joint limits give
    /// way (see the tests).
    pub pgs_iterations: usize,
    /// Where the walkers start (see [`Spawn`]).
    pub spawn: Spawn,
    /// Further solver settings, for calibration studies.
    pub tuning: SolverTuning,
}

impl MultiwalkerParams {
    pub fn paper(n_walkers: usize) -> Self {
        Self {
            n_walkers,
            forward_reward: 5.0,
            fall_reward: -10.0,
            terminate_reward: -100.0,
            solver_iterations: 3,
            pgs_iterations: 8,
            spawn: Spawn::Settled,
            tuning: SolverTuning::default(),
        }
    }

    /// The port before its calibration against Box2D (`physics = "rapier_uncalibrated"`):
    /// the lifted spawn and 4 × 4 solver passes.
    pub fn uncalibrated(n_walkers: usize) -> Self {
        Self {
            solver_iterations: 4,
            pgs_iterations: 4,
            spawn: Spawn::Lifted,
            ..Self::paper(n_walkers)
        }
    }

    /// Package length, metres: PettingZoo's normaliser of relative positions.
    pub fn package_length(&self) -> f32 {
        240.0 / SCALE * self.n_walkers as f32 / 1.75
    }
}

/// One walker's bodies, colliders and joints. Legs and joints in the order
/// `[upper L, lower L, upper R, lower R]` / `[hip L, knee L, hip R, knee R]`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Walker {
    hull: RigidBodyHandle,
    hull_collider: ColliderHandle,
    legs: [RigidBodyHandle; 4],
    leg_colliders: [ColliderHandle; 4],
    joints: [ImpulseJointHandle; 4],
    /// Reference angle of each joint at spawn (Box2D's referenceAngle).
    reference: [f32; 4],
    /// Lower-leg ground contact, left and right.
    contact: [bool; 2],
    fallen: bool,
    prev_shaping: f32,
    /// PettingZoo's random push of the hull at spawn (N), still to act: Box2D's
    /// ApplyForceToCenter acts during the first step, so the spawn observation is at rest.
    push: f32,
}

/// One Multiwalker instance.
#[derive(serde::Serialize, serde::Deserialize)]
pub struct Multiwalker {
    params: MultiwalkerParams,
    world: PhysicsWorld,
    terrain_x: Vec<f32>,
    terrain_y: Vec<f32>,
    terrain_collider: ColliderHandle,
    walkers: Vec<Walker>,
    package: RigidBodyHandle,
    package_collider: ColliderHandle,
    prev_package_shaping: f32,
    game_over: bool,
}

/// What one step did, in detail (for tests and tools).
#[derive(Debug, Clone, PartialEq)]
pub struct StepReport {
    /// Per-walker rewards before sharing.
    pub rewards: Vec<f32>,
    pub terminated: bool,
    /// Reached the far end (ends the episode without bonus).
    pub finished: bool,
}

impl Multiwalker {
    /// [`Dims::MULTIWALKER`]: the observation layout is in the module's documentation.
    pub const DIMS: Dims = Dims::MULTIWALKER;

    pub fn new(params: MultiwalkerParams) -> Self {
        let mut rng = <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
        let mut m = Self {
            params,
            world: PhysicsWorld::new(),
            terrain_x: Vec::new(),
            terrain_y: Vec::new(),
            terrain_collider: ColliderHandle::invalid(),
            walkers: Vec::new(),
            package: RigidBodyHandle::invalid(),
            package_collider: ColliderHandle::invalid(),
            prev_package_shaping: 0.0,
            game_over: false,
        };
        m.build(&mut rng);
        m
    }

    pub fn params(&self) -> &MultiwalkerParams {
        &self.params
    }

    fn package_shaping(&self) -> f32 {
        self.params.forward_reward * 130.0 * self.world.bodies[self.package].translation().x / SCALE
    }

    /// Joint `j` of walker `w`: angle (rad, relative to its reference) and speed (rad/s).
    pub fn joint_state(&self, w: usize, j: usize) -> (f32, f32) {
        let walker = &self.walkers[w];
        let parent = if j.is_multiple_of(2) {
            walker.hull
        } else {
            walker.legs[j - 1]
        };
        let (b1, b2) = (
            &self.world.bodies[parent],
            &self.world.bodies[walker.legs[j]],
        );
        let angle = wrap(b2.rotation().angle() - b1.rotation().angle() - walker.reference[j]);
        (angle, b2.angvel() - b1.angvel())
    }

    /// Box2D's limit rule ([`SolverTuning::late_limits`]): a joint's limits hold during
    /// a step only when the step starts with the joint at or past one of them.
    fn arm_limits_late(&mut self, slop: f32) {
        for w in 0..self.walkers.len() {
            for j in 0..4 {
                let (angle, _) = self.joint_state(w, j);
                let [lo, hi] = if j.is_multiple_of(2) {
                    HIP_LIMITS
                } else {
                    KNEE_LIMITS
                };
                let handle = self.walkers[w].joints[j];
                let joint = self
                    .world
                    .impulse_joints
                    .get_mut(handle, true)
                    .expect("walker joint");
                if angle <= lo || angle >= hi {
                    joint
                        .data
                        .set_limits(JointAxis::AngX, [lo - slop, hi + slop]);
                } else {
                    joint.data.limit_axes.remove(JointAxesMask::ANG_X);
                }
            }
        }
    }

    /// Sets the motors of every walker from `actions` (N × 4).
    fn apply_actions(&mut self, actions: &[f32]) {
        if let Some(slop) = self.params.tuning.late_limits {
            self.arm_limits_late(slop);
        }
        for (w, walker) in self.walkers.iter().enumerate() {
            for (j, &handle) in walker.joints.iter().enumerate() {
                let a = actions[4 * w + j].clamp(-1.0, 1.0);
                let speed = if j.is_multiple_of(2) {
                    SPEED_HIP
                } else {
                    SPEED_KNEE
                };
                let joint = self
                    .world
                    .impulse_joints
                    .get_mut(handle, true)
                    .expect("walker joint");
                joint
                    .data
                    .set_motor_velocity(JointAxis::AngX, speed * sign(a), MOTOR_FACTOR);
                joint
                    .data
                    .set_motor_max_force(JointAxis::AngX, MOTORS_TORQUE * a.abs());
            }
        }
    }

    /// Reads the contact state after a step: fallen hulls, package on the ground,
    /// lower-leg ground contacts.
    fn read_contacts(&mut self) {
        let package = self.package_collider;
        let hulls: Vec<ColliderHandle> = self.walkers.iter().map(|w| w.hull_collider).collect();
        let other = |pair: &ContactPair, me: ColliderHandle| {
            if pair.collider1 == me {
                pair.collider2
            } else {
                pair.collider1
            }
        };
        for w in 0..self.walkers.len() {
            let hull = self.walkers[w].hull_collider;
            if self
                .world
                .contact_pairs_with(hull)
                .any(|p| p.has_any_active_contact() && other(p, hull) != package)
            {
                self.walkers[w].fallen = true;
            }
            for (side, leg) in [1usize, 3].into_iter().enumerate() {
                let c = self.walkers[w].leg_colliders[leg];
                self.walkers[w].contact[side] = self
                    .world
                    .contact_pairs_with(c)
                    .any(|p| p.has_any_active_contact());
            }
        }
        if self
            .world
            .contact_pairs_with(package)
            .any(|p| p.has_any_active_contact() && !hulls.contains(&other(p, package)))
        {
            self.game_over = true;
        }
    }

    /// One step with per-walker rewards (before sharing).
    pub fn step_detailed(&mut self, actions: &[f32]) -> StepReport {
        self.apply_actions(actions);
        for walker in &mut self.walkers {
            if walker.push != 0.0 {
                // A force for one 1/50 s step: an impulse of F/50.
                let impulse = Vector::new(std::mem::take(&mut walker.push) / FPS, 0.0);
                self.world.bodies[walker.hull].apply_impulse(impulse, true);
            }
        }
        self.world.step();
        self.read_contacts();
        let n = self.walkers.len();
        let mut rewards = vec![0.0f32; n];
        for (w, r) in rewards.iter_mut().enumerate() {
            let angle = self.world.bodies[self.walkers[w].hull].rotation().angle();
            let shaping = -5.0 * angle.abs();
            *r = shaping - self.walkers[w].prev_shaping;
            self.walkers[w].prev_shaping = shaping;
        }
        let package_shaping = self.package_shaping();
        for r in rewards.iter_mut() {
            *r += package_shaping - self.prev_package_shaping;
        }
        self.prev_package_shaping = package_shaping;
        let mut any_fallen = false;
        for (w, r) in rewards.iter_mut().enumerate() {
            if self.walkers[w].fallen {
                *r += self.params.fall_reward;
                any_fallen = true;
            }
        }
        let package_x = self.world.bodies[self.package].translation().x;
        let terminated = any_fallen || self.game_over || package_x < 0.0;
        if terminated {
            for r in rewards.iter_mut() {
                *r += self.params.terminate_reward;
            }
        }
        let finished =
            !terminated && package_x > (TERRAIN_LENGTH - TERRAIN_GRASS) as f32 * TERRAIN_STEP;
        StepReport {
            rewards,
            terminated,
            finished,
        }
    }

    pub fn walker_fallen(&self, w: usize) -> bool {
        self.walkers[w].fallen
    }

    pub fn package_position(&self) -> (f32, f32, f32) {
        let p = &self.world.bodies[self.package];
        (p.translation().x, p.translation().y, p.rotation().angle())
    }

    pub fn hull_position(&self, w: usize) -> (f32, f32, f32) {
        let h = &self.world.bodies[self.walkers[w].hull];
        (h.translation().x, h.translation().y, h.rotation().angle())
    }

    /// Moves the package by (dx, dy) without changing its velocity.
    #[cfg(test)]
    fn shift_package(&mut self, dx: f32, dy: f32) {
        let p = &mut self.world.bodies[self.package];
        let t = p.translation() + Vector::new(dx, dy);
        p.set_translation(t, true);
    }

    /// Sets the package's velocity, linear (m/s) and angular (rad/s): physics, not a
    /// teleport, brings it down.
    #[cfg(test)]
    fn push_package(&mut self, vx: f32, vy: f32, angvel: f32) {
        let p = &mut self.world.bodies[self.package];
        p.set_linvel(Vector::new(vx, vy), true);
        p.set_angvel(angvel, true);
    }

    /// Terrain vertices.
    pub fn terrain(&self) -> (&[f32], &[f32]) {
        (&self.terrain_x, &self.terrain_y)
    }

    /// Every body's outline in world coordinates: `(kind, vertices)`, kind 0 terrain is
    /// not included; 1 hull, 2 leg, 3 package.
    pub fn outlines(&self) -> Vec<(u8, Vec<(f32, f32)>)> {
        let mut out = Vec::new();
        let mut push = |kind: u8, handle: ColliderHandle| {
            let c = &self.world.colliders[handle];
            let pose = c.position();
            let local: Vec<Vector> = if let Some(poly) = c.shape().as_convex_polygon() {
                poly.points().to_vec()
            } else if let Some(b) = c.shape().as_cuboid() {
                let h = b.half_extents;
                vec![
                    Vector::new(-h.x, -h.y),
                    Vector::new(h.x, -h.y),
                    Vector::new(h.x, h.y),
                    Vector::new(-h.x, h.y),
                ]
            } else {
                Vec::new()
            };
            out.push((
                kind,
                local
                    .iter()
                    .map(|&v| {
                        let p = *pose * v;
                        (p.x, p.y)
                    })
                    .collect(),
            ));
        };
        for w in &self.walkers {
            push(1, w.hull_collider);
            for &l in &w.leg_colliders {
                push(2, l);
            }
        }
        push(3, self.package_collider);
        out
    }
}

impl Environment for Multiwalker {
    fn n_agents(&self) -> usize {
        self.params.n_walkers
    }
    fn dims(&self) -> Dims {
        Self::DIMS
    }
    fn reset(&mut self, rng: &mut ChaCha8Rng) {
        self.build(rng);
    }
    fn step(&mut self, controls: &[f32], _rng: &mut ChaCha8Rng) -> (f32, bool) {
        let report = self.step_detailed(controls);
        let shared = report.rewards.iter().sum::<f32>() / report.rewards.len() as f32;
        (shared, report.terminated || report.finished)
    }
    fn observe(&self, agent: usize, out: &mut [f32]) {
        let walker = &self.walkers[agent];
        let hull = &self.world.bodies[walker.hull];
        let v = hull.linvel();
        out[0] = hull.rotation().angle();
        out[1] = 2.0 * hull.angvel() / FPS;
        out[2] = 0.3 * v.x * (600.0 / SCALE) / FPS;
        out[3] = 0.3 * v.y * (400.0 / SCALE) / FPS;
        for side in 0..2 {
            let (hip_a, hip_s) = self.joint_state(agent, 2 * side);
            let (knee_a, knee_s) = self.joint_state(agent, 2 * side + 1);
            let o = 4 + 5 * side;
            out[o] = hip_a;
            out[o + 1] = hip_s / SPEED_HIP;
            out[o + 2] = knee_a + 1.0;
            out[o + 3] = knee_s / SPEED_KNEE;
            out[o + 4] = walker.contact[side] as u8 as f32;
        }
        let (px, py, pa) = self.package_position();
        let len = self.params.package_length();
        out[14] = (px - hull.translation().x) / len;
        out[15] = (py - hull.translation().y) / len;
        out[16] = pa;
    }
    fn payload(&self, agent: usize) -> [f32; 4] {
        let hull = &self.world.bodies[self.walkers[agent].hull];
        let (p, v) = (hull.translation(), hull.linvel());
        [p.x, p.y, v.x, v.y]
    }
    fn snapshot(&self) -> Vec<u8> {
        postcard::to_allocvec(&(SNAPSHOT_FORMAT, self)).expect("environment state serialises")
    }
    /// Refuses a state of another format (a snapshot of the port before its
    /// calibration starts with its walker count) or of other settings than this
    /// instance's (a checkpoint made under another `physics`).
    fn restore(&mut self, bytes: &[u8]) -> Result<(), EnvError> {
        let undecodable =
            |what: String| EnvError::Undecodable(format!("Multiwalker state: {what}"));
        let (format, rest) =
            postcard::take_from_bytes::<u32>(bytes).map_err(|e| undecodable(e.to_string()))?;
        if format != SNAPSHOT_FORMAT {
            return Err(undecodable(format!(
                "made by another version of the port (format {format}, this build reads {SNAPSHOT_FORMAT}); start the run afresh"
            )));
        }
        let restored: Self = postcard::from_bytes(rest).map_err(|e| undecodable(e.to_string()))?;
        if restored.params != self.params {
            return Err(undecodable(format!(
                "made with other settings ({:?}) than this run's ({:?})",
                restored.params, self.params
            )));
        }
        *self = restored;
        Ok(())
    }
    fn episode_facts(&self) -> EpisodeFacts {
        EpisodeFacts {
            displacement: self.package_position().0 - Self::spawn_package_x(self.params.n_walkers),
            fallen: self.walkers.iter().filter(|w| w.fallen).count() as u32,
        }
    }
    fn trace_columns(&self) -> Vec<String> {
        let mut c = vec!["package_x".to_string()];
        c.extend((0..self.params.n_walkers).map(|w| format!("hull_x{w}")));
        c
    }
    fn trace(&self) -> Vec<f32> {
        let mut v = vec![self.package_position().0];
        v.extend((0..self.params.n_walkers).map(|w| self.hull_position(w).0));
        v
    }
    fn frame_svg(&self, caption: &str) -> Option<String> {
        Some(render::svg(self, caption))
    }
}

fn sign(x: f32) -> f32 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

fn wrap(a: f32) -> f32 {
    let tau = std::f32::consts::TAU;
    (a + std::f32::consts::PI).rem_euclid(tau) - std::f32::consts::PI
}

#[cfg(test)]
mod tests;
