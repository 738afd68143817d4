//! A sample on the Zenoh link: its `#[repr(C)]` header bytes, then its records' bytes
//! (`protocol::messages::Plain`), nothing else. On arrival a frame is checked as any
//! received sample is (its length, its shape, an action's fields) before it is
//! published on this host.

use protocol::messages::{
    ActionHeader, ActionRecord, DeliveryRecord, ObsHeader, ObsRecord, Plain, StepHeader,
};
use protocol::ports::{check_action_sample, check_step_sample, Expect, WireError};

use crate::plan::Kind;

/// Appends a sample's header and records to `out` (cleared first).
pub fn encode<H: Plain, P: Plain>(header: &H, records: &[P], out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(H::bytes_of(std::slice::from_ref(header)));
    out.extend_from_slice(P::bytes_of(records));
}

/// A checked frame, ready to be published on this host.
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    Obs(ObsHeader, Vec<ObsRecord>),
    Actions(ActionHeader, Vec<ActionRecord>),
    Delivery(StepHeader, Vec<DeliveryRecord>),
}

impl Frame {
    pub fn kind(&self) -> Kind {
        match self {
            Frame::Obs(..) => Kind::Obs,
            Frame::Actions(..) => Kind::Actions,
            Frame::Delivery(..) => Kind::Delivery,
        }
    }

    pub fn step(&self) -> u64 {
        match self {
            Frame::Obs(h, _) => h.step.step,
            Frame::Actions(h, _) => h.step,
            Frame::Delivery(h, _) => h.step,
        }
    }
}

/// Splits `bytes` into a header and `count` records of `P`.
fn split<H: Plain, P: Plain + Default>(
    kind: &'static str,
    bytes: &[u8],
    count: usize,
) -> Result<(H, Vec<P>), WireError> {
    let h = std::mem::size_of::<H>();
    let want = h + count * std::mem::size_of::<P>();
    let bad = || {
        WireError::Receive {
        kind,
        message: format!(
            "a frame of {} bytes from the other host, expected {want} ({h}-byte header and {count} record(s) of {} bytes): the hosts run different builds or configs",
            bytes.len(),
            std::mem::size_of::<P>()
        ),
    }
    };
    if bytes.len() != want {
        return Err(bad());
    }
    let header = H::read(&bytes[..h]).ok_or_else(bad)?;
    let mut records = vec![P::default(); count];
    if !P::copy_from(&mut records, &bytes[h..]) {
        return Err(bad());
    }
    Ok((header, records))
}

/// Decodes and checks a frame of `kind` against the deployment's shape. The step itself
/// is the receivers' to check (the gateway relays whatever step comes).
pub fn decode(kind: Kind, bytes: &[u8], expect: &Expect) -> Result<Frame, WireError> {
    let (e, n) = (expect.n_envs, expect.n_agents);
    Ok(match kind {
        Kind::Obs => {
            let (h, r): (ObsHeader, Vec<ObsRecord>) = split("observation", bytes, e * n)?;
            check_step_sample("observation", &h.step, r.len(), h.step.step, expect)?;
            Frame::Obs(h, r)
        }
        Kind::Actions => {
            let (h, r): (ActionHeader, Vec<ActionRecord>) = split("action", bytes, e)?;
            check_action_sample(&h, &r, h.step, false, expect)?;
            Frame::Actions(h, r)
        }
        Kind::Delivery => {
            let (h, r): (StepHeader, Vec<DeliveryRecord>) = split("delivery", bytes, e * n)?;
            check_step_sample("delivery", &h, r.len(), h.step, expect)?;
            Frame::Delivery(h, r)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::limits::MAX_CONTROL_DIM;

    const X: Expect = Expect {
        n_envs: 2,
        n_agents: 3,
        steps: 10,
    };

    #[test]
    fn a_frame_round_trips_and_is_checked_on_arrival() {
        let h = ActionHeader {
            step: 4,
            agent: 1,
            last: 0,
        };
        let mut u = [0.0; MAX_CONTROL_DIM];
        u[0] = 0.25;
        let records = vec![ActionRecord::new(u, [1.0; 4], 5); 2];
        let mut bytes = Vec::new();
        encode(&h, &records, &mut bytes);
        assert_eq!(
            decode(Kind::Actions, &bytes, &X),
            Ok(Frame::Actions(h, records.clone()))
        );

        // A frame of another length (another build, another E) is refused whole.
        let err = decode(Kind::Actions, &bytes[..bytes.len() - 1], &X).unwrap_err();
        assert!(err.to_string().contains("expected"), "{err}");
        assert_eq!(err.exit_code(), 6);
        // A record that breaks the protocol is refused as a local sample would be.
        let mut bad = records.clone();
        bad[1] = ActionRecord::new(u, [1.0; 4], 9);
        encode(&h, &bad, &mut bytes);
        let err = decode(Kind::Actions, &bytes, &X).unwrap_err();
        assert!(err.to_string().contains("priority 9"), "{err}");
        assert_eq!(err.exit_code(), 8);
        // An observation of another deployment's shape.
        let oh = ObsHeader {
            step: StepHeader {
                step: 0,
                n_envs: 2,
                n_agents: 2,
            },
            obs_dim: 10,
            control_dim: 2,
        };
        encode(&oh, &vec![ObsRecord::default(); 6], &mut bytes);
        let err = decode(Kind::Obs, &bytes, &X).unwrap_err();
        assert!(matches!(err, WireError::Shape { agents: 2, .. }), "{err}");
    }
}
