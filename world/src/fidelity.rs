//! How closely two Multiwalker physics behave: this project's rapier2d port against
//! PettingZoo's Box2D (`physics = "box2d"`), driven by the same scripted policies and
//! open-loop action sequences and compared by statistics (`multiwalker fidelity`).
//!
//! Per scripted policy: the distribution of episode lengths (mean, median and the
//! two-sample Kolmogorov–Smirnov distance between the physics), how the episodes ended
//! (a fall, the package, the full 500 steps) and how far the package went. Per open-loop
//! sequence from the spawn pose: the hull angle and the four joint angles over the first
//! steps, averaged over resets and walkers, and their RMS difference between the
//! physics. Both sides come from running the environments themselves, nothing restated.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::controllers::{hold, pd, Gait, Stepper, StepperSettings, SPAWN_POSE, STEPPER};
use crate::env::Environment;

/// An episode's step limit, as the world's (`episode_steps` of the paper settings).
pub const EPISODE_LIMIT: u32 = 500;

/// The scripted policies of the suite.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scripted {
    /// Uniform actions in [−1, 1].
    Random,
    /// The PD law holding the spread standing pose ([`hold`]).
    Hold,
    /// The PD law holding the spawn pose itself, which tips over.
    Stiff,
    /// A second of holding, then the open-loop [`GAIT`] tracked by the PD law.
    Gait,
    /// The closed-loop [`Stepper`] on every walker: walks the package forward.
    Walk,
}

/// The gait of [`Scripted::Gait`].
pub const GAIT: Gait = Gait {
    period: 40,
    hip_amplitude: 0.3,
    knee_bend: -0.6,
    lean: 0.0,
    bend_on_backswing: false,
};

impl Scripted {
    pub const ALL: [Scripted; 5] = [
        Scripted::Random,
        Scripted::Hold,
        Scripted::Stiff,
        Scripted::Gait,
        Scripted::Walk,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Scripted::Random => "random",
            Scripted::Hold => "hold",
            Scripted::Stiff => "stiff",
            Scripted::Gait => "gait",
            Scripted::Walk => "walk",
        }
    }

    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }

    /// The policy ready to play, with the suite's gait and stepper.
    pub fn play(self) -> Play {
        Play::new(self, GAIT, STEPPER)
    }
}

/// A scripted policy in play: its open-loop gait, and each walker's [`Stepper`] (the
/// one policy with memory; reset at every episode's step 0).
#[derive(Debug, Clone)]
pub struct Play {
    pub policy: Scripted,
    gait: Gait,
    stepper: StepperSettings,
    steppers: Vec<Stepper>,
}

impl Play {
    /// `policy` with another gait and stepper than the suite's (tuning aids).
    pub fn new(policy: Scripted, gait: Gait, stepper: StepperSettings) -> Self {
        Self {
            policy,
            gait,
            stepper,
            steppers: Vec::new(),
        }
    }

    /// Every walker's four actions at step `t` of an episode, into `out`.
    pub fn act(&mut self, env: &dyn Environment, t: u32, rng: &mut ChaCha8Rng, out: &mut [f32]) {
        if t == 0 {
            self.steppers = vec![Stepper::new(self.stepper); env.n_agents()];
        }
        let mut obs = [0.0f32; 17];
        for w in 0..env.n_agents() {
            let a = match self.policy {
                Scripted::Random => [(); 4].map(|_| rng.random_range(-1.0f32..1.0)),
                policy => {
                    env.observe(w, &mut obs);
                    match policy {
                        Scripted::Hold => hold(&obs),
                        Scripted::Stiff => pd(&obs, SPAWN_POSE),
                        Scripted::Walk => self.steppers[w].act(&obs),
                        _ if t < 50 => hold(&obs),
                        _ => pd(&obs, self.gait.targets(t - 50)),
                    }
                }
            };
            out[4 * w..4 * w + 4].copy_from_slice(&a);
        }
    }
}

/// What `n` episodes of one policy did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Episodes {
    pub lengths: Vec<u32>,
    /// Ended by a walker's fall, by the package (dropped or out of bounds), or at the
    /// step limit.
    pub falls: usize,
    pub package: usize,
    pub full: usize,
    /// Mean package displacement (m) and mean return.
    pub displacement: f64,
    pub mean_return: f64,
}

impl Episodes {
    pub fn mean_length(&self) -> f64 {
        self.lengths.iter().map(|&l| l as f64).sum::<f64>() / self.lengths.len().max(1) as f64
    }

