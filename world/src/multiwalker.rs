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
//! - Spawn pose: PettingZoo places each upper leg 0.53 m below its hip anchor and lets
//!   Box2D pull the joint together; rapier would launch the walker. Here the legs are
//!   where PettingZoo puts them and the hull sits at their hip anchors (0.53 m higher),
//!   with the package raised by the same amount, so the drop onto the hulls is the same.
//! - Solver: rapier's TGS solver with 4 substeps of 4 Gauss–Seidel passes, not Box2D's
//!   180 velocity / 60 position iterations. With rapier's default single pass the joint
//!   limits give way under the heavy hull (a 20:1 mass ratio to the legs): 14 % of
//!   joint-steps under random actions end more than 0.05 rad past a limit, worst 0.86
//!   rad; with 4 passes 0.25 %, worst 0.17 rad. Motors are velocity motors with a large
//!   damping factor, their force capped at 80·|a| (checked: an unloaded joint reaches its
//!   target speed in a few steps).
//! - The terrain is one polyline collider instead of 199 edge fixtures (same vertices).
//! - No 1e-3 Gaussian noise on the package angle (the observation is deterministic).
//! - Contacts are read from rapier's active contact pairs after each step (state), not
//!   Box2D's begin/end callbacks; a fallen walker stays fallen until the reset.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier2d::prelude::*;

use crate::env::{Dims, Environment, EpisodeFacts};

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
    /// Solver iterations (substeps) per step (rapier's default 4).
    pub solver_iterations: usize,
    /// Gauss–Seidel passes per solver iteration (rapier's default 1). 4 keeps the joint
    /// limits hard under the 20:1 hull-to-leg mass ratio (see the tests).
    pub pgs_iterations: usize,
}

