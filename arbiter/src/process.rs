//! The arbiter process: [`RadioStep`] is its work per step with no IPC (what `pdc-bench`
//! drives in one process), [`Arbiter`] the process around it: its ports, checkpoints
//! and output files, and the step loop.
//!
//! Per step t: publish Delivery(t) (what round t-d carried) → wait for every agent's
//! Action(t) → read Obs(t) for the episode ends → run round t. Delivery(t+1) then leaves
//! at once, while the world steps the physics.

use std::cell::{Cell, RefCell};

use protocol::limits::MAX_AGENTS;
use protocol::messages::{ActionRecord, DeliveryRecord, ObsRecord};
use protocol::peers::Role;
use protocol::ports::ArbiterPorts;
use protocol::runtime::{
    checkpoint_path, read_checkpoint, write_checkpoint, write_toml, ProcessError, RunDir,
};
use tracing::info;

use crate::stats::CSV_HEADER;
use crate::{NetworkModel, RadioStats, RoundInput, RoundReport};
use protocol::tables::CsvWriter;

/// The arbiter's work per step: the network model and what each agent handed it.
pub struct RadioStep {
    pub model: NetworkModel,
    n_agents: usize,
    /// `inputs[env][agent]`: what each agent handed the radio this round.
    inputs: Vec<[RoundInput; MAX_AGENTS]>,
}

impl RadioStep {
    pub fn new(config: &protocol::Config) -> Self {
        Self {
            model: NetworkModel::new(
                config.n_agents,
                config.n_envs,
                config.method,
                config.slots,
                config.network_schedule(),
                protocol::seeds::derive(config.seed, protocol::seeds::Stream::Arbiter, 0),
            ),
            n_agents: config.n_agents,
            inputs: vec![[RoundInput::default(); MAX_AGENTS]; config.n_envs],
        }
    }

    /// Writes Delivery(t) (`[E·N]`, instance-major, one record per sender).
    pub fn deliver(&mut self, t: u64, records: &mut [DeliveryRecord]) {
        for (env, chunk) in records.chunks_mut(self.n_agents).enumerate() {
            self.model.deliver(t, env, chunk);
        }
    }

    /// Takes agent `agent`'s level and payload per instance (checked on receipt).
    pub fn take_action(&mut self, agent: usize, records: &[ActionRecord]) {
        for (env, r) in records.iter().enumerate() {
            self.inputs[env][agent] = RoundInput {
                level: r.priority,
                payload: r.payload,
            };
        }
    }

    /// Obs(t)'s episode ends: nothing in flight may cross into a new episode.
    pub fn end_episodes(&mut self, records: &[ObsRecord]) {
        for (env, agents) in records.chunks(self.n_agents).enumerate() {
            if agents[0].episode_ended() {
                self.model.reset(env);
            }
        }
    }

    /// Runs round t in every instance; `report` gets each instance's inputs and outcome.
    pub fn round(
        &mut self,
        t: u64,
        mut report: impl FnMut(usize, &[RoundInput], &RoundReport) -> Result<(), ProcessError>,
    ) -> Result<(), ProcessError> {
        let n = self.n_agents;
        for (env, row) in self.inputs.iter().enumerate() {
            let outcome = self.model.transmit(t, env, &row[..n]);
            report(env, &row[..n], &outcome)?;
        }
        Ok(())
    }
}

/// What the arbiter checkpoints: the network's state and its statistics so far.
#[derive(serde::Serialize, serde::Deserialize)]
struct Checkpoint {
    model: Vec<u8>,
    window: RadioStats,
    total: RadioStats,
    window_start: u64,
}

/// Totals of the run, written to `arbiter_summary.toml`.
#[derive(serde::Serialize)]
pub struct Summary {
    pub steps: u64,
    pub rounds: u64,
    pub priority_sent: u64,
    pub priority_lost: u64,
    pub obs_sent: u64,
    pub obs_lost: u64,
    pub receptions: u64,
    pub fallbacks: u64,
    pub bytes_per_round: f64,
    pub full_bytes_per_round: f64,
    pub saving_vs_full: f64,
}

