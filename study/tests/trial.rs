//! The virtual user study end to end: the simulated devices, the controller, the scenario and
//! the simulated operator in lockstep on the manual clock.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use tandem_controller::mapping::MappingMode;
use tandem_controller::supervisor::Mode;
use tandem_rig::RigConfig;
use tandem_study::StudyRigConfig;
use tandem_study::{
    OperatorKind, Sample, SimRig, TrialError, TrialObserver, TrialSummary, run_trial,
    score_statistics,
};

fn rig(duration: f64) -> StudyRigConfig {
    let mut config = RigConfig::embedded_default().unwrap().study_rig();
    config.study.duration = duration;
    config
}

/// Every sample's values, as bits.
#[derive(Default)]
struct Fingerprint {
    bits: Vec<u64>,
    settling_cycles: u64,
    modes: Vec<(Mode, Option<MappingMode>)>,
}

impl TrialObserver for Fingerprint {
    fn settling(&mut self, _elapsed: f64) {
        self.settling_cycles += 1;
    }

    fn sample(&mut self, s: &Sample) {
        self.bits.extend(
            [
                s.time,
                s.tcp.x,
                s.tcp.y,
                s.tcp.z,
                s.sphere.centre.x,
                s.sphere.centre.y,
                s.sphere.spot_yaw,
                s.camera.translation.vector.x,
                s.index.value,
            ]
            .map(f64::to_bits),
        );
        self.modes.push((s.mode, s.mapping.map(|m| m.mode)));
    }
}

#[test]
fn the_same_seed_gives_the_same_trial_bit_for_bit() {
    let config = rig(10.0);
    let mut first = Fingerprint::default();
    let mut second = Fingerprint::default();
    let a = run_trial(&config, OperatorKind::Expert, 7, &mut first).unwrap();
    let b = run_trial(&config, OperatorKind::Expert, 7, &mut second).unwrap();
    assert_eq!(a, b);
    assert_eq!(a.score.to_bits(), b.score.to_bits());
    assert_eq!(first.bits, second.bits);
    assert_eq!(first.settling_cycles, second.settling_cycles);

    let mut other = Fingerprint::default();
    let c = run_trial(&config, OperatorKind::Expert, 8, &mut other).unwrap();
    assert_ne!(first.bits, other.bits, "another seed, another trial");
    assert_ne!(a.score, c.score);
}

#[test]
fn a_trial_scores_every_cycle_and_its_summary_adds_up() {
    let config = rig(20.0);
    let mut seen = Fingerprint::default();
    let summary = run_trial(&config, OperatorKind::Expert, 3, &mut seen).unwrap();
    // 20 s at 1 kHz, every cycle engaged: the deadman is held the whole trial.
    assert_eq!(summary.samples, 20_000);
    assert_eq!(seen.modes.len(), 20_000);
    assert!(seen.modes.iter().all(|(mode, _)| *mode == Mode::Engaged));
    let rate = seen
        .modes
        .iter()
        .filter(|(_, m)| *m == Some(MappingMode::Rate))
        .count();
    assert!(
        (summary.rate_share - rate as f64 / 20_000.0).abs() < 1e-12,
        "{summary:?}"
    );
    assert!((summary.position_share + summary.rate_share - 1.0).abs() < 1e-12);
    // The sphere starts 0.7 m beyond the TCP's reach at rest: the operator must drive the
    // base through the bubble's wall, and it turns the camera as the spot turns.
    assert!(summary.rate_share > 0.1, "{summary:?}");
    assert!(summary.base_distance > 0.5, "{summary:?}");
    assert!(summary.camera_yaw_travel > 0.1, "{summary:?}");
    // Settling: take-off and the climb to the camera pose of Eq. 2 (about 5 m up).
    assert!(
        (3.0..40.0).contains(&summary.settle_time),
        "{}",
        summary.settle_time
    );
    assert_eq!(
        seen.settling_cycles,
        (summary.settle_time * 1000.0).round() as u64 + 1
    );
    assert!((0.0..=100.0).contains(&summary.score));
    assert!(summary.mean_distance > 0.0 && summary.mean_alpha >= 0.0);
}

#[test]
fn over_ten_seeds_the_expert_scores_clearly_above_the_novice() {
    let config = rig(60.0);
    let trials = |kind| -> Vec<TrialSummary> {
        (1..=10)
            .map(|seed| run_trial(&config, kind, seed, &mut ()).unwrap())
            .collect()
    };
    let experts = trials(OperatorKind::Expert);
    let novices = trials(OperatorKind::Novice);
    let (expert_mean, expert_std) = score_statistics(&experts);
    let (novice_mean, novice_std) = score_statistics(&novices);
    let scores = |t: &[TrialSummary]| t.iter().map(|t| t.score).collect::<Vec<_>>();
    let report = format!(
        "expert {expert_mean:.1} +- {expert_std:.1} {:?}, novice {novice_mean:.1} +- {novice_std:.1} {:?}",
        scores(&experts),
        scores(&novices)
    );
    // Clearly: the means 20 points apart and well separated relative to the spread.
    assert!(expert_mean - novice_mean > 20.0, "{report}");
    let pooled = ((expert_std.powi(2) + novice_std.powi(2)) / 2.0).sqrt();
    assert!(expert_mean - novice_mean > 2.0 * pooled, "{report}");
    // The expert keeps the tool closer, on the spot's side.
    let mean = |t: &[TrialSummary], f: fn(&TrialSummary) -> f64| {
        t.iter().map(f).sum::<f64>() / t.len() as f64
    };
    assert!(
        mean(&experts, |t| t.mean_alpha) < mean(&novices, |t| t.mean_alpha),
        "{report}"
    );
}

#[test]
fn a_camera_that_cannot_reach_its_pose_is_an_error_not_a_score() {
    // A drone whose battery is already low never takes off, so the camera never gets there.
    let mut config = rig(5.0);
    config.drone.battery_initial = 0.1;
    config.study.settle_timeout = 5.0;
    let error = run_trial(&config, OperatorKind::Expert, 1, &mut ()).unwrap_err();
    match &error {
        TrialError::NotSettled {
            timeout, engaged, ..
        } => {
            assert_eq!(*timeout, 5.0);
            assert!(*engaged, "the operator engaged; only the camera is missing");
        }
        other => panic!("{other:?}"),
    }
    assert!(
        error.to_string().contains("not in place after 5 s"),
        "{error}"
    );
}

#[test]
fn a_bad_study_value_is_named() {
    let mut config = rig(5.0);
    config.study.novice.reaction_delay = -1.0;
    let error = SimRig::new(&config, OperatorKind::Novice, 1).unwrap_err();
    assert!(
        error.to_string().contains("study.novice.reaction_delay"),
        "{error}"
    );
    let mut config = rig(5.0);
    config.study.scenario.size = [0.2, 8.0];
    let error = SimRig::new(&config, OperatorKind::Expert, 1).unwrap_err();
    assert!(error.to_string().contains("study.scenario."), "{error}");
}