impl MultiwalkerParams {
    pub fn paper(n_walkers: usize) -> Self {
        Self {
            n_walkers,
            forward_reward: 5.0,
            fall_reward: -10.0,
            terminate_reward: -100.0,
            solver_iterations: 4,
            pgs_iterations: 4,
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

fn groups_of_walker(i: usize) -> InteractionGroups {
    // Bit 0: terrain and package. Bit i+1: walker i, which does not collide with itself.
    let own = Group::from_bits_truncate(1 << (i + 1));
    InteractionGroups::new(own, Group::ALL.difference(own), InteractionTestMode::And)
}

fn shared_groups() -> InteractionGroups {
    InteractionGroups::new(Group::GROUP_1, Group::ALL, InteractionTestMode::And)
}

impl Multiwalker {
    /// Hull angle and velocities (4), two legs' joints and contact (10), the package
    /// relative to the hull (3); torques of four joints.
    pub const DIMS: Dims = Dims {
        obs: 17,
        control: 4,
    };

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

    /// PettingZoo's non-hardcore terrain: flat start pad, then a mean-reverting random
    /// walk held for one step every 5–9 steps. Random draws in PettingZoo's order.
    pub fn generate_terrain(rng: &mut ChaCha8Rng) -> (Vec<f32>, Vec<f32>) {
        let (mut xs, mut ys) = (
            Vec::with_capacity(TERRAIN_LENGTH),
            Vec::with_capacity(TERRAIN_LENGTH),
        );
        let mut velocity = 0.0f32;
        let mut y = TERRAIN_HEIGHT;
        let mut counter = TERRAIN_STARTPAD;
        let mut oneshot = false;
        for i in 0..TERRAIN_LENGTH {
            xs.push(i as f32 * TERRAIN_STEP);
            if !oneshot {
                velocity = 0.8 * velocity + 0.01 * sign(TERRAIN_HEIGHT - y);
                if i > TERRAIN_STARTPAD {
                    velocity += rng.random_range(-1.0f32..1.0) / SCALE;
                }
                y += velocity;
            }
            oneshot = false;
            ys.push(y);
            counter -= 1;
            if counter == 0 {
                counter = rng.random_range(TERRAIN_GRASS / 2..TERRAIN_GRASS);
                oneshot = true;
            }
        }
        (xs, ys)
    }

    /// Where walker i's hull spawns.
    fn spawn_hull_x(i: usize) -> f32 {
        TERRAIN_STEP * TERRAIN_STARTPAD as f32 / 2.0 + (WALKER_SEPARATION * i) as f32 * TERRAIN_STEP
    }

    /// Where the package spawns: above the hulls' mean x.
    pub fn spawn_package_x(n: usize) -> f32 {
        (0..n).map(|i| Self::spawn_hull_x(i) / n as f32).sum()
    }

    /// Builds a fresh world: terrain, walkers, package, the one-time push.
    fn build(&mut self, rng: &mut ChaCha8Rng) {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, -10.0);
        world.integration_parameters.dt = 1.0 / FPS;
        world.integration_parameters.num_solver_iterations = self.params.solver_iterations;
        world.integration_parameters.num_internal_pgs_iterations = self.params.pgs_iterations;
        world.integration_parameters.max_ccd_substeps = 0;

        let (xs, ys) = Self::generate_terrain(rng);
        let ground = world.bodies.insert(RigidBodyBuilder::fixed());
        let vertices: Vec<Vector> = xs
            .iter()
            .zip(&ys)
            .map(|(&x, &y)| Vector::new(x, y))
            .collect();
        let terrain_collider = world.colliders.insert_with_parent(
            ColliderBuilder::polyline(vertices, None)
                .friction(FRICTION)
                .friction_combine_rule(CoefficientCombineRule::GeometricMean)
                .collision_groups(shared_groups()),
            ground,
            &mut world.bodies,
        );

        let n = self.params.n_walkers;
        let init_y = TERRAIN_HEIGHT + 2.0 * LEG_H + SPAWN_LIFT;
        let mut walkers = Vec::with_capacity(n);
        let mean_x = Self::spawn_package_x(n);
        for i in 0..n {
            let init_x = Self::spawn_hull_x(i);
            let push = rng.random_range(-5.0f32..5.0);
            walkers.push(Self::build_walker(&mut world, i, init_x, init_y, push));
        }
        let half_len = 120.0 / SCALE * n as f32 / 1.75;
        let package = world
            .bodies
            .insert(RigidBodyBuilder::dynamic().translation(Vector::new(
                mean_x,
                TERRAIN_HEIGHT + 3.0 * LEG_H + SPAWN_LIFT,
            )));
        let package_collider = world.colliders.insert_with_parent(
            ColliderBuilder::cuboid(half_len, 5.0 / SCALE)
                .density(1.0)
                .friction(0.5)
                .friction_combine_rule(CoefficientCombineRule::GeometricMean)
                .restitution(0.0)
                .collision_groups(shared_groups()),
            package,
            &mut world.bodies,
        );
        self.world = world;
        self.terrain_x = xs;
        self.terrain_y = ys;
        self.terrain_collider = terrain_collider;
        self.walkers = walkers;
        self.package = package;
        self.package_collider = package_collider;
        self.game_over = false;
        self.prev_package_shaping = self.package_shaping();
        for k in 0..n {
            let angle = self.world.bodies[self.walkers[k].hull].rotation().angle();
            self.walkers[k].prev_shaping = -5.0 * angle.abs();
        }
    }

    fn build_walker(
        world: &mut PhysicsWorld,
        i: usize,
        init_x: f32,
        init_y: f32,
        push: f32,
    ) -> Walker {
        let groups = groups_of_walker(i);
        let hull_points: Vec<Vector> = HULL_POLY
            .iter()
            .map(|&(x, y)| Vector::new(x / SCALE, y / SCALE))
            .collect();
        let hull = world
            .bodies
            .insert(RigidBodyBuilder::dynamic().translation(Vector::new(init_x, init_y)));
        // convex_hull, not convex_polyline: HULL_POLY is clockwise.
        let hull_collider = world.colliders.insert_with_parent(
            ColliderBuilder::convex_hull(&hull_points)
                .expect("the hull outline is convex")
                .density(5.0)
                .friction(0.1)
                .friction_combine_rule(CoefficientCombineRule::GeometricMean)
                .restitution(0.0)
                .collision_groups(groups),
            hull,
            &mut world.bodies,
        );

        let mut legs = [RigidBodyHandle::invalid(); 4];
        let mut leg_colliders = [ColliderHandle::invalid(); 4];
        let mut joints = [ImpulseJointHandle::invalid(); 4];
        let mut reference = [0.0f32; 4];
        for (side, s) in [(0usize, -1.0f32), (1, 1.0)] {
            let angle = 0.05 * s;
            let rot = Rotation::new(angle);
            // The hip anchor, and the legs hanging from it at `angle` (joint-consistent).
            let hip = Vector::new(init_x, init_y + LEG_DOWN);
            let upper_c = hip - rot * Vector::new(0.0, LEG_H / 2.0);
            let knee = upper_c + rot * Vector::new(0.0, -LEG_H / 2.0);
            let lower_c = knee - rot * Vector::new(0.0, LEG_H / 2.0);
            for (k, (centre, half_w)) in [(upper_c, LEG_W / 2.0), (lower_c, 0.8 * LEG_W / 2.0)]
                .into_iter()
                .enumerate()
            {
                let body = world.bodies.insert(
                    RigidBodyBuilder::dynamic()
                        .translation(centre)
                        .rotation(angle),
                );
                leg_colliders[2 * side + k] = world.colliders.insert_with_parent(
                    ColliderBuilder::cuboid(half_w, LEG_H / 2.0)
                        .density(1.0)
                        .friction(0.2)
                        .friction_combine_rule(CoefficientCombineRule::GeometricMean)
                        .restitution(0.0)
                        .collision_groups(groups),
                    body,
                    &mut world.bodies,
                );
                legs[2 * side + k] = body;
            }
            let mut hip_joint = RevoluteJointBuilder::new()
                .local_anchor1(Vector::new(0.0, LEG_DOWN))
                .local_anchor2(Vector::new(0.0, LEG_H / 2.0))
                .limits(HIP_LIMITS)
                .motor_model(MotorModel::ForceBased)
                .motor_velocity(0.0, MOTOR_FACTOR)
                .motor_max_force(0.0)
                .contacts_enabled(false)
                .build();
            // Box2D's referenceAngle: the joint reads 0 at the spawn angle.
            hip_joint.data.local_frame2.rotation = Rotation::new(-angle);
            joints[2 * side] = world
                .impulse_joints
                .insert(hull, legs[2 * side], hip_joint, true);
            reference[2 * side] = angle;
            let knee_joint = RevoluteJointBuilder::new()
                .local_anchor1(Vector::new(0.0, -LEG_H / 2.0))
                .local_anchor2(Vector::new(0.0, LEG_H / 2.0))
                .limits(KNEE_LIMITS)
                .motor_model(MotorModel::ForceBased)
                .motor_velocity(0.0, MOTOR_FACTOR)
                .motor_max_force(0.0)
                .contacts_enabled(false)
                .build();
            joints[2 * side + 1] =
                world
                    .impulse_joints
                    .insert(legs[2 * side], legs[2 * side + 1], knee_joint, true);
        }
        Walker {
            hull,
            hull_collider,
            legs,
            leg_colliders,
            joints,
            reference,
            contact: [false; 2],
            fallen: false,
            prev_shaping: 0.0,
            push,
        }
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

    /// Sets the motors of every walker from `actions` (N × 4).
    fn apply_actions(&mut self, actions: &[f32]) {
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

    /// Moves the package by (dx, dy) without changing its velocity (for tests).
    pub fn shift_package(&mut self, dx: f32, dy: f32) {
        let p = &mut self.world.bodies[self.package];
        let t = p.translation() + Vector::new(dx, dy);
        p.set_translation(t, true);
    }

    /// Sets the package's velocity, linear (m/s) and angular (rad/s), for tests that let
    /// physics, not a teleport, bring it down.
    pub fn push_package(&mut self, vx: f32, vy: f32, angvel: f32) {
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
    crate::postcard_state!();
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
        Some(crate::render::svg(self, caption))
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
mod tests {
    use super::*;
    use crate::controllers::hold;
    use rand::SeedableRng;

    fn env(seed: u64, n: usize) -> (Multiwalker, ChaCha8Rng) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut m = Multiwalker::new(MultiwalkerParams::paper(n));
        m.reset(&mut rng);
        (m, rng)
    }

    /// rapier's own reading of joint j of walker w.
    fn rapier_angle(m: &Multiwalker, w: usize, j: usize) -> f32 {
        let joint = m.world.impulse_joints.get(m.walkers[w].joints[j]).unwrap();
        let (b1, b2) = (
            &m.world.bodies[joint.body1()],
            &m.world.bodies[joint.body2()],
        );
        joint
            .data
            .as_revolute()
            .unwrap()
            .angle(b1.rotation(), b2.rotation())
    }

    #[test]
    fn joint_angles_stay_inside_their_limits_under_random_actions() {
        let (mut m, mut rng) = env(1, 3);
        let (mut worst, mut beyond, mut total) = (0.0f32, 0, 0);
        for _ in 0..3000 {
            let a: Vec<f32> = (0..12).map(|_| rng.random_range(-1.0..1.0)).collect();
            let r = m.step_detailed(&a);
            for w in 0..3 {
                for j in 0..4 {
                    let (angle, _) = m.joint_state(w, j);
                    assert!(
                        (angle - rapier_angle(&m, w, j)).abs() < 1e-4,
                        "angle readings disagree"
                    );
                    let [lo, hi] = if j.is_multiple_of(2) {
                        HIP_LIMITS
                    } else {
                        KNEE_LIMITS
                    };
                    let past = (lo - angle).max(angle - hi);
                    worst = worst.max(past);
                    beyond += (past > 0.05) as usize;
                    total += 1;
                }
            }
            if r.terminated || r.finished {
                m.reset(&mut rng);
            }
        }
        // Hard in practice: under 1 % of joint-steps more than 3° past, never 12°.
        assert!(worst < 0.2, "a joint went {worst:.3} rad past its limit");
        assert!(
            (beyond as f64) < 0.01 * total as f64,
            "{beyond} of {total} joint-steps past a limit by > 0.05 rad"
        );
    }

    #[test]
    fn unloaded_joint_reaches_its_commanded_speed_within_a_few_steps() {
        // At spawn the walkers hang in the air for about half a second: no load on the legs.
        for (j, target) in [(0usize, SPEED_HIP), (1, -SPEED_KNEE), (3, -SPEED_KNEE)] {
            let (mut m, _) = env(2, 3);
            let mut a = vec![0.0f32; 12];
            a[j] = target.signum();
            let mut reached = None;
            for t in 1..=8 {
                m.step_detailed(&a);
                let (_, speed) = m.joint_state(0, j);
                if (speed - target).abs() < 0.1 * target.abs() {
                    reached = Some(t);
                    break;
                }
            }
            assert!(
                reached.is_some_and(|t| t <= 5),
                "joint {j} did not reach {target} rad/s within 5 steps ({reached:?})"
            );
        }
    }

    #[test]
    fn zero_torque_lets_the_legs_fold_and_a_walker_falls() {
        let (mut m, _) = env(3, 3);
        let mut fell = false;
        for _ in 0..200 {
            let r = m.step_detailed(&[0.0; 12]);
            if r.terminated {
                fell = (0..3).any(|w| m.walker_fallen(w));
                break;
            }
        }
        assert!(fell, "with no torque some walker must fall");
    }

    /// Steps `steps` times with every walker holding its standing pose.
    fn stand(m: &mut Multiwalker, steps: usize) -> Vec<f32> {
        let mut obs = [0.0f32; 17];
        let mut a = vec![0.0f32; 4 * m.n_agents()];
        for _ in 0..steps {
            for w in 0..m.n_agents() {
                m.observe(w, &mut obs);
                a[4 * w..4 * w + 4].copy_from_slice(&hold(&obs));
            }
            assert!(!m.step_detailed(&a).terminated);
        }
        a
    }

    #[test]
    fn package_on_the_ground_ends_the_episode_with_minus_100_for_everyone() {
        let (mut m, _) = env(4, 3);
        let a = stand(&mut m, 60);
        // Drop the package straight down to the ground (through the legs).
        let (_, py, _) = m.package_position();
        m.shift_package(0.0, TERRAIN_HEIGHT + 0.17 - py);
        let r = m.step_detailed(&a);
        assert!(r.terminated);
        assert!(
            (0..3).all(|w| !m.walker_fallen(w)),
            "ended by the package, not a fall"
        );
        for (w, reward) in r.rewards.iter().enumerate() {
            assert!((*reward + 100.0).abs() < 5.0, "walker {w}: {reward}");
        }
    }

    /// The 17 values at spawn, as PettingZoo's `multiwalker_v9` gives them with its sensor
    /// noise off (`world/tests/pettingzoo_spawn.py`, pettingzoo 1.24.3 on box2d-py 2.3.5,
    /// its 31 values less lidar and neighbours): at rest, hips at their reference angle,
    /// knees at 0 (so + 1), no ground contact, the package's centre over the middle
    /// walker at a height of 0.0826 (N = 3) / 0.0413 (N = 6) package lengths.
    #[test]
    fn spawn_observation_is_pettingzoos() {
        let pettingzoo: [(usize, &[f32]); 2] = [
            (3, &[0.340278, 0.0, -0.340278]),
            (
                6,
                &[
                    0.425347, 0.255208, 0.085069, -0.085069, -0.255208, -0.425347,
                ],
            ),
        ];
        let package_y = [0.082639f32, 0.041319];
        for (k, (n, package_x)) in pettingzoo.into_iter().enumerate() {
            for seed in [1, 2] {
                let (m, _) = env(seed, n);
                let mut obs = [f32::NAN; 17];
                for (w, px) in package_x.iter().enumerate() {
                    m.observe(w, &mut obs);
                    let mut expected = [0.0f32; 17];
                    expected[6] = 1.0;
                    expected[11] = 1.0;
                    expected[14] = *px;
                    expected[15] = package_y[k];
                    for i in 0..17 {
                        assert!(
                            (obs[i] - expected[i]).abs() < 1e-5,
                            "N = {n}, seed {seed}, walker {w}, value {i}: {} vs PettingZoo's {}",
                            obs[i],
                            expected[i]
                        );
                    }
                }
            }
        }
    }

    /// The package thrown forward off the hulls (a velocity, no teleport): physics brings
    /// its front down past the front walker; it falls, touches the terrain, and that contact (not a fallen walker) ends the
    /// episode with −100 for everyone, as PettingZoo's contact listener does.
    #[test]
    fn package_thrown_off_the_hulls_falls_onto_the_terrain_and_ends_the_episode() {
        let (mut m, _) = env(4, 3);
        stand(&mut m, 60);
        m.push_package(8.0, 4.0, 0.0);
        let mut obs = [0.0f32; 17];
        let mut a = vec![0.0f32; 12];
        for step in 0..200 {
            for w in 0..3 {
                m.observe(w, &mut obs);
                a[4 * w..4 * w + 4].copy_from_slice(&hold(&obs));
            }
            let r = m.step_detailed(&a);
            if r.terminated {
                assert!(
                    step > 5,
                    "it must fall, not start on the ground: step {step}"
                );
                assert!(m.game_over, "ended by the package's contact");
                assert!((0..3).all(|w| !m.walker_fallen(w)), "no walker fell");
                for (w, reward) in r.rewards.iter().enumerate() {
                    assert!((*reward + 100.0).abs() < 5.0, "walker {w}: {reward}");
                }
                // The package's end is down at the terrain, well below where the hulls
                // carried it.
                let (_, _, angle) = m.package_position();
                assert!(angle.abs() > 0.05, "tipped: angle {angle}");
                return;
            }
        }
        panic!("the thrown package never reached the ground");
    }

    /// Box2D's mass of a polygon of density ρ: ρ·area; its rotational inertia about the
    /// centroid: ρ·∫(x² + y²) over the polygon minus the parallel-axis term m·|c|²
    /// (b2PolygonShape::ComputeMass, then b2Body::ResetMassData). Computed here from
    /// PettingZoo's pixel constants, independently of how the bodies are built.
    fn box2d_mass_and_inertia(poly: &[(f32, f32)], density: f64) -> (f64, f64) {
        let (mut area, mut cx, mut cy, mut i_origin) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for k in 0..poly.len() {
            let (x0, y0) = (poly[k].0 as f64, poly[k].1 as f64);
            let (x1, y1) = (
                poly[(k + 1) % poly.len()].0 as f64,
                poly[(k + 1) % poly.len()].1 as f64,
            );
            let cross = x0 * y1 - x1 * y0;
            area += cross / 2.0;
            cx += (x0 + x1) * cross / 6.0;
            cy += (y0 + y1) * cross / 6.0;
            i_origin += cross * (x0 * x0 + x0 * x1 + x1 * x1 + y0 * y0 + y0 * y1 + y1 * y1) / 12.0;
        }
        let (cx, cy) = (cx / area, cy / area);
        let mass = density * area.abs();
        let inertia = density * i_origin.abs() - mass * (cx * cx + cy * cy);
        (mass, inertia)
    }

    fn rect(half_w: f32, half_h: f32) -> Vec<(f32, f32)> {
        vec![
            (-half_w, -half_h),
            (half_w, -half_h),
            (half_w, half_h),
            (-half_w, half_h),
        ]
    }

    #[test]
    fn masses_and_inertias_are_box2ds_density_times_shape() {
        let (m, _) = env(1, 3);
        let hull: Vec<(f32, f32)> = HULL_POLY
            .iter()
            .map(|&(x, y)| (x / SCALE, y / SCALE))
            .collect();
        let expect = [
            (
                m.walkers[0].hull,
                box2d_mass_and_inertia(&hull, 5.0),
                "hull",
            ),
            (
                m.walkers[0].legs[0],
                box2d_mass_and_inertia(&rect(LEG_W / 2.0, LEG_H / 2.0), 1.0),
                "upper leg",
            ),
            (
                m.walkers[0].legs[1],
                box2d_mass_and_inertia(&rect(0.8 * LEG_W / 2.0, LEG_H / 2.0), 1.0),
                "lower leg",
            ),
            (
                m.package,
                box2d_mass_and_inertia(&rect(120.0 / SCALE * 3.0 / 1.75, 5.0 / SCALE), 1.0),
                "package",
            ),
        ];
        for (body, (mass, inertia), what) in expect {
            let props = m.world.bodies[body].mass_properties();
            let got_mass = props.local_mprops.mass() as f64;
            let got_inertia = props.local_mprops.principal_inertia() as f64;
            assert!(
                (got_mass - mass).abs() / mass < 1e-4,
                "{what}: mass {got_mass} vs {mass}"
            );
            assert!(
                (got_inertia - inertia).abs() / inertia < 1e-3,
                "{what}: inertia {got_inertia} vs {inertia}"
            );
        }
        // Hand check of the hull: 64 × 17 px less the 28 × 8 px corner triangle, 976 px²,
        // at density 5.
        let (hull_mass, _) = box2d_mass_and_inertia(&hull, 5.0);
        assert!(
            (hull_mass - 5.0 * 976.0 / 900.0).abs() < 1e-4,
            "{hull_mass}"
        );
    }

    #[test]
    fn a_fallen_walker_gets_minus_10_and_everyone_minus_100() {
        let (mut m, _) = env(5, 3);
        let a = stand(&mut m, 30);
        let hull = m.walkers[1].hull;
        let x = m.world.bodies[hull].translation().x;
        m.world.bodies[hull].set_translation(Vector::new(x, TERRAIN_HEIGHT + 0.1), true);
        // The same step with both penalties set to 0: the shaping part of each reward.
        let mut twin = Multiwalker::new(MultiwalkerParams::paper(3));
        twin.restore(&m.snapshot()).unwrap();
        twin.params.fall_reward = 0.0;
        twin.params.terminate_reward = 0.0;
        let r = m.step_detailed(&a);
        assert!(r.terminated && !r.finished);
        let t = twin.step_detailed(&a);
        assert!(t.terminated, "the twin falls too, only unpenalised");
        for (w, (with, without)) in r.rewards.iter().zip(&t.rewards).enumerate() {
            let penalty = with - without;
            let expected = if w == 1 { -110.0 } else { -100.0 };
            assert!((penalty - expected).abs() < 1e-3, "walker {w}: {penalty}");
        }
    }

    #[test]
    fn package_behind_the_start_ends_the_episode_and_the_far_end_finishes_it() {
        let (mut m, _) = env(7, 3);
        let a = stand(&mut m, 20);
        let mut behind = Multiwalker::new(MultiwalkerParams::paper(3));
        behind.restore(&m.snapshot()).unwrap();
        let px = behind.package_position().0;
        behind.shift_package(-px - 0.5, 0.0);
        let r = behind.step_detailed(&a);
        assert!(r.terminated, "package x < 0 ends the episode");
        assert!(r.rewards.iter().all(|&x| x < -90.0), "{:?}", r.rewards);

        let far_end = (TERRAIN_LENGTH - TERRAIN_GRASS) as f32 * TERRAIN_STEP;
        // Just short of the far end, nothing ends; beyond it the episode is finished, no
        // bonus and no penalty (only the forward shaping of the move).
        let mut short = Multiwalker::new(MultiwalkerParams::paper(3));
        short.restore(&m.snapshot()).unwrap();
        let px = short.package_position().0;
        short.shift_package(far_end - px - 0.5, 0.0);
        let r = short.step_detailed(&a);
        assert!(!r.finished);
        m.shift_package(far_end - px + 0.5, 0.0);
        let r = m.step_detailed(&a);
        assert!(r.finished && !r.terminated, "{r:?}");
        assert!(r.rewards.iter().all(|&x| x > 0.0), "{:?}", r.rewards);
    }

    #[test]
    fn the_shared_reward_is_the_mean_over_walkers() {
        let (mut a, mut rng) = env(8, 3);
        let mut b = Multiwalker::new(MultiwalkerParams::paper(3));
        b.restore(&a.snapshot()).unwrap();
        let actions: Vec<f32> = (0..12).map(|k| ((k * 7) % 5) as f32 / 4.0 - 0.5).collect();
        for _ in 0..20 {
            let detailed = a.step_detailed(&actions);
            let (shared, terminated) = Environment::step(&mut b, &actions, &mut rng);
            let mean = detailed.rewards.iter().sum::<f32>() / 3.0;
            assert!((shared - mean).abs() < 1e-5, "{shared} vs {mean}");
            assert_eq!(terminated, detailed.terminated || detailed.finished);
            if terminated {
                break;
            }
        }
    }

    #[test]
    fn hull_on_the_ground_marks_that_walker_fallen() {
        let (mut m, _) = env(5, 3);
        let hull = m.walkers[1].hull;
        let x = m.world.bodies[hull].translation().x;
        m.world.bodies[hull].set_translation(Vector::new(x, TERRAIN_HEIGHT + 0.1), true);
        m.step_detailed(&[0.0; 12]);
        assert!(m.walker_fallen(1));
        assert!(!m.walker_fallen(0) && !m.walker_fallen(2));
    }

    #[test]
    fn moving_the_package_forward_pays_the_forward_reward() {
        let (mut m, _) = env(6, 3);
        let a = stand(&mut m, 60);
        let before = m.package_position().0;
        let (h0, h1) = (m.walkers[0].prev_shaping, m.hull_position(0).2);
        assert!((h0 + 5.0 * h1.abs()).abs() < 1e-6);
        m.shift_package(1.0, 0.0);
        let r = m.step_detailed(&a);
        assert!(!r.terminated);
        let dx = m.package_position().0 - before;
        let dshape = -5.0 * m.hull_position(0).2.abs() - h0;
        let expected = dshape + 5.0 * 130.0 * dx / SCALE; // forward_reward = 5
        assert!((dx - 1.0).abs() < 0.05, "package moved {dx}");
        assert!(
            (r.rewards[0] - expected).abs() < 1e-3,
            "{} vs {expected}",
            r.rewards[0]
        );
        assert!((r.rewards[0] - 5.0 * 130.0 / SCALE).abs() < 1.5);
    }

    #[test]
    fn same_seed_same_actions_same_trajectory() {
        let run = || {
            let (mut m, mut rng) = env(7, 3);
            let mut obs = vec![0.0f32; 17 * 3];
            let mut act = ChaCha8Rng::seed_from_u64(99);
            for _ in 0..300 {
                let a: Vec<f32> = (0..12).map(|_| act.random_range(-1.0..1.0)).collect();
                if m.step(&a, &mut rng).1 {
                    m.reset(&mut rng);
                }
            }
            for w in 0..3 {
                m.observe(w, &mut obs[17 * w..17 * (w + 1)]);
            }
            obs
        };
        assert_eq!(run(), run());
    }

    #[test]
    fn pd_hold_keeps_three_walkers_standing_with_the_package_for_300_steps() {
        for seed in 1..=5 {
            let (mut m, _) = env(seed, 3);
            let mut obs = [0.0f32; 17];
            let mut a = [0.0f32; 12];
            for t in 0..300 {
                for w in 0..3 {
                    m.observe(w, &mut obs);
                    a[4 * w..4 * w + 4].copy_from_slice(&hold(&obs));
                }
                let r = m.step_detailed(&a);
                assert!(!r.terminated, "seed {seed}: ended at step {t}");
            }
            // The package still rests on the hulls.
            let (_, py, _) = m.package_position();
            assert!(
                (0..3).all(|w| py > m.hull_position(w).1),
                "seed {seed}: package below a hull"
            );
        }
    }

    #[test]
    fn two_to_eight_walkers_build_and_step() {
        for n in [2, 4, 8] {
            let (mut m, mut rng) = env(8, n);
            assert_eq!(m.n_agents(), n);
            for _ in 0..20 {
                m.step(&vec![0.3; 4 * n], &mut rng);
            }
            let mut o = [0.0f32; 17];
            m.observe(n - 1, &mut o);
            assert!(o.iter().all(|v| v.is_finite()));
        }
    }

    #[test]
    fn terrain_starts_flat_and_stays_near_its_height() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (xs, ys) = Multiwalker::generate_terrain(&mut rng);
        assert_eq!(xs.len(), TERRAIN_LENGTH);
        assert!(ys[..=TERRAIN_STARTPAD].iter().all(|&y| y == TERRAIN_HEIGHT));
        assert!(ys.iter().all(|&y| (y - TERRAIN_HEIGHT).abs() < 2.0));
        assert!(ys.iter().any(|&y| y != TERRAIN_HEIGHT));
    }

    #[test]
    fn snapshot_restore_continues_identically() {
        let (mut a, mut rng) = env(10, 3);
        for _ in 0..30 {
            a.step(&[0.2; 12], &mut rng);
        }
        let mut b = Multiwalker::new(MultiwalkerParams::paper(3));
        b.restore(&a.snapshot()).unwrap();
        let (mut oa, mut ob) = ([0.0f32; 17], [0.0f32; 17]);
        for _ in 0..30 {
            a.step(&[-0.3; 12], &mut rng);
            b.step(&[-0.3; 12], &mut rng);
        }
        a.observe(1, &mut oa);
        b.observe(1, &mut ob);
        assert_eq!(oa, ob);
    }
}