    pub fn median_length(&self) -> f64 {
        let mut l = self.lengths.clone();
        l.sort_unstable();
        match l.len() {
            0 => f64::NAN,
            n if n % 2 == 1 => l[n / 2] as f64,
            n => (l[n / 2 - 1] + l[n / 2]) as f64 / 2.0,
        }
    }

    /// The share of the episodes, in percent.
    pub fn percent(&self, count: usize) -> f64 {
        100.0 * count as f64 / self.lengths.len().max(1) as f64
    }
}

/// `n` episodes of `policy` on `env` from the random stream `seed` (of at most
/// [`EPISODE_LIMIT`] steps).
pub fn run_episodes(env: &mut dyn Environment, policy: Scripted, n: usize, seed: u64) -> Episodes {
    run_play(env, &mut policy.play(), n, seed)
}

/// [`run_episodes`] of a policy in play (another gait or stepper: tuning aids).
pub fn run_play(env: &mut dyn Environment, play: &mut Play, n: usize, seed: u64) -> Episodes {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut actions = vec![0.0f32; 4 * env.n_agents()];
    let mut out = Episodes::default();
    for _ in 0..n {
        env.reset(&mut rng);
        let (mut t, mut ret) = (0u32, 0.0f64);
        loop {
            play.act(env, t, &mut rng, &mut actions);
            let (r, done) = env.step(&actions, &mut rng);
            ret += r as f64;
            t += 1;
            if done || t >= EPISODE_LIMIT {
                let facts = env.episode_facts();
                out.displacement += facts.displacement as f64;
                match (done, facts.fallen > 0) {
                    (true, true) => out.falls += 1,
                    (true, false) => out.package += 1,
                    (false, _) => out.full += 1,
                }
                break;
            }
        }
        out.lengths.push(t);
        out.mean_return += ret;
    }
    out.displacement /= n.max(1) as f64;
    out.mean_return /= n.max(1) as f64;
    out
}

/// The two-sample Kolmogorov–Smirnov distance: the largest gap between the empirical
/// distribution functions of `a` and `b` (0 for the same distribution, 1 for disjoint).
pub fn ks_distance(a: &[u32], b: &[u32]) -> f64 {
    if a.is_empty() || b.is_empty() {
        return f64::NAN;
    }
    let (mut a, mut b) = (a.to_vec(), b.to_vec());
    a.sort_unstable();
    b.sort_unstable();
    let (mut i, mut j, mut gap) = (0, 0, 0.0f64);
    while i < a.len() && j < b.len() {
        let x = a[i].min(b[j]);
        while i < a.len() && a[i] == x {
            i += 1;
        }
        while j < b.len() && b[j] == x {
            j += 1;
        }
        gap = gap.max((i as f64 / a.len() as f64 - j as f64 / b.len() as f64).abs());
    }
    gap
}

/// Fixed action sequences from the spawn pose, the same for every walker.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OpenLoop {
    /// No torque at all.
    Zero,
    /// Both hips driven forward at half torque, knees free.
    HipsForward,
    /// Both knees driven to bend at half torque, hips free.
    KneesBend,
    /// Hips in antiphase, a sine of period 40 steps at full torque.
    Sine,
}

impl OpenLoop {
    pub const ALL: [OpenLoop; 4] = [
        OpenLoop::Zero,
        OpenLoop::HipsForward,
        OpenLoop::KneesBend,
        OpenLoop::Sine,
    ];

    pub fn name(self) -> &'static str {
        match self {
            OpenLoop::Zero => "zero",
            OpenLoop::HipsForward => "hips forward",
            OpenLoop::KneesBend => "knees bend",
            OpenLoop::Sine => "hip sine",
        }
    }

    /// The sequence of a name, spaces written as dashes or not (`hip-sine`).
    pub fn parse(name: &str) -> Option<Self> {
        let name = name.replace('-', " ");
        Self::ALL.into_iter().find(|s| s.name() == name)
    }

    /// One walker's actions (hip 1, knee 1, hip 2, knee 2) at step `t`.
    pub fn actions(self, t: u32) -> [f32; 4] {
        match self {
            OpenLoop::Zero => [0.0; 4],
            OpenLoop::HipsForward => [0.5, 0.0, 0.5, 0.0],
            OpenLoop::KneesBend => [0.0, -0.5, 0.0, -0.5],
            OpenLoop::Sine => {
                let s = (std::f32::consts::TAU * t as f32 / 40.0).sin();
                [s, 0.0, -s, 0.0]
            }
        }
    }
}

