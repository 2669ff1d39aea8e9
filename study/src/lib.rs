#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

mod operator;
pub mod report;
mod scenario;
mod trial;

pub use operator::{
    OperatorHandle, OperatorPhase, OperatorProfile, OperatorSetup, SimOperator, View,
};
pub use scenario::{
    IndexConfig, Pole, SCENARIO_STREAM, SCENARIO_SUBSTEP, Scenario, ScenarioConfig,
    ScoreAccumulator, Sphere, TaskIndex, task_index,
};
pub use trial::{
    OperatorKind, Sample, ScoredCycle, SimRig, StudyConfig, StudyRigConfig, TrialError,
    TrialObserver, TrialProgress, TrialScorer, TrialSummary, run_trial, score_statistics,
};
