//! `pdc-rogue-host --connect ENDPOINT --key KEY --frame F --n-envs E`: a Zenoh peer that
//! joins a deployment's link and publishes one frame a gateway must refuse, on `KEY`
//! (the data key of a host, e.g. `pdc/pdc/data/b/actions`), for the gateway exit-code
//! tests. It publishes every 100 ms until killed (the gateway may subscribe later).
//!
//! - `short`: an action frame one byte short (another build or config): exit 6.
//! - `priority`: a well-formed action frame of agent 0 whose records carry priority
//!   level 9 (levels are 3-bit, 0..=7): it breaks the protocol, exit 8.

use std::time::Duration;

use gateway::wire::encode;
use protocol::limits::MAX_CONTROL_DIM;
use protocol::messages::{ActionHeader, ActionRecord};
use zenoh::Wait;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str| {
        let i = args
            .iter()
            .position(|a| a == name)
            .unwrap_or_else(|| panic!("{name} missing"));
        args[i + 1].clone()
    };
    let (connect, key, frame) = (arg("--connect"), arg("--key"), arg("--frame"));
    let n_envs: usize = arg("--n-envs").parse().expect("--n-envs");
    let header = ActionHeader {
        step: 0,
        agent: 0,
        last: 0,
    };
    let level = if frame == "priority" { 9 } else { 3 };
    let records = vec![ActionRecord::new([0.0; MAX_CONTROL_DIM], [0.0; 4], level); n_envs];
    let mut bytes = Vec::new();
    encode(&header, &records, &mut bytes);
    match frame.as_str() {
        "short" => {
            bytes.pop();
        }
        "priority" => {}
        other => panic!("unknown --frame {other}"),
    }
    let mut z = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"peer\"".to_string()),
        ("connect/endpoints", format!("[\"{connect}\"]")),
        ("scouting/multicast/enabled", "false".into()),
    ] {
        z.insert_json5(k, &v).expect("zenoh config");
    }
    let session = zenoh::open(z).wait().expect("zenoh session");
    let publisher = session.declare_publisher(key).wait().expect("publisher");
    eprintln!("rogue host: publishing a {frame} frame");
    loop {
        publisher.put(bytes.clone()).wait().expect("put");
        std::thread::sleep(Duration::from_millis(100));
    }
}
