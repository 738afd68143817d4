//! `multiwalker`: benchmarks, episode statistics, controller checks and pictures of the
//! rapier2d Multiwalker. Scripted policies: random, hold, stiff, gait (open loop) and
//! walk (the closed-loop `controllers::Stepper`, the one that carries the package
//! forward).
//!
//! - `multiwalker bench [--walkers 3] [--steps 200000]`: env steps/s on one core,
//!   random actions, resets included.
//! - `multiwalker lengths [--episodes 1000]`: random-action episode lengths.
//! - `multiwalker control hold|gait|walk [--steps 500]`: run a scripted controller; prints
//!   how far the package got and whether anyone fell.
//! - `multiwalker render --out DIR [--policy walk|gait|hold|random] [--every 10]`: SVG frames.
//! - `multiwalker compare random|hold|stiff|gait|walk [--episodes 100]`: the same policy on
//!   this port and on PettingZoo's own Box2D (`physics = "box2d"`; `PDC_BOX2D_PYTHON`):
//!   episode lengths, how each ended, package displacement and return, per physics.
//! - `multiwalker fidelity [--episodes 1000] [--resets 20]`: the fidelity suite
//!   (`world::fidelity`) as two Markdown tables: per scripted policy both physics' episode
//!   statistics and the KS distance of their lengths; per open-loop sequence the RMS
//!   differences of hull and joint angles over the first 50 steps. `--reference FILE`
//!   keeps Box2D's side (TOML) for the next run of the same size and seed; a kept side
//!   that lacks a policy added since is completed and kept again.
//!
//! - `multiwalker trace [zero|hips-forward|knees-bend|hip-sine] [--steps 50]`: walker
//!   0's state at every step of an open-loop sequence from one reset, on both physics.
//!
//! Tuning aids: `MW_GAIT="period,amplitude,bend,lean[,backswing]"` overrides the gait,
//! `MW_WALK="speed,swing_hip,..."` the stepper (`StepperSettings`' fields in order);
//! `MW_TRACE=1` prints every walker's hull pose and joint angles every 10 steps of
//! `control`.

use std::path::PathBuf;
use std::time::Instant;

use clap::{Parser, Subcommand};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use world::controllers::{Gait, StepperSettings, STEPPER};
use world::fidelity::{self, Play, Scripted};
use world::multiwalker::{Multiwalker, MultiwalkerParams, Spawn};
use world::multiwalker_box2d::Box2dMultiwalker;
use world::Environment;

#[derive(Parser)]
struct Args {
    #[command(subcommand)]
    command: Cmd,
    #[arg(long, default_value_t = 3, global = true)]
    walkers: usize,
    #[arg(long, default_value_t = 1, global = true)]
    seed: u64,
    /// Solver iterations per step.
    #[arg(long, global = true)]
    iterations: Option<usize>,
    /// Gauss–Seidel passes per solver iteration.
    #[arg(long, global = true)]
    pgs_iterations: Option<usize>,
    /// Where the walkers start: lifted or settled.
    #[arg(long, global = true)]
    spawn: Option<String>,
    /// Further rapier settings, `key=value,...` (world::multiwalker::SolverTuning).
    #[arg(long, global = true)]
    solver: Option<String>,
}

#[derive(Subcommand)]
enum Cmd {
    Bench {
        #[arg(long, default_value_t = 200_000)]
        steps: u64,
    },
    Lengths {
        #[arg(long, default_value_t = 1000)]
        episodes: usize,
    },
    Control {
        policy: String,
        #[arg(long, default_value_t = 500)]
        steps: u32,
    },
    Compare {
        policy: String,
        #[arg(long, default_value_t = 100)]
        episodes: usize,
    },
    Trace {
        #[arg(default_value = "zero")]
        sequence: String,
        #[arg(long, default_value_t = 50)]
        steps: u32,
    },
    Fidelity {
        #[arg(long, default_value_t = 1000)]
        episodes: usize,
        #[arg(long, default_value_t = 20)]
        resets: usize,
        /// Box2D's measurements, kept: read when they are of this size and seed,
        /// written otherwise.
        #[arg(long)]
        reference: Option<PathBuf>,
    },
    Render {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "gait")]
        policy: String,
        #[arg(long, default_value_t = 300)]
        steps: u32,
        #[arg(long, default_value_t = 10)]
        every: u32,
    },
}

