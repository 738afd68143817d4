//! Building an instance: PettingZoo's terrain, the walkers (hull, legs, joints and
//! their motors), the package, the collision groups and the one-time push.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rapier2d::prelude::*;

use super::*;

fn groups_of_walker(i: usize) -> InteractionGroups {
    // Bit 0: terrain and package. Bit i+1: walker i, which does not collide with itself.
    let own = Group::from_bits_truncate(1 << (i + 1));
    InteractionGroups::new(own, Group::ALL.difference(own), InteractionTestMode::And)
}

fn shared_groups() -> InteractionGroups {
    InteractionGroups::new(Group::GROUP_1, Group::ALL, InteractionTestMode::And)
}

/// Where a walker's hull starts, and its joints' angles from their references.
struct WalkerPose {
    hull: Vector,
    hull_angle: f32,
    joints: [f32; 4],
}

impl Multiwalker {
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
    pub(super) fn spawn_hull_x(i: usize) -> f32 {
        TERRAIN_STEP * TERRAIN_STARTPAD as f32 / 2.0 + (WALKER_SEPARATION * i) as f32 * TERRAIN_STEP
    }

    /// Where the package spawns: above the hulls' mean x.
    pub fn spawn_package_x(n: usize) -> f32 {
        (0..n).map(|i| Self::spawn_hull_x(i) / n as f32).sum()
    }

    /// Builds a fresh world: terrain, walkers, package, the one-time push.
    pub(super) fn build(&mut self, rng: &mut ChaCha8Rng) {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, -10.0);
        world.integration_parameters.dt = 1.0 / FPS;
        world.integration_parameters.num_solver_iterations = self.params.solver_iterations;
        world.integration_parameters.num_internal_pgs_iterations = self.params.pgs_iterations;
        world.integration_parameters.max_ccd_substeps = 0;
        self.params.tuning.apply(&mut world.integration_parameters);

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
        let mut walkers = Vec::with_capacity(n);
        let mean_x = Self::spawn_package_x(n);
        for i in 0..n {
            let push = rng.random_range(-5.0f32..5.0);
            let pose = Self::spawn_pose(self.params.spawn, Self::spawn_hull_x(i));
            let tuning = &self.params.tuning;
            walkers.push(Self::build_walker(&mut world, i, &pose, tuning, push));
        }
        let package_y = match self.params.spawn {
            Spawn::Lifted => TERRAIN_HEIGHT + 3.0 * LEG_H + SPAWN_LIFT,
            Spawn::Settled => TERRAIN_HEIGHT + SETTLED.package_dy,
        };
        let half_len = 120.0 / SCALE * n as f32 / 1.75;
        let package = world
            .bodies
            .insert(RigidBodyBuilder::dynamic().translation(Vector::new(mean_x, package_y)));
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

    /// Walker i's hull at its spawn pose: PettingZoo's polygon, density 5, friction 0.1.
    fn build_hull(
        world: &mut PhysicsWorld,
        groups: InteractionGroups,
        pose: &WalkerPose,
    ) -> (RigidBodyHandle, ColliderHandle) {
        let hull_points: Vec<Vector> = HULL_POLY
            .iter()
            .map(|&(x, y)| Vector::new(x / SCALE, y / SCALE))
            .collect();
        let hull = world.bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(pose.hull)
                .rotation(pose.hull_angle),
        );
        // convex_hull, not convex_polyline: HULL_POLY is clockwise.
        let collider = world.colliders.insert_with_parent(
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
        (hull, collider)
    }

    /// A walker's spawn: its hull's pose and the four joint angles.
    fn spawn_pose(spawn: Spawn, hull_x: f32) -> WalkerPose {
        match spawn {
            Spawn::Lifted => WalkerPose {
                hull: Vector::new(hull_x, TERRAIN_HEIGHT + 2.0 * LEG_H + SPAWN_LIFT),
                hull_angle: 0.0,
                joints: [0.0; 4],
            },
            Spawn::Settled => WalkerPose {
                hull: Vector::new(hull_x + SETTLED.hull_dx, TERRAIN_HEIGHT + SETTLED.hull_dy),
                hull_angle: SETTLED.hull_angle,
                joints: SETTLED.joints,
            },
        }
    }

    /// Walker i: its hull, two legs of two segments each placed by the joint angles
    /// of `pose`, hip and knee joints with their motors (off until the first action).
    fn build_walker(
        world: &mut PhysicsWorld,
        i: usize,
        pose: &WalkerPose,
        tuning: &SolverTuning,
        push: f32,
    ) -> Walker {
        let groups = groups_of_walker(i);
        let (hull, hull_collider) = Self::build_hull(world, groups, pose);

        let mut legs = [RigidBodyHandle::invalid(); 4];
        let mut leg_colliders = [ColliderHandle::invalid(); 4];
        let mut joints = [ImpulseJointHandle::invalid(); 4];
        let mut reference = [0.0f32; 4];
        let hull_rot = Rotation::new(pose.hull_angle);
        for (side, s) in [(0usize, -1.0f32), (1, 1.0)] {
            // Box2D's referenceAngle: PettingZoo creates the legs at ±0.05 rad.
            let angle = 0.05 * s;
            let upper_angle = pose.hull_angle + angle + pose.joints[2 * side];
            let lower_angle = upper_angle + pose.joints[2 * side + 1];
            let (upper_rot, lower_rot) = (Rotation::new(upper_angle), Rotation::new(lower_angle));
            // Down the chain from the hip anchor: joint-consistent, whatever the angles.
            let hip = pose.hull + hull_rot * Vector::new(0.0, LEG_DOWN);
            let upper_c = hip - upper_rot * Vector::new(0.0, LEG_H / 2.0);
            let knee = upper_c + upper_rot * Vector::new(0.0, -LEG_H / 2.0);
            let lower_c = knee - lower_rot * Vector::new(0.0, LEG_H / 2.0);
            for (k, (centre, rotation, half_w)) in [
                (upper_c, upper_angle, LEG_W / 2.0),
                (lower_c, lower_angle, 0.8 * LEG_W / 2.0),
            ]
            .into_iter()
            .enumerate()
            {
                let body = world.bodies.insert(
                    RigidBodyBuilder::dynamic()
                        .translation(centre)
                        .rotation(rotation),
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
            tuning.apply_to_joint(&mut hip_joint.data);
            // Box2D's referenceAngle: the joint reads 0 at the spawn angle.
            hip_joint.data.local_frame2.rotation = Rotation::new(-angle);
            joints[2 * side] = world
                .impulse_joints
                .insert(hull, legs[2 * side], hip_joint, true);
            reference[2 * side] = angle;
            let mut knee_joint = RevoluteJointBuilder::new()
                .local_anchor1(Vector::new(0.0, -LEG_H / 2.0))
                .local_anchor2(Vector::new(0.0, LEG_H / 2.0))
                .limits(KNEE_LIMITS)
                .motor_model(MotorModel::ForceBased)
                .motor_velocity(0.0, MOTOR_FACTOR)
                .motor_max_force(0.0)
                .contacts_enabled(false)
                .build();
            tuning.apply_to_joint(&mut knee_joint.data);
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
}
