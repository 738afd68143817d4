use super::*;
use std::time::{Duration, Instant};

#[test]
fn roles_name_their_nodes() {
    assert_eq!(Role::Agent(3).node_name(), "agent-3");
    assert_eq!(
        Role::all(2),
        vec![Role::World, Role::Arbiter, Role::Agent(0), Role::Agent(1)]
    );
}

#[test]
fn gone_error_names_dead_peer_first() {
    let e = PeerError::Gone {
        waiting: "world waiting for actions".into(),
        step: 7,
        peers: vec![
            (Role::Agent(2), PeerState::Dead),
            (Role::Arbiter, PeerState::Absent),
        ],
    };
    let text = e.to_string();
    assert!(text.contains("step 7"), "{text}");
    assert!(
        text.find("agent-2 (died)").unwrap() < text.find("arbiter").unwrap(),
        "{text}"
    );
}

use Role::{Agent, Arbiter, World};

/// One announcement of a table: (role, awaited, verdict roots).
type Row = (Role, &'static [Role], Option<&'static [Role]>);

/// Announcements as a table of rows, each read back
/// through its text form as the processes read it.
fn table(rows: &[Row]) -> impl Fn(Role) -> Option<Announcement> {
    let rows: Vec<(Role, Announcement)> = rows
        .iter()
        .map(|&(r, awaited, verdict)| {
            let a = Announcement {
                step: 7,
                awaited: awaited.to_vec(),
                verdict: verdict.map(|roots| Verdict {
                    roots: roots.to_vec(),
                    via: vec![],
                }),
            };
            (r, Announcement::parse(&a.to_text(), &Role::all(4)).unwrap())
        })
        .collect();
    move |r: Role| rows.iter().find(|(x, _)| *x == r).map(|(_, a)| a.clone())
}

/// The roles of a graph's rows: world, arbiter, agents.
const ORDER: [Role; 5] = [World, Arbiter, Agent(0), Agent(1), Agent(2)];

const NONE: &[Role] = &[];

#[test]
fn announcements_round_trip_through_their_text() {
    let known = Role::all(3);
    for a in [
        Announcement {
            step: 12,
            awaited: vec![Agent(0), Agent(2)],
            verdict: None,
        },
        Announcement {
            step: 3,
            awaited: vec![World],
            verdict: Some(Verdict {
                roots: vec![Agent(1)],
                via: vec![World, Arbiter],
            }),
        },
        Announcement {
            step: 0,
            awaited: vec![],
            verdict: Some(Verdict {
                roots: vec![Agent(1)],
                via: vec![],
            }),
        },
    ] {
        assert_eq!(Announcement::parse(&a.to_text(), &known), Some(a.clone()));
    }
    assert_eq!(Announcement::parse("", &known), None);
    assert_eq!(Announcement::parse("not a step\n", &known), None);
}

