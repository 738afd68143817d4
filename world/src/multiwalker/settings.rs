//! Settings of the port that its calibration against PettingZoo's Box2D chose or varied
//! (`results/fidelity/REPORT.md`): where the walkers start, and the rapier settings a
//! calibration study can change.

use rapier2d::prelude::*;

/// Where the walkers start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Spawn {
    /// Straight legs hanging from the hull, the hull raised to the hip anchors (the
    /// legs where PettingZoo creates them): the walker drops 0.27 m onto its feet.
    Lifted,
    /// The pose Box2D's position solver makes of PettingZoo's spawn in its first two
    /// steps ([`SETTLED`]): feet on the ground, knees bent, at rest.
    Settled,
}

/// PettingZoo's spawn as Box2D leaves it after two steps of zero action (hull offset
/// from its spawn x and above the terrain, m; hull angle; the four joint angles, rad;
/// the package's height above the terrain, m), printed by
/// `world/tests/pettingzoo_spawn.py` (the random push of ±5 N moves the figures by
/// about a millimetre and a milliradian from run to run).
pub const SETTLED: SettledPose = SettledPose {
    hull_dx: -0.0179,
    hull_dy: 2.3992,
    hull_angle: -0.0052,
    joints: [0.4352, -0.8849, 0.3380, -0.8834],
    package_dy: 3.388,
};

/// See [`SETTLED`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SettledPose {
    pub hull_dx: f32,
    pub hull_dy: f32,
    pub hull_angle: f32,
    pub joints: [f32; 4],
    pub package_dy: f32,
}

/// Rapier settings a calibration study varies (`multiwalker --solver key=value,...`);
/// `None` keeps rapier's default. What each did to the fidelity suite:
/// `results/fidelity/REPORT.md`.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SolverTuning {
    /// Contacts between moving bodies: natural frequency (Hz), damping ratio.
    pub contact: Option<(f32, f32)>,
    /// Contacts with the terrain.
    pub static_contact: Option<(f32, f32)>,
    /// The joints' positional constraints and limits.
    pub joint: Option<(f32, f32)>,
    pub warmstart_joints: Option<bool>,
    pub stabilization_iterations: Option<usize>,
    pub friction_in_bias_pass: Option<bool>,
    pub contact_recycling: Option<bool>,
    pub max_corrective_velocity: Option<f32>,
    pub prediction_distance: Option<f32>,
    /// Box2D's rule for joint limits, with this slop (rad): a limit acts in a step
    /// only if the joint starts the step at or past it, so a fast joint overshoots.
    pub late_limits: Option<f32>,
}

impl SolverTuning {
    /// Sets one setting from `key=value` text, naming what is wrong.
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), TuningError> {
        let bad = |expected: &'static str| TuningError::Value {
            key: key.to_string(),
            value: value.to_string(),
            expected,
        };
        let float = || value.parse::<f32>().map_err(|_| bad("a number"));
        let pair = || -> Result<(f32, f32), TuningError> {
            let (a, b) = value.split_once('/').ok_or_else(|| bad("HZ/DAMPING"))?;
            match (a.parse(), b.parse()) {
                (Ok(a), Ok(b)) => Ok((a, b)),
                _ => Err(bad("HZ/DAMPING")),
            }
        };
        let flag = || match value {
            "1" | "true" => Ok(true),
            "0" | "false" => Ok(false),
            _ => Err(bad("true or false")),
        };
        match key {
            "contact" => self.contact = Some(pair()?),
            "static_contact" => self.static_contact = Some(pair()?),
            "joint" => self.joint = Some(pair()?),
            "warmstart_joints" => self.warmstart_joints = Some(flag()?),
            "stabilization_iterations" => {
                self.stabilization_iterations = Some(value.parse().map_err(|_| bad("a count"))?)
            }
            "friction_in_bias_pass" => self.friction_in_bias_pass = Some(flag()?),
            "contact_recycling" => self.contact_recycling = Some(flag()?),
            "max_corrective_velocity" => self.max_corrective_velocity = Some(float()?),
            "prediction_distance" => self.prediction_distance = Some(float()?),
            "late_limits" => self.late_limits = Some(float()?),
            _ => return Err(TuningError::UnknownKey(key.to_string())),
        }
        Ok(())
    }

    pub(super) fn apply(&self, p: &mut IntegrationParameters) {
        if let Some((hz, damping)) = self.contact {
            p.contact_softness = SpringCoefficients::new(hz, damping);
        }
        if let Some((hz, damping)) = self.static_contact {
            p.static_contact_softness = SpringCoefficients::new(hz, damping);
        }
        if let Some(v) = self.warmstart_joints {
            p.warmstart_joints = v;
        }
        if let Some(v) = self.stabilization_iterations {
            p.num_internal_stabilization_iterations = v;
        }
        if let Some(v) = self.friction_in_bias_pass {
            p.friction_in_bias_pass = v;
        }
        if let Some(v) = self.contact_recycling {
            p.contact_recycling = v;
        }
        if let Some(v) = self.max_corrective_velocity {
            p.normalized_max_corrective_velocity = v;
        }
        if let Some(v) = self.prediction_distance {
            p.normalized_prediction_distance = v;
        }
    }

    pub(super) fn apply_to_joint(&self, joint: &mut GenericJoint) {
        if let Some((hz, damping)) = self.joint {
            joint.softness = SpringCoefficients::new(hz, damping);
        }
    }
}

/// A `--solver` setting that cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TuningError {
    #[error("unknown solver setting {0:?}")]
    UnknownKey(String),
    #[error("{key}: {value:?} is not {expected}")]
    Value {
        key: String,
        value: String,
        expected: &'static str,
    },
}