/// Per step of the first `steps` of `sequence` from a reset, the mean over `resets`
/// resets and over the walkers of [hull angle, hip 1, knee 1, hip 2, knee 2] (rad,
/// from the observation). An episode that ends early leaves its later steps out of the
/// means; a step no reset reached is NaN.
pub fn open_loop_trace(
    env: &mut dyn Environment,
    sequence: OpenLoop,
    steps: u32,
    resets: usize,
    seed: u64,
) -> Vec<[f64; 5]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let walkers = env.n_agents();
    let mut sums = vec![([0.0f64; 5], 0usize); steps as usize];
    let mut actions = vec![0.0f32; 4 * walkers];
    let mut obs = [0.0f32; 17];
    for _ in 0..resets {
        env.reset(&mut rng);
        for t in 0..steps {
            for w in 0..walkers {
                actions[4 * w..4 * w + 4].copy_from_slice(&sequence.actions(t));
            }
            let (_, done) = env.step(&actions, &mut rng);
            if done {
                break;
            }
            let (sum, n) = &mut sums[t as usize];
            for w in 0..walkers {
                env.observe(w, &mut obs);
                // Hull angle 0; hip 4 and 9; knee 6 and 11, offset by +1 in the
                // observation (as `controllers::pd` reads them).
                let angles = [obs[0], obs[4], obs[6] - 1.0, obs[9], obs[11] - 1.0];
                for (s, a) in sum.iter_mut().zip(angles) {
                    *s += a as f64;
                }
                *n += 1;
            }
        }
    }
    sums.into_iter()
        .map(|(sum, n)| sum.map(|s| if n == 0 { f64::NAN } else { s / n as f64 }))
        .collect()
}

/// RMS differences of two traces over the steps both reached: of the hull angle, and
/// of the four joint angles together.
pub fn trace_gaps(a: &[[f64; 5]], b: &[[f64; 5]]) -> (f64, f64) {
    let (mut hull, mut joints, mut n) = (0.0, 0.0, 0usize);
    for (x, y) in a.iter().zip(b) {
        if x.iter().chain(y).any(|v| v.is_nan()) {
            continue;
        }
        hull += (x[0] - y[0]).powi(2);
        joints += (1..5).map(|k| (x[k] - y[k]).powi(2)).sum::<f64>() / 4.0;
        n += 1;
    }
    match n {
        0 => (f64::NAN, f64::NAN),
        _ => ((hull / n as f64).sqrt(), (joints / n as f64).sqrt()),
    }
}

/// Everything the suite measures on one physics: per scripted policy (in
/// [`Scripted::ALL`]'s order) its episodes, per open-loop sequence (in [`OpenLoop::ALL`]'s
/// order) its trace over [`TRACE_STEPS`] steps. Serialisable, so that Box2D's side can be
/// measured once and kept (`multiwalker fidelity --reference FILE`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Measurements {
    pub episodes: usize,
    pub resets: usize,
    pub seed: u64,
    pub policies: Vec<Episodes>,
    pub traces: Vec<Vec<[f64; 5]>>,
}

/// The open-loop traces' length.
pub const TRACE_STEPS: u32 = 50;

impl Measurements {
    /// `episodes` episodes of every scripted policy and `resets` resets of every
    /// open-loop sequence on `env`, from the random stream `seed`.
    pub fn measure(env: &mut dyn Environment, episodes: usize, resets: usize, seed: u64) -> Self {
        Self {
            episodes,
            resets,
            seed,
            policies: Scripted::ALL
                .iter()
                .map(|&p| run_episodes(env, p, episodes, seed))
                .collect(),
            traces: OpenLoop::ALL
                .iter()
                .map(|&s| open_loop_trace(env, s, TRACE_STEPS, resets, seed))
                .collect(),
        }
    }

    /// Measures the policies a kept reference lacks (those added to [`Scripted::ALL`]
    /// after it was written, always at its end); whether any were.
    pub fn complete(&mut self, env: &mut dyn Environment) -> bool {
        let missing = &Scripted::ALL[self.policies.len().min(Scripted::ALL.len())..];
        for &p in missing {
            self.policies
                .push(run_episodes(env, p, self.episodes, self.seed));
        }
        !missing.is_empty()
    }
}

