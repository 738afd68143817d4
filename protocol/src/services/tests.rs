use super::*;

#[test]
fn the_config_file_loads_back_as_the_deployments_config() {
    let dir = std::env::temp_dir().join(format!("pdc-iox-config-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = write_iox_config_file(&dir).unwrap();
    let file = iceoryx2::config::Config::from_file(
        &iceoryx2::prelude::FilePath::new(path.to_string_lossy().as_bytes()).unwrap(),
    )
    .unwrap();
    assert_eq!(file, iox_config(&deployment_prefix(&dir)).unwrap());
    assert!(!file.global.node.cleanup_dead_nodes_on_destruction);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_full_deployment_is_the_sum_of_its_roles_ports() {
    let all = PortCounts::of(&Role::all(3));
    assert_eq!(
        all,
        PortCounts {
            obs_publishers: 1,
            obs_subscribers: 4, // 3 agents and the arbiter
            action_publishers: 3,
            action_subscribers: 2,
            delivery_publishers: 1,
            delivery_subscribers: 3,
            agent_listeners: 3,
            world_listeners: 1,
            arbiter_listeners: 1,
        }
    );
    let host_a = PortCounts::of(&[Role::World, Role::Arbiter]);
    assert!(all.covers(&host_a) && !host_a.covers(&all));
    let host_b = PortCounts::of(&[Role::Agent(0), Role::Agent(1), Role::Agent(2)]);
    let mut sum = host_a;
    sum.obs_subscribers += host_b.obs_subscribers;
    sum.action_publishers += host_b.action_publishers;
    sum.delivery_subscribers += host_b.delivery_subscribers;
    sum.agent_listeners += host_b.agent_listeners;
    assert_eq!(sum, all);
}

#[test]
fn a_service_another_process_is_creating_is_a_race_not_a_failure() {
    use PublishSubscribeOpenOrCreateError as PubSub;
    assert!(
        PubSub::PublishSubscribeOpenError(PublishSubscribeOpenError::DoesNotExist)
            .is_creation_race()
    );
    assert!(
        PubSub::PublishSubscribeOpenError(PublishSubscribeOpenError::HangsInCreation)
            .is_creation_race()
    );
    assert!(PubSub::PublishSubscribeCreateError(
        PublishSubscribeCreateError::IsBeingCreatedByAnotherInstance
    )
    .is_creation_race());
    assert!(PubSub::SystemInFlux.is_creation_race());
    // A service of another shape, or too many nodes, is a real failure: no retry.
    assert!(
        !PubSub::PublishSubscribeOpenError(PublishSubscribeOpenError::IncompatibleTypes)
            .is_creation_race()
    );
    assert!(
        !PubSub::PublishSubscribeOpenError(PublishSubscribeOpenError::ExceedsMaxNumberOfNodes)
            .is_creation_race()
    );
    assert!(
        EventOpenOrCreateError::EventOpenError(EventOpenError::DoesNotExist).is_creation_race()
    );
    assert!(!EventOpenOrCreateError::EventOpenError(
        EventOpenError::DoesNotSupportRequestedAmountOfListeners
    )
    .is_creation_race());
    assert!(NodeCreationFailure::UnableToGenerateUniqueNodeId.is_creation_race());
    assert!(!NodeCreationFailure::InsufficientPermissions.is_creation_race());
}

/// Every process of a deployment opens the same services at start-up. With iceoryx2's
/// creation timeout cut from 1 s to zero, each node that meets another's creation in
/// progress gets at once the `DoesNotExist` a loaded machine gives after a second
/// (an evaluation on this project's 2-core machine failed so); all must still open
/// every service.
#[test]
fn nodes_opening_one_deployments_services_at_once_all_get_them() {
    use std::sync::{Arc, Barrier};
    let config = Config::from_toml(
        "env = \"coverage\"\nn_agents = 3\nsteps = 100\nmethod = \"priority\"\nslots = 1\n",
        "test",
        &[],
    )
    .unwrap();
    let nodes = config.n_agents + 2 + GATEWAY_NODES + OBSERVERS; // the most the services take
    for round in 0..20 {
        let dir =
            std::env::temp_dir().join(format!("pdc-open-race-{}-{round}", std::process::id()));
        let prefix = deployment_prefix(&dir);
        let mut iox = iox_config(&prefix).unwrap();
        iox.global.creation_timeout = std::time::Duration::ZERO;
        let start = Arc::new(Barrier::new(nodes));
        let opened = Arc::new(Barrier::new(nodes));
        let handles: Vec<_> = (0..nodes)
            .map(|i| {
                let (iox, config) = (iox.clone(), config.clone());
                let (start, opened) = (start.clone(), opened.clone());
                std::thread::spawn(move || {
                    let node = create_node(&iox, &format!("node{i}")).unwrap();
                    start.wait();
                    let services = Services::open(&node, &config).map(|_| ());
                    // Hold the services until all have them: a service whose last
                    // node left is removed, and this test is about its creation.
                    opened.wait();
                    services.map_err(|e| e.to_string())
                })
            })
            .collect();
        for handle in handles {
            if let Err(e) = handle.join().unwrap() {
                panic!("round {round}: {e}");
            }
        }
        remove_shm_files(&iox, &prefix);
    }
}

/// A deployment's first node creates its node counter (`…global_mgmt`) and the others
/// open it. A node that finds the counter still in creation (iceoryx2 makes it
/// write-only until it is initialised) past its `creation_timeout` fails with
/// `UnableToGenerateUniqueNodeId` (seen in CI on a loaded machine); it must get its
/// node once the creator finishes. Here the creator is held mid-creation by hand.
#[test]
fn a_node_that_finds_the_node_counter_in_creation_waits_for_it() {
    use std::os::unix::fs::PermissionsExt;
    let dir = std::env::temp_dir().join(format!("pdc-node-race-{}", std::process::id()));
    let prefix = deployment_prefix(&dir);
    let mut iox = iox_config(&prefix).unwrap();
    iox.global.creation_timeout = std::time::Duration::ZERO;
    // The counter as its creator leaves it, then as it is while in creation.
    drop(create_node(&iox, "first").unwrap());
    let counter = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| {
            let name = p.file_name().unwrap().to_string_lossy();
            name.starts_with(&prefix) && name.ends_with(".global_mgmt")
        })
        .expect("the first node created the node counter");
    let initialised = std::fs::read(&counter).unwrap();
    std::fs::write(&counter, vec![0u8; initialised.len()]).unwrap();
    std::fs::set_permissions(&counter, std::fs::Permissions::from_mode(0o200)).unwrap();

    let second = {
        let iox = iox.clone();
        std::thread::spawn(move || create_node(&iox, "second").map(|_| ()))
    };
    std::thread::sleep(std::time::Duration::from_millis(300));
    std::fs::write(&counter, &initialised).unwrap();
    std::fs::set_permissions(&counter, std::fs::Permissions::from_mode(0o600)).unwrap();
    let second = second.join().unwrap();
    remove_shm_files(&iox, &prefix);
    second.expect("the node is created once its counter is");
}

/// What a test's deployment left in /dev/shm.
fn remove_shm_files(iox: &iceoryx2::config::Config, prefix: &str) {
    let _ = clean_dead_nodes(iox);
    remove_prefix_files(prefix);
}

/// Removes what iceoryx2 keeps of a test's prefix once its nodes are dropped.
pub(crate) fn remove_prefix_files(prefix: &str) {
    for entry in std::fs::read_dir("/dev/shm")
        .into_iter()
        .flatten()
        .flatten()
    {
        if entry.file_name().to_string_lossy().starts_with(prefix) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

#[test]
fn prefix_is_stable_per_folder_and_differs_between_folders() {
    let a = deployment_prefix(Path::new("/tmp/run-a"));
    assert_eq!(a, deployment_prefix(Path::new("/tmp/run-a")));
    assert_ne!(a, deployment_prefix(Path::new("/tmp/run-b")));
    assert!(iox_config(&a).is_ok());
}