/// A named scripted policy in play, with the tool's gait and stepper (exit 2 for an
/// unknown name).
fn play(policy: &str) -> Play {
    let Some(scripted) = Scripted::parse(policy) else {
        eprintln!("multiwalker: unknown policy {policy:?}: {}", policy_names());
        std::process::exit(2)
    };
    Play::new(scripted, gait(), stepper())
}

fn policy_names() -> String {
    let names: Vec<_> = Scripted::ALL.iter().map(|p| p.name()).collect();
    names.join(", ")
}

/// Numbers from a tuning variable, `name`: exit 2 naming it if one is not a number.
fn tuning_numbers(name: &str) -> Option<Vec<f32>> {
    let v = std::env::var(name).ok()?;
    let numbers: Result<Vec<f32>, _> = v.split(',').map(|x| x.trim().parse()).collect();
    match numbers {
        Ok(n) => Some(n),
        Err(_) => {
            eprintln!("multiwalker: {name}={v:?}: comma-separated numbers expected");
            std::process::exit(2)
        }
    }
}

/// The gait the tool runs (overridable for tuning: MW_GAIT="period,amplitude,bend,lean[,backswing]").
fn gait() -> Gait {
    match tuning_numbers("MW_GAIT") {
        Some(p) if p.len() >= 4 => Gait {
            period: p[0] as u32,
            hip_amplitude: p[1],
            knee_bend: p[2],
            lean: p[3],
            bend_on_backswing: p.get(4).is_some_and(|&f| f != 0.0),
        },
        Some(_) => {
            eprintln!("multiwalker: MW_GAIT: four or five numbers expected");
            std::process::exit(2)
        }
        None => fidelity::GAIT,
    }
}

/// The stepper the tool runs (overridable for tuning: MW_WALK="speed,swing_hip,
/// swing_knee,support_knee,swing_ends,plant_hip,hip_p,knee_p,joint_d,hull_p,hull_d,
/// bounce_d,scale", any prefix).
fn stepper() -> StepperSettings {
    let mut s = STEPPER;
    if let Some(p) = tuning_numbers("MW_WALK") {
        let fields = [
            &mut s.speed,
            &mut s.swing_hip,
            &mut s.swing_knee,
            &mut s.support_knee,
            &mut s.swing_ends,
            &mut s.plant_hip,
            &mut s.hip_p,
            &mut s.knee_p,
            &mut s.joint_d,
            &mut s.hull_p,
            &mut s.hull_d,
            &mut s.bounce_d,
            &mut s.scale,
        ];
        for (field, value) in fields.into_iter().zip(p) {
            *field = value;
        }
    }
    s
}