/// How far apart two physics' [`Measurements`] are, per policy and per sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct Gaps {
    /// Per policy: [KS distance of the lengths, fall %, package %, full % (absolute
    /// differences in points), displacement (m, absolute difference)].
    pub policies: Vec<[f64; 5]>,
    /// Per sequence: hull angle RMS, joint angle RMS (rad), steps both reached.
    pub traces: Vec<(f64, f64, usize)>,
}

impl Gaps {
    pub fn between(a: &Measurements, b: &Measurements) -> Self {
        let policies = a
            .policies
            .iter()
            .zip(&b.policies)
            .map(|(x, y)| {
                [
                    ks_distance(&x.lengths, &y.lengths),
                    (x.percent(x.falls) - y.percent(y.falls)).abs(),
                    (x.percent(x.package) - y.percent(y.package)).abs(),
                    (x.percent(x.full) - y.percent(y.full)).abs(),
                    (x.displacement - y.displacement).abs(),
                ]
            })
            .collect();
        let traces = a
            .traces
            .iter()
            .zip(&b.traces)
            .map(|(x, y)| {
                let (hull, joints) = trace_gaps(x, y);
                let reached = x
                    .iter()
                    .zip(y)
                    .filter(|(p, q)| p.iter().chain(q.iter()).all(|v| v.is_finite()))
                    .count();
                (hull, joints, reached)
            })
            .collect();
        Self { policies, traces }
    }

    /// The worst of each target's measure: [KS distance, end-fraction gap (points),
    /// displacement gap (m), joint angle RMS (rad)].
    pub fn worst(&self) -> [f64; 4] {
        let max = |it: &mut dyn Iterator<Item = f64>| it.fold(0.0f64, f64::max);
        [
            max(&mut self.policies.iter().map(|g| g[0])),
            max(&mut self.policies.iter().flat_map(|g| g[1..4].to_vec())),
            max(&mut self.policies.iter().map(|g| g[4])),
            max(&mut self.traces.iter().map(|t| t.1)),
        ]
    }

    /// Whether every measure is within the calibration targets ([`TARGETS`]).
    pub fn within(&self, targets: &[f64; 4]) -> bool {
        self.worst().iter().zip(targets).all(|(w, t)| w <= t)
    }
}

/// The calibration targets, in [`Gaps::worst`]'s order: KS ≤ 0.1, end fractions within
/// 5 points, displacement within 0.3 m, open-loop joint angles within 0.05 rad RMS.
pub const TARGETS: [f64; 4] = [0.1, 5.0, 0.3, 0.05];

/// The suite's two Markdown tables for the port (`a`) against Box2D (`b`), and a line of
/// the worst gaps against the targets.
pub fn report(a: &Measurements, b: &Measurements) -> String {
    use protocol::tables::markdown;
    use std::fmt::Write;
    let gaps = Gaps::between(a, b);
    let mut policies = Vec::new();
    for (k, policy) in Scripted::ALL.iter().enumerate() {
        let ks = gaps.policies[k][0];
        for (physics, e) in [("rapier", &a.policies[k]), ("box2d", &b.policies[k])] {
            policies.push(vec![
                policy.name().to_string(),
                physics.to_string(),
                format!("{:.1}", e.mean_length()),
                format!("{:.0}", e.median_length()),
                format!("{ks:.3}"),
                format!("{:.1}", e.percent(e.falls)),
                format!("{:.1}", e.percent(e.package)),
                format!("{:.1}", e.percent(e.full)),
                format!("{:.2}", e.displacement),
            ]);
        }
    }
    let sequences: Vec<Vec<String>> = OpenLoop::ALL
        .iter()
        .zip(&gaps.traces)
        .map(|(sequence, (hull, joints, reached))| {
            vec![
                sequence.name().to_string(),
                format!("{hull:.3}"),
                format!("{joints:.3}"),
                reached.to_string(),
            ]
        })
        .collect();
    let mut out = markdown(
        &[
            "policy",
            "physics",
            "mean length",
            "median",
            "KS distance",
            "fall %",
            "package %",
            "full %",
            "displacement m",
        ],
        &policies,
    );
    out.push('\n');
    out.push_str(&markdown(
        &[
            "open-loop sequence",
            "hull angle RMS rad",
            "joint angle RMS rad",
            "steps both reached",
        ],
        &sequences,
    ));
    let [ks, ends, displacement, joints] = gaps.worst();
    let _ = writeln!(
        out,
        "\nworst: KS {ks:.3} (target 0.1), end fractions {ends:.1} points (5), displacement {displacement:.2} m (0.3), joint angles {joints:.3} rad RMS (0.05)"
    );
    out
}

#[cfg(test)]
mod tests;
