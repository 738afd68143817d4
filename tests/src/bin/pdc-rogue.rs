//! `pdc-rogue --run-dir DIR --id I --fault F`: a misbehaving peer for the exit-code
//! tests, a real process on the deployment's real services.
//!
//! - `nan`: joins as agent I with every port an agent has, waits for Obs(0) and
//!   Delivery(0) and for every other agent's Action(0) (so that every process is past
//!   its start-up and in the step loop: how each one ends is then determined), and
//!   sends an Action(0) whose first control is NaN.
//! - `step`: the same, but its Action(0) says step 5.
//! - `dims`: joins as the world with the world's ports, plays step 0 as the world would
//!   (an Obs(0) of `--dims OBS,CONTROL`, all zero, then every agent's Action(0)), and then
//!   publishes an Obs(1) that states 0-value observations and controls (the agents were
//!   built for others). Every agent is then past its start-up and reads it.
//! - `service`: before anyone else, creates `pdc/obs` with another payload type and holds
//!   it, so the world cannot open the service.
//!
//! It then stays for `--hold-s` seconds (the test stops the deployment around it).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use protocol::limits::MAX_CONTROL_DIM;
use protocol::messages::{ActionHeader, ActionRecord, ObsHeader, ObsRecord, StepHeader};
use protocol::peers::Role;
use protocol::runtime::RunDir;
use protocol::services::{create_node, Services};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str| {
        let i = args
            .iter()
            .position(|a| a == name)
            .unwrap_or_else(|| panic!("{name} missing"));
        args[i + 1].clone()
    };
    let run = RunDir::open(&PathBuf::from(arg("--run-dir"))).expect("run folder");
    let id: usize = arg("--id").parse().expect("--id");
    let fault = arg("--fault");
    let hold = Duration::from_secs_f64(arg("--hold-s").parse().expect("--hold-s"));
    let iox = run.iox_config().expect("iceoryx2 config");
    let role = match fault.as_str() {
        "dims" => Role::World,
        _ => Role::Agent(id),
    };
    let node = create_node(&iox, &role.node_name()).expect("node");
    if fault == "service" {
        let name: ServiceName = "pdc/obs".try_into().unwrap();
        let _service = node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .create()
            .expect("conflicting service");
        eprintln!("rogue: holds pdc/obs with payload [u8]");
        std::thread::sleep(hold);
        return;
    }
    let services = Services::open(&node, &run.config).expect("services");
    if fault == "dims" {
        let dims = arg("--dims");
        let (obs, control) = dims.split_once(',').expect("--dims OBS,CONTROL");
        let dims = (obs.parse().expect("OBS"), control.parse().expect("CONTROL"));
        world_of_other_dims(&run, &services, dims, hold);
        return;
    }
    let publisher = services
        .actions
        .publisher_builder()
        .initial_max_slice_len(run.config.n_envs)
        .create()
        .expect("action publisher");
    let observations = services.obs.subscriber_builder().create().unwrap();
    // An observer's subscriber (the services leave room for them): it sees the other
    // agents' actions, which only an agent past its start-up sends.
    let actions = services.actions.subscriber_builder().create().unwrap();
    let deliveries = services.delivery.subscriber_builder().create().unwrap();
    let _listener = services.wake_agents.listener_builder().create().unwrap();
    let wake_world = services.wake_world.notifier_builder().create().unwrap();
    let wake_arbiter = services.wake_arbiter.notifier_builder().create().unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while !services.all_ports_connected() {
        assert!(Instant::now() < deadline, "the deployment never formed");
        std::thread::sleep(Duration::from_millis(5));
    }
    // Like a real agent, Obs(0) and Delivery(0): then world and arbiter are both past
    // their start-up and waiting for actions.
    let (mut have_obs, mut have_delivery) = (false, false);
    while !(have_obs && have_delivery) {
        assert!(Instant::now() < deadline, "no Obs(0) and Delivery(0)");
        have_obs |= observations.receive().unwrap().is_some();
        have_delivery |= deliveries.receive().unwrap().is_some();
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut acted: Vec<u32> = Vec::new();
    while acted.len() + 1 < run.config.n_agents {
        assert!(
            Instant::now() < deadline,
            "not every other agent sent Action(0)"
        );
        while let Some(a) = actions.receive().unwrap() {
            let agent = a.user_header().agent;
            if agent != id as u32 && !acted.contains(&agent) {
                acted.push(agent);
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut sample = publisher.loan_slice(run.config.n_envs).unwrap();
    *sample.user_header_mut() = ActionHeader {
        step: if fault == "step" { 5 } else { 0 },
        agent: id as u32,
        last: 0,
    };
    let mut control = [0.0f32; MAX_CONTROL_DIM];
    if fault == "nan" {
        control[0] = f32::NAN;
    }
    for r in sample.payload_mut() {
        *r = ActionRecord::new(control, [0.0; 4], 3);
    }
    sample.send().unwrap();
    wake_world.notify().unwrap();
    wake_arbiter.notify().unwrap();
    eprintln!("rogue: sent its {fault} action");
    std::thread::sleep(hold);
}

/// The `dims` fault: the world's ports, a valid step 0, and an Obs(1) stating 0-value
/// observations and controls.
fn world_of_other_dims(run: &RunDir, services: &Services, dims: (u32, u32), hold: Duration) {
    let (e, n) = (run.config.n_envs, run.config.n_agents);
    let publisher = services
        .obs
        .publisher_builder()
        .initial_max_slice_len(e * n)
        .create()
        .expect("observation publisher");
    let actions = services.actions.subscriber_builder().create().unwrap();
    let _listener = services.wake_world.listener_builder().create().unwrap();
    let wake_agents = services.wake_agents.notifier_builder().create().unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while !services.all_ports_connected() {
        assert!(Instant::now() < deadline, "the deployment never formed");
        std::thread::sleep(Duration::from_millis(5));
    }
    let send = |step: u64, (obs_dim, control_dim): (u32, u32)| {
        let mut sample = publisher.loan_slice(e * n).unwrap();
        *sample.user_header_mut() = ObsHeader {
            step: StepHeader {
                step,
                n_envs: e as u32,
                n_agents: n as u32,
            },
            obs_dim,
            control_dim,
        };
        for r in sample.payload_mut() {
            *r = ObsRecord::default();
        }
        sample.send().unwrap();
        wake_agents.notify().unwrap();
    };
    send(0, dims);
    let mut acted: Vec<u32> = Vec::new();
    while acted.len() < n {
        assert!(Instant::now() < deadline, "not every agent sent Action(0)");
        while let Some(a) = actions.receive().unwrap() {
            if !acted.contains(&a.user_header().agent) {
                acted.push(a.user_header().agent);
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    send(1, (0, 0));
    eprintln!("rogue: sent an Obs(1) of 0-value observations");
    std::thread::sleep(hold);
}