fn main() {
    let args = Args::parse();
    let mut params = MultiwalkerParams::paper(args.walkers);
    if let Some(i) = args.iterations {
        params.solver_iterations = i;
    }
    if let Some(i) = args.pgs_iterations {
        params.pgs_iterations = i;
    }
    match args.spawn.as_deref() {
        None => {}
        Some("lifted") => params.spawn = Spawn::Lifted,
        Some("settled") => params.spawn = Spawn::Settled,
        Some(other) => {
            eprintln!("multiwalker: unknown spawn {other:?}: lifted or settled");
            std::process::exit(2)
        }
    }
    for setting in args.solver.iter().flat_map(|s| s.split(',')) {
        let (key, value) = setting.split_once('=').unwrap_or((setting, ""));
        if let Err(e) = params.tuning.set(key.trim(), value.trim()) {
            eprintln!("multiwalker: --solver: {e}");
            std::process::exit(2)
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let mut env = Multiwalker::new(params);
    env.reset(&mut rng);
    match args.command {
        Cmd::Bench { steps } => bench(&mut env, steps, &mut rng),
        Cmd::Lengths { episodes } => lengths(&mut env, episodes, &mut rng),
        Cmd::Control { policy, steps } => control(&mut env, &policy, steps, &mut rng),
        Cmd::Compare { policy, episodes } => {
            let policy = play(&policy);
            for physics in ["rapier", "box2d"] {
                let mut env = physics_env(physics, &params, args.walkers);
                compare(env.as_mut(), &policy, episodes, args.seed, physics);
            }
        }
        Cmd::Fidelity {
            episodes,
            resets,
            reference,
        } => {
            let mut rapier = physics_env("rapier", &params, args.walkers);
            let box2d = || physics_env("box2d", &params, args.walkers);
            let size = (episodes, resets, args.seed);
            fidelity(rapier.as_mut(), box2d, reference.as_deref(), size);
        }
        Cmd::Trace { sequence, steps } => {
            let sequence = match (
                fidelity::OpenLoop::parse(&sequence),
                Scripted::parse(&sequence),
            ) {
                (Some(s), _) => Driver::OpenLoop(s),
                (None, Some(_)) => Driver::Scripted(play(&sequence)),
                (None, None) => {
                    eprintln!("multiwalker trace: unknown sequence {sequence:?}: zero, hips-forward, knees-bend, hip-sine or a policy ({})", policy_names());
                    std::process::exit(2)
                }
            };
            for physics in ["rapier", "box2d"] {
                let mut env = physics_env(physics, &params, args.walkers);
                trace(env.as_mut(), sequence.clone(), steps, args.seed, physics);
            }
        }
        Cmd::Render {
            out,
            policy,
            steps,
            every,
        } => render(&mut env, &out, &policy, steps, every, &mut rng),
    }
}

/// Env steps per second on one core, random actions, resets included.
fn bench(env: &mut Multiwalker, steps: u64, rng: &mut ChaCha8Rng) {
    let walkers = env.n_agents();
    let mut actions = vec![0.0f32; 4 * walkers];
    let mut obs = [0.0f32; 17];
    let (mut episodes, mut len) = (0u64, 0u32);
    let mut random = Scripted::Random.play();
    let start = Instant::now();
    for _ in 0..steps {
        random.act(env, len, rng, &mut actions);
        let (_, done) = env.step(&actions, rng);
        for w in 0..walkers {
            env.observe(w, &mut obs);
        }
        len += 1;
        if done || len >= 500 {
            env.reset(rng);
            episodes += 1;
            len = 0;
        }
    }
    let s = start.elapsed().as_secs_f64();
    println!("{walkers} walkers, random actions, resets included: {steps} steps in {s:.2} s = {:.0} env-steps/s ({episodes} episodes)", steps as f64 / s);
}

/// The distribution of random-action episode lengths, and how the episodes ended.
fn lengths(env: &mut Multiwalker, episodes: usize, rng: &mut ChaCha8Rng) {
    let walkers = env.n_agents();
    let mut actions = vec![0.0f32; 4 * walkers];
    let mut lengths = Vec::with_capacity(episodes);
    let (mut falls, mut drops) = (0, 0);
    let mut random = Scripted::Random.play();
    for _ in 0..episodes {
        env.reset(rng);
        let mut t = 0u32;
        loop {
            random.act(env, t, rng, &mut actions);
            let (_, done) = env.step(&actions, rng);
            t += 1;
            if done || t >= 500 {
                if (0..walkers).any(|w| env.walker_fallen(w)) {
                    falls += 1;
                } else if done {
                    drops += 1;
                }
                break;
            }
        }
        lengths.push(t as f64);
    }
    lengths.sort_by(f64::total_cmp);
    let mean = lengths.iter().sum::<f64>() / lengths.len() as f64;
    let sd =
        (lengths.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / lengths.len() as f64).sqrt();
    let q = |p: f64| lengths[((lengths.len() - 1) as f64 * p) as usize];
    println!(
        "{episodes} random-action episodes of {walkers} walkers: mean length {mean:.1}, sd {sd:.1}, min {}, p25 {}, median {}, p75 {}, max {}; ended by a fall {falls}, by the package {drops}",
        lengths[0], q(0.25), q(0.5), q(0.75), lengths[lengths.len() - 1]
    );
}

/// One episode of a scripted controller: how far the package got, whether anyone fell.
fn control(env: &mut Multiwalker, policy: &str, steps: u32, rng: &mut ChaCha8Rng) {
    let walkers = env.n_agents();
    let mut actions = vec![0.0f32; 4 * walkers];
    let x0 = env.package_position().0;
    let mut ended = None;
    let mut scripted = play(policy);
    for t in 0..steps {
        if std::env::var_os("MW_TRACE").is_some() && t % 10 == 0 {
            debug_trace(env, t);
        }
        scripted.act(env, t, rng, &mut actions);
        let (_, done) = env.step(&actions, rng);
        if done {
            ended = Some(t + 1);
            break;
        }
    }
    let (x, y, _) = env.package_position();
    let fell = (0..walkers).any(|w| env.walker_fallen(w));
    let how = match ended {
        Some(t) => format!(
            "episode ended at step {t}{}",
            if fell { " (a walker fell)" } else { "" }
        ),
        None => format!("all walkers standing after {steps} steps"),
    };
    println!(
        "{policy}: package moved {:.2} m (to x = {x:.2}, y = {y:.2}); {how}",
        x - x0
    );
}

/// SVG frames of a scripted episode, every `every` steps and at its end.
fn render(
    env: &mut Multiwalker,
    out: &std::path::Path,
    policy: &str,
    steps: u32,
    every: u32,
    rng: &mut ChaCha8Rng,
) {
    let mut actions = vec![0.0f32; 4 * env.n_agents()];
    std::fs::create_dir_all(out).expect("output folder");
    let mut frames = 0;
    let mut scripted = play(policy);
    for t in 0..=steps {
        if t % every == 0 {
            let path = out.join(format!("frame-{t:04}.svg"));
            std::fs::write(
                &path,
                world::multiwalker::render::svg(env, &format!("{policy}, step {t}")),
            )
            .expect("write frame");
            frames += 1;
        }
        if t == steps {
            break;
        }
        scripted.act(env, t, rng, &mut actions);
        if env.step(&actions, rng).1 {
            std::fs::write(
                out.join(format!("frame-{:04}.svg", t + 1)),
                world::multiwalker::render::svg(env, &format!("{policy}, step {} (end)", t + 1)),
            )
            .unwrap();
            frames += 1;
            break;
        }
    }
    println!("{frames} SVG frames in {}", out.display());
}

/// The rapier port or PettingZoo's Box2D (exit 2, saying why, where its interpreter
/// cannot run it).
fn physics_env(physics: &str, params: &MultiwalkerParams, walkers: usize) -> Box<dyn Environment> {
    if physics == "rapier" {
        return Box::new(Multiwalker::new(*params));
    }
    match Box2dMultiwalker::new(walkers, params.forward_reward) {
        Ok(env) => Box::new(env),
        Err(e) => {
            eprintln!("multiwalker: {e}");
            std::process::exit(2)
        }
    }
}

/// `episodes` episodes of `policy` on `env`: one line of how long they lasted, how
/// they ended, how far the package went.
fn compare(env: &mut dyn Environment, policy: &Play, episodes: usize, seed: u64, physics: &str) {
    let e = fidelity::run_play(env, &mut policy.clone(), episodes, seed);
    println!(
        "{physics:>6}, {}, {episodes} episodes: length mean {:.1}, median {}; ended by a fall {}, by the package {}, full length {}; package displacement mean {:.2} m; return mean {:.1}",
        policy.policy.name(),
        e.mean_length(),
        e.median_length(),
        e.falls,
        e.package,
        e.full,
        e.displacement,
        e.mean_return
    );
}

/// The fidelity suite's tables: the port measured now, Box2D measured now or read from
/// `reference` (written there when it does not hold this size and seed yet).
fn fidelity(
    rapier: &mut dyn Environment,
    box2d: impl FnOnce() -> Box<dyn Environment>,
    reference: Option<&std::path::Path>,
    (episodes, resets, seed): (usize, usize, u64),
) {
    let kept = reference.and_then(|path| {
        let text = std::fs::read_to_string(path).ok()?;
        match toml::from_str::<fidelity::Measurements>(&text) {
            Ok(m) if (m.episodes, m.resets, m.seed) == (episodes, resets, seed) => Some(m),
            Ok(_) => None,
            Err(e) => {
                eprintln!(
                    "multiwalker: {} is not a fidelity reference ({e}); measuring Box2D again",
                    path.display()
                );
                None
            }
        }
    });
    let b = match kept {
        Some(mut m) => {
            if m.complete(box2d().as_mut()) {
                write_reference(&m, reference);
            }
            m
        }
        None => {
            let m = fidelity::Measurements::measure(box2d().as_mut(), episodes, resets, seed);
            write_reference(&m, reference);
            m
        }
    };
    let a = fidelity::Measurements::measure(rapier, episodes, resets, seed);
    print!("{}", fidelity::report(&a, &b));
}

/// Keeps Box2D's measurements at `path`, atomically (a note on stderr if it cannot).
fn write_reference(m: &fidelity::Measurements, path: Option<&std::path::Path>) {
    let Some(path) = path else { return };
    let text = toml::to_string(m).expect("measurements serialise");
    let tmp = path.with_extension("tmp");
    if let Err(e) = std::fs::write(&tmp, text).and_then(|()| std::fs::rename(&tmp, path)) {
        eprintln!("multiwalker: cannot write {}: {e}", path.display());
    }
}

/// Walker 0's state at every step of `sequence` from one reset: hull position, angle
/// and velocity, the four joint angles, the lower legs' contacts.
#[derive(Clone)]
enum Driver {
    OpenLoop(fidelity::OpenLoop),
    Scripted(Play),
}

fn trace(env: &mut dyn Environment, mut sequence: Driver, steps: u32, seed: u64, physics: &str) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let walkers = env.n_agents();
    let mut actions = vec![0.0f32; 4 * walkers];
    let mut obs = [0.0f32; 17];
    env.reset(&mut rng);
    println!("physics t hull_x hull_y hull_angle vx vy hip1 knee1 hip2 knee2 contact1 contact2");
    for t in 0..steps {
        match &mut sequence {
            Driver::OpenLoop(s) => {
                for w in 0..walkers {
                    actions[4 * w..4 * w + 4].copy_from_slice(&s.actions(t));
                }
            }
            Driver::Scripted(p) => p.act(env, t, &mut rng, &mut actions),
        }
        let (_, done) = env.step(&actions, &mut rng);
        env.observe(0, &mut obs);
        let p = env.payload(0);
        println!(
            "{physics} {t} {:.3} {:.3} {:.3} {:.3} {:.3} {:.3} {:.3} {:.3} {:.3} {} {}",
            p[0],
            p[1],
            obs[0],
            p[2],
            p[3],
            obs[4],
            obs[6] - 1.0,
            obs[9],
            obs[11] - 1.0,
            obs[8],
            obs[13]
        );
        if done {
            break;
        }
    }
}

/// One line per walker: hull pose, joint angles, contacts (for `MW_TRACE`).
fn debug_trace(env: &Multiwalker, t: u32) {
    let mut obs = [0.0f32; 17];
    for w in 0..env.n_agents() {
        env.observe(w, &mut obs);
        let (x, y, a) = env.hull_position(w);
        eprintln!("t={t} w={w} hull=({x:.2},{y:.2},{a:.2}) hipL={:.2} kneeL={:.2} hipR={:.2} kneeR={:.2} contact={}{} fallen={}", obs[4], obs[6]-1.0, obs[9], obs[11]-1.0, obs[8], obs[13], env.walker_fallen(w));
    }
}