/// The arbiter process of the deployment in a run folder.
pub struct Arbiter {
    run: RunDir,
    ports: ArbiterPorts,
    work: RadioStep,
    first_step: u64,
    resumed: bool,
    window: RadioStats,
    total: RadioStats,
    window_start: u64,
    csv: CsvWriter,
    /// Evaluation: instance 0's rounds during its first episode, a row per agent.
    trace: Option<CsvWriter>,
}

impl Arbiter {
    /// Joins the deployment of `run` (from its checkpoint at `resume_step`, if given).
    pub fn open(run: RunDir, resume_step: Option<u64>) -> Result<Self, ProcessError> {
        let cfg = &run.config;
        let mut work = RadioStep::new(cfg);
        let (mut window, mut total, mut window_start) =
            (RadioStats::default(), RadioStats::default(), 0);
        let first_step = resume_step.unwrap_or(0);
        if let Some(step) = resume_step {
            let ckpt: Checkpoint = read_checkpoint(&run.path, "arbiter", step)?;
            let path = checkpoint_path(&run.path, "arbiter", step);
            work.model
                .restore(&ckpt.model)
                .map_err(|e| ProcessError::undecodable(&path, e))?;
            (window, total, window_start) = (ckpt.window, ckpt.total, ckpt.window_start);
            info!(step, "arbiter resumed from its checkpoint");
        }
        let csv = CsvWriter::resume(run.file("arbiter.csv"), &CSV_HEADER, "step_to", |to| {
            to <= first_step
        })?;
        let trace = match cfg.evaluate {
            Some(_) => Some(CsvWriter::create(
                run.file("trace-arbiter.csv"),
                &["step", "agent", "level_sent", "slot", "fallback"],
            )?),
            None => None,
        };
        // Local files first, so that a run folder that cannot be written stops this
        // process before it joins the deployment.
        let ports = ArbiterPorts::open(&run)?;
        let cfg = &run.config;
        info!(method = ?cfg.method, slots = cfg.slots, n = cfg.n_agents, e = cfg.n_envs, "arbiter running");
        Ok(Self {
            run,
            ports,
            work,
            first_step,
            resumed: resume_step.is_some(),
            window,
            total,
            window_start,
            csv,
            trace,
        })
    }

