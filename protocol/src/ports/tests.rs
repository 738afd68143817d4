use super::*;
use crate::limits::MAX_CONTROL_DIM;

const X: Expect = Expect {
    n_envs: 2,
    n_agents: 3,
    steps: 10,
};

fn action(control: f32, priority: u8) -> ActionRecord {
    let mut u = [0.0; MAX_CONTROL_DIM];
    u[1] = control;
    ActionRecord::new(u, [0.0; 4], priority)
}

fn header(step: u64, agent: u32) -> ActionHeader {
    ActionHeader {
        step,
        agent,
        last: (step == X.steps) as u32,
    }
}

#[test]
fn a_step_sample_must_have_the_step_and_the_deployments_shape() {
    let h = StepHeader {
        step: 4,
        n_envs: 2,
        n_agents: 3,
    };
    assert_eq!(check_step_sample("delivery", &h, 6, 4, &X), Ok(()));
    let err = check_step_sample("delivery", &h, 6, 5, &X).unwrap_err();
    assert_eq!(
        err.to_string(),
        "delivery sample for step 4, expected step 5"
    );
    let wrong_n = StepHeader { n_agents: 2, ..h };
    let err = check_step_sample("observation", &wrong_n, 6, 4, &X).unwrap_err();
    assert!(matches!(err, WireError::Shape { agents: 2, .. }), "{err}");
    assert_eq!(err.exit_code(), 8);
    let err = check_step_sample("observation", &h, 5, 4, &X).unwrap_err();
    assert!(err.to_string().contains("in 5 record(s)"), "{err}");
}

#[test]
fn an_observation_must_be_of_the_dimensions_the_agent_was_built_for() {
    let multiwalker = Dims {
        obs: 17,
        control: 4,
    };
    let h = ObsHeader {
        step: StepHeader {
            step: 4,
            n_envs: 2,
            n_agents: 3,
        },
        obs_dim: 17,
        control_dim: 4,
    };
    assert_eq!(check_obs_sample(&h, 6, 4, &X, multiwalker), Ok(()));
    let coverage = Dims {
        obs: 10,
        control: 2,
    };
    let err = check_obs_sample(&h, 6, 4, &X, coverage).unwrap_err();
    assert_eq!(
        err.to_string(),
        "observation sample of an environment with 17-value observations and 4-value controls; this agent was built for 10 and 2"
    );
    assert_eq!(err.exit_code(), 8);
    // The step and shape are checked first.
    let err = check_obs_sample(&h, 6, 5, &X, multiwalker).unwrap_err();
    assert!(matches!(err, WireError::Step { .. }), "{err}");
}

#[test]
fn an_action_sample_is_checked_field_by_field() {
    let ok = [action(0.5, 7), action(-1.0, 0)];
    assert_eq!(
        check_action_sample(&header(3, 1), &ok, 3, false, &X),
        Ok(())
    );
    // A slot past the environment's control dimension must be finite too (zero).
    let mut unused_slot_inf = action(0.0, 1);
    unused_slot_inf.control[MAX_CONTROL_DIM - 1] = f32::INFINITY;
    let cases: [(ActionHeader, Vec<ActionRecord>, &str); 7] = [
        (header(3, 3), ok.to_vec(), "agents 0..3"),
        (header(2, 1), ok.to_vec(), "for step 2, expected step 3"),
        (header(3, 1), ok[..1].to_vec(), "in 1 record(s)"),
        (header(3, 1), vec![action(0.0, 8), ok[1]], "priority 8"),
        (
            header(3, 1),
            vec![ok[0], action(f32::NAN, 1)],
            "non-finite control NaN for instance 1",
        ),
        (
            header(3, 1),
            vec![ok[0], unused_slot_inf],
            "non-finite control inf for instance 1",
        ),
        (
            ActionHeader {
                last: 1,
                ..header(3, 1)
            },
            ok.to_vec(),
            "last = 1, expected 0",
        ),
    ];
    for (h, records, words) in cases {
        let err = check_action_sample(&h, &records, 3, false, &X).unwrap_err();
        assert!(err.to_string().contains(words), "{err} lacks {words:?}");
        assert_eq!(err.exit_code(), 8);
    }
}

#[test]
fn an_early_acknowledgement_is_accepted_only_by_who_asks_for_it() {
    // An acknowledgement's records are not read.
    let ack = [action(f32::NAN, 9), action(0.0, 0)];
    assert_eq!(
        check_action_sample(&header(10, 0), &ack, 9, true, &X),
        Ok(())
    );
    let err = check_action_sample(&header(10, 0), &ack, 9, false, &X).unwrap_err();
    assert!(matches!(
        err,
        WireError::Step {
            got: 10,
            expected: 9,
            ..
        }
    ));
    // The last step without `last` set is not an acknowledgement.
    let h = ActionHeader {
        last: 0,
        ..header(10, 0)
    };
    assert!(check_action_sample(&h, &ack, 10, true, &X).is_err());
}