/// Wait-for graphs and the roots each one blames, from the world's point of view
/// (the world waits for what the first column says).
#[test]
fn silent_roots_follow_the_announced_waits() {
    // (announcements: world, arbiter, agent-0, agent-1, agent-2; world awaits;
    //  expected roots; expected via)
    type Case = (
        [&'static [Role]; 5],
        &'static [Role],
        &'static [Role],
        &'static [Role],
    );
    let cases: [Case; 5] = [
        // Nobody else waits: the awaited are the roots.
        (
            [NONE, NONE, NONE, NONE, NONE],
            &[Agent(1)],
            &[Agent(1)],
            NONE,
        ),
        // The arbiter waits on agent-1: through the arbiter to agent-1.
        (
            [NONE, &[Agent(1)], NONE, NONE, NONE],
            &[Arbiter],
            &[Agent(1)],
            &[Arbiter],
        ),
        // A chain: arbiter -> agent-0 -> agent-2.
        (
            [NONE, &[Agent(0)], &[Agent(2)], NONE, NONE],
            &[Arbiter],
            &[Agent(2)],
            &[Arbiter, Agent(0)],
        ),
        // Waits back on the world itself: the world is never its own root.
        (
            [NONE, &[World], NONE, NONE, NONE],
            &[Arbiter, Agent(1)],
            &[Agent(1)],
            &[Arbiter],
        ),
        // A cycle between two agents: both named.
        (
            [NONE, NONE, &[Agent(1)], &[Agent(0)], NONE],
            &[Agent(0)],
            &[Agent(0), Agent(1)],
            NONE,
        ),
    ];
    for (i, (graph, awaited, roots, via)) in cases.iter().enumerate() {
        let rows: Vec<Row> = ORDER
            .iter()
            .zip(graph)
            .map(|(&r, &w)| (r, w, None))
            .collect();
        let announced = table(&rows);
        let got = silent_roots(awaited.to_vec(), Some(World), &announced);
        assert_eq!(got, (roots.to_vec(), via.to_vec()), "case {i}");
    }
}

/// Whatever state a gone peer is read in, its verdict decides the blame.
#[test]
fn a_gone_peers_verdict_hands_over_its_root_whether_it_reads_absent_or_dead() {
    let rows: Vec<Row> = vec![
        (World, &[Agent(1)], Some(&[Agent(1)])),
        (Arbiter, NONE, None),
        (Agent(0), NONE, None),
        (Agent(1), NONE, None),
    ];
    let announced = table(&rows);
    let alive = |r: Role| r == Agent(1) || r == Agent(0);
    for state in [PeerState::Absent, PeerState::Dead] {
        let b = blame(&[(World, state)], Some(Arbiter), &alive, &announced);
        assert_eq!(
            b,
            Blame::Silent {
                roots: vec![Agent(1)],
                via: vec![World]
            },
            "{state:?}"
        );
    }
    // Gone without a verdict: reported as found.
    let b = blame(
        &[(Agent(0), PeerState::Dead)],
        Some(Arbiter),
        &alive,
        &announced,
    );
    assert_eq!(b, Blame::Gone(vec![(Agent(0), PeerState::Dead)]));
    // One with a verdict, one without: the one without is the news.
    let b = blame(
        &[(World, PeerState::Absent), (Agent(0), PeerState::Dead)],
        Some(Arbiter),
        &alive,
        &announced,
    );
    assert_eq!(b, Blame::Gone(vec![(Agent(0), PeerState::Dead)]));
    // The verdict's root is gone too: nothing is handed over.
    let b = blame(
        &[(World, PeerState::Absent)],
        Some(Arbiter),
        &|_| false,
        &announced,
    );
    assert_eq!(b, Blame::Gone(vec![(World, PeerState::Absent)]));
    // A verdict naming this process is not handed back to it.
    let b = blame(
        &[(World, PeerState::Dead)],
        Some(Agent(1)),
        &alive,
        &announced,
    );
    assert_eq!(b, Blame::Gone(vec![(World, PeerState::Dead)]));
}

/// A waiter of `me` on a deployment of its own (a prefix of this test), announcing
/// in `dir`, with one in-process event service to wait on.
fn test_waiter(
    prefix: &str,
    dir: &std::path::Path,
    me: Role,
    peers: Vec<Role>,
    silence: Duration,
) -> Waiter {
    use iceoryx2::prelude::ServiceName;
    let iox = crate::services::iox_config(prefix).unwrap();
    let node = crate::services::create_node(&iox, &me.node_name()).unwrap();
    let listener = node
        .service_builder(&ServiceName::new("test/wake").unwrap())
        .event()
        .open_or_create()
        .unwrap()
        .listener_builder()
        .create()
        .unwrap();
    Waiter {
        node,
        listener,
        peers,
        liveness_poll: Duration::from_millis(50),
        peer_silence: silence,
        announce: None,
    }
    .announcing_in(dir, me)
}

fn test_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("pdc-peers-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A long wait is announced while it lasts and removed when it ends well.
#[test]
fn a_long_wait_is_announced_and_its_announcement_removed_on_a_good_end() {
    let dir = test_dir("good-end");
    let prefix = format!("pdcpeers{}a", std::process::id());
    let w = test_waiter(&prefix, &dir, World, vec![], Duration::from_secs(30));
    let start = Instant::now();
    let seen: std::cell::RefCell<Option<Option<String>>> = std::cell::RefCell::new(None);
    let ended = w.wait_until(
        "world waiting for actions",
        3,
        || {
            if start.elapsed() > Duration::from_millis(1300) && seen.borrow().is_none() {
                *seen.borrow_mut() = Some(std::fs::read_to_string(dir.join("world")).ok());
            }
            Ok(start.elapsed() > Duration::from_millis(1500))
        },
        || vec![Agent(1)],
        false,
    );
    assert!(matches!(ended, Ok(true)), "{ended:?}");
    let during = seen.take().flatten().expect("announced during the wait");
    assert_eq!(
        Announcement::parse(&during, &Role::all(3)),
        Some(Announcement {
            step: 3,
            awaited: vec![Agent(1)],
            verdict: None
        })
    );
    assert!(!dir.join("world").exists(), "removed after a good end");
    drop(w);
    crate::services::tests::remove_prefix_files(&prefix);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A wait that ends in silence keeps its announcement, with the verdict, for whoever
/// finds this process gone.
#[test]
fn a_silent_end_keeps_the_announcement_with_its_verdict() {
    let dir = test_dir("silent-end");
    let prefix = format!("pdcpeers{}b", std::process::id());
    let iox = crate::services::iox_config(&prefix).unwrap();
    // agent-1 is alive (a node of its name) and never sends anything.
    let _agent = crate::services::create_node(&iox, &Agent(1).node_name()).unwrap();
    let w = test_waiter(
        &prefix,
        &dir,
        World,
        vec![Agent(1)],
        Duration::from_millis(1500),
    );
    let ended = w.wait_until(
        "world waiting for actions",
        9,
        || Ok(false),
        || vec![Agent(1)],
        false,
    );
    match ended {
        Err(PeerError::Silent { peers, .. }) => assert_eq!(peers, vec![Agent(1)]),
        other => panic!("expected silence, got {other:?}"),
    }
    let kept = std::fs::read_to_string(dir.join("world")).expect("kept after a failure");
    assert_eq!(
        Announcement::parse(&kept, &Role::all(3)),
        Some(Announcement {
            step: 9,
            awaited: vec![Agent(1)],
            verdict: Some(Verdict {
                roots: vec![Agent(1)],
                via: vec![]
            })
        })
    );
    drop((w, _agent));
    crate::services::tests::remove_prefix_files(&prefix);
    let _ = std::fs::remove_dir_all(&dir);
}