    /// Runs every round to the end of the run and writes the summary.
    pub fn run(mut self) -> Result<Summary, ProcessError> {
        let (steps, n) = (self.run.config.steps, self.run.config.n_agents);
        let stats_every = self.run.config.output.stats_every;
        let full_bits = self.work.model.full_communication_bits();
        let all_agents = (1u32 << n) - 1;
        // Final acknowledgements: an agent sends its last sample as soon as it has the
        // final observation, which may be before this arbiter has read every agent's last
        // action (samples of different publishers are not ordered): acks are kept apart.
        let acked = Cell::new(0u32);
        let mut tracing_episode = true;
        for t in self.first_step..=steps {
            let last = t == steps;
            if self.run.config.checkpoint_at(t) && !(self.resumed && t == self.first_step) {
                self.checkpoint(t)?;
            }
            let (ports, work) = (&self.ports, RefCell::new(&mut self.work));
            // Delivery(t) = what round t-d carried (nothing at t = 0). Published as soon
            // as round t-1 is done, in parallel with the world's physics.
            if !last {
                ports.publish_delivery(t, |records| {
                    work.borrow_mut().deliver(t, records);
                    Ok(())
                })?;
            }
            // Round t: every agent's priority and payload (at t = steps: the acks).
            let got = Cell::new(0u32);
            ports.link.waiter.wait_until(
                "arbiter waiting for actions",
                t,
                || {
                    while let Some(s) = ports.receive_action(t)? {
                        let (h, agent) = (*s.user_header(), s.user_header().agent as usize);
                        if h.last != 0 {
                            acked.set(acked.get() | 1 << agent);
                        } else {
                            work.borrow_mut().take_action(agent, s.payload());
                            got.set(got.get() | 1 << agent);
                        }
                    }
                    let have = if last { acked.get() } else { got.get() };
                    Ok(have == all_agents)
                },
                || {
                    let have = if last { acked.get() } else { got.get() };
                    (0..n)
                        .filter(|i| have & (1 << i) == 0)
                        .map(Role::Agent)
                        .collect()
                },
                last,
            )?;
            if last {
                break;
            }
            // Episode ends at t, from Obs(t): published before any agent could act on
            // step t, so it is (all but always) already here. (Delivery(t) is already
            // out; the agents drop what it carried from before an episode's start.)
            let have_obs = Cell::new(false);
            ports.link.waiter.yield_until(
                "arbiter reading observations",
                t,
                || {
                    // One sample at a time: the world may already have published
                    // Obs(t+1), which stays queued for the next round.
                    if let Some(s) = ports.receive_observation(t)? {
                        work.borrow_mut().end_episodes(s.payload());
                        tracing_episode &= !(t > 0 && s.payload()[0].episode_ended());
                        have_obs.set(true);
                    }
                    Ok(have_obs.get())
                },
                || vec![Role::World],
            )?;
            let (window, trace) = (&mut self.window, &mut self.trace);
            work.into_inner().round(t, |env, inputs, report| {
                if env == 0 && tracing_episode {
                    if let Some(w) = trace.as_mut() {
                        for (agent, input) in inputs.iter().enumerate() {
                            w.write(&(
                                t,
                                agent,
                                input.level,
                                (report.selected >> agent) & 1,
                                report.fallback as u8,
                            ))?;
                        }
                    }
                }
                window.add(report);
                Ok(())
            })?;
            if (t + 1) % stats_every == 0 || t + 1 == steps {
                self.close_window(t + 1, full_bits)?;
            }
        }
        self.finish(steps, full_bits)
    }

    /// Writes the `arbiter.csv` row of the rounds since the last one, up to step `end`,
    /// and starts the next window.
    fn close_window(&mut self, end: u64, full_bits: u64) -> Result<(), ProcessError> {
        self.csv.write(&self.window.csv_row(
            self.window_start,
            end,
            self.run.config.n_envs,
            full_bits,
        ))?;
        self.total.merge(&self.window);
        self.window = RadioStats::default();
        self.window_start = end;
        Ok(())
    }

    /// Closes the CSV files and writes the run's summary.
    fn finish(self, steps: u64, full_bits: u64) -> Result<Summary, ProcessError> {
        self.csv.finish()?;
        if let Some(w) = self.trace {
            w.finish()?;
        }
        let total = &self.total;
        let summary = Summary {
            steps,
            rounds: total.rounds,
            priority_sent: total.priority_sent,
            priority_lost: total.priority_lost,
            obs_sent: total.obs_sent,
            obs_lost: total.obs_lost,
            receptions: total.receptions,
            fallbacks: total.fallbacks,
            bytes_per_round: total.bytes_per_round(),
            full_bytes_per_round: full_bits as f64 / 8.0,
            saving_vs_full: total.saving_vs_full(full_bits),
        };
        write_toml(&self.run.file("arbiter_summary.toml"), &summary)?;
        info!(
            bytes_per_round = format!("{:.3}", summary.bytes_per_round),
            saving_vs_full = format!("{:.4}", summary.saving_vs_full),
            fallbacks = summary.fallbacks,
            "arbiter done"
        );
        Ok(summary)
    }

    fn checkpoint(&mut self, t: u64) -> Result<(), ProcessError> {
        self.csv.flush()?;
        let ckpt = Checkpoint {
            model: self.work.model.snapshot(),
            window: self.window,
            total: self.total,
            window_start: self.window_start,
        };
        write_checkpoint(&self.run.path, "arbiter", t, &ckpt)
    }
}
