//! What `tandem sim` prints and records: the per-trial summary, the study's statistics, and a
//! per-sample CSV recording.

use std::io::Write;

use nalgebra::{Isometry3, Vector3};
use serde::Serialize;
use tandem_controller::mapping::MappingOutput;
use tandem_controller::supervisor::Mode;
use tandem_hal::camera::yaw_of;

use crate::scenario::{Sphere, TaskIndex};
use crate::trial::{OperatorKind, Sample, TrialObserver, TrialSummary, score_statistics};

/// Every trial of one `tandem sim` run, with the mean and standard deviation of the scores (the
/// `--json` output).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StudyReport {
    /// The operator of every trial.
    pub operator: OperatorKind,
    /// The trials, in the order of their seeds.
    pub trials: Vec<TrialSummary>,
    /// Mean of the trials' scores.
    pub mean_score: f64,
    /// Sample standard deviation of the trials' scores (0 for one trial).
    pub std_score: f64,
}

impl StudyReport {
    /// The report of `trials`.
    pub fn new(operator: OperatorKind, trials: Vec<TrialSummary>) -> Self {
        let (mean_score, std_score) = score_statistics(&trials);
        StudyReport {
            operator,
            trials,
            mean_score,
            std_score,
        }
    }

    /// The report for people: one trial in full, or one line per trial and the statistics.
    pub fn to_text(&self) -> String {
        match self.trials.as_slice() {
            [one] => summary_text(one),
            trials => {
                let mut out = String::from(
                    "trial   seed  score  mean D (m)  mean alpha (deg)  position  rate   base (m)  camera yaw (deg)\n",
                );
                for (i, t) in trials.iter().enumerate() {
                    out.push_str(&format!(
                        "{:>5} {:>6} {:>6.1} {:>11.3} {:>17.1} {:>8.0}% {:>4.0}% {:>10.2} {:>17.0}\n",
                        i + 1,
                        t.seed,
                        t.score,
                        t.mean_distance,
                        t.mean_alpha.to_degrees(),
                        100.0 * t.position_share,
                        100.0 * t.rate_share,
                        t.base_distance,
                        t.camera_yaw_travel.to_degrees(),
                    ));
                }
                out.push_str(&format!(
                    "{} trials, {} operator: score {:.1} +- {:.1} (mean +- standard deviation)\n",
                    trials.len(),
                    self.operator.as_str(),
                    self.mean_score,
                    self.std_score
                ));
                out
            }
        }
    }
}

/// One trial's summary for people.
pub fn summary_text(t: &TrialSummary) -> String {
    format!(
        "trial: {} operator, seed {}, {:.1} s scored after {:.1} s to settle\n\
         score:              {:.1} (100 x mean index of Eq. 8)\n\
         mean D:             {:.3} m\n\
         mean alpha:         {:.1} deg\n\
         position control:   {:.0}% of the time\n\
         rate control:       {:.0}% of the time\n\
         base distance:      {:.2} m\n\
         camera yaw turned:  {:.0} deg\n",
        t.operator.as_str(),
        t.seed,
        t.duration,
        t.settle_time,
        t.score,
        t.mean_distance,
        t.mean_alpha.to_degrees(),
        100.0 * t.position_share,
        100.0 * t.rate_share,
        t.base_distance,
        t.camera_yaw_travel.to_degrees(),
    )
}

/// The columns of a recording.
pub const CSV_HEADER: &str = "seed,t,tcp_x,tcp_y,tcp_z,sphere_x,sphere_y,sphere_z,spot_yaw,\
camera_x,camera_y,camera_z,camera_yaw,alpha,distance,index,mode,mapping,\
target_x,target_y,target_z,so_x,so_y,so_yaw,tip_distance,stylus_yaw";

/// Records every scored sample as a CSV row (units: s, m, rad; world frame `s`). Write errors
/// do not stop the trial: the first one is kept for [`finish`](CsvRecorder::finish).
#[derive(Debug)]
pub struct CsvRecorder<W: Write> {
    out: W,
    seed: u64,
    error: Option<std::io::Error>,
}

impl<W: Write> CsvRecorder<W> {
    /// A recorder writing the header to `out`.
    pub fn new(mut out: W) -> Self {
        let error = writeln!(out, "{CSV_HEADER}").err();
        CsvRecorder {
            out,
            seed: 0,
            error,
        }
    }

    /// The seed written in the following rows (one recording can hold several trials).
    pub fn set_seed(&mut self, seed: u64) {
        self.seed = seed;
    }

    /// Flushes and returns the writer.
    ///
    /// # Errors
    /// The first write error of the recording.
    pub fn finish(mut self) -> std::io::Result<W> {
        if let Some(error) = self.error.take() {
            return Err(error);
        }
        self.out.flush()?;
        Ok(self.out)
    }
}

impl<W: Write> CsvRecorder<W> {
    /// One control cycle of a run without a task (`tandem run --record`): the same columns,
    /// with the sphere's and the index's left empty. `time` is s since the run began, `tcp`
    /// and `camera` in the world frame `s`.
    pub fn cycle(
        &mut self,
        time: f64,
        tcp: &Vector3<f64>,
        camera: &Isometry3<f64>,
        mode: Mode,
        mapping: Option<&MappingOutput>,
    ) {
        self.row(time, tcp, None, camera, mode, mapping);
    }

    /// One row; `task` is the sphere and the index of a trial's sample.
    fn row(
        &mut self,
        time: f64,
        tcp: &Vector3<f64>,
        task: Option<(&Sphere, &TaskIndex)>,
        camera: &Isometry3<f64>,
        mode: Mode,
        mapping: Option<&MappingOutput>,
    ) {
        if self.error.is_some() {
            return;
        }
        let c = camera.translation.vector;
        let result = writeln!(
            self.out,
            "{},{:.3},{:.5},{:.5},{:.5}{},{:.5},{:.5},{:.5},{:.5}{},{},{}{}",
            self.seed,
            time,
            tcp.x,
            tcp.y,
            tcp.z,
            SphereColumns(task.map(|(sphere, _)| sphere)),
            c.x,
            c.y,
            c.z,
            yaw_of(camera),
            IndexColumns(task.map(|(_, index)| index)),
            mode.as_str(),
            mapping.map_or("", |m| m.mode.as_str()),
            MappingColumns(mapping),
        );
        if let Err(error) = result {
            self.error = Some(error);
        }
    }
}

impl<W: Write> TrialObserver for CsvRecorder<W> {
    fn sample(&mut self, s: &Sample) {
        self.row(
            s.time,
            &s.tcp,
            Some((&s.sphere, &s.index)),
            &s.camera,
            s.mode,
            s.mapping.as_ref(),
        );
    }
}

/// The sphere's columns of a row: empty without a task.
struct SphereColumns<'a>(Option<&'a Sphere>);

impl core::fmt::Display for SphereColumns<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.0 {
            None => f.write_str(",,,,"),
            Some(s) => write!(
                f,
                ",{:.5},{:.5},{:.5},{:.5}",
                s.centre.x, s.centre.y, s.centre.z, s.spot_yaw
            ),
        }
    }
}

/// The index's columns of a row: empty without a task.
struct IndexColumns<'a>(Option<&'a TaskIndex>);

impl core::fmt::Display for IndexColumns<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.0 {
            None => f.write_str(",,,"),
            Some(i) => write!(f, ",{:.5},{:.5},{:.5}", i.alpha, i.distance, i.value),
        }
    }
}

/// The mapping's columns of a row: empty while disengaged.
struct MappingColumns<'a>(Option<&'a MappingOutput>);

impl core::fmt::Display for MappingColumns<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.0 {
            None => f.write_str(",,,,,,,,"),
            Some(m) => {
                let t = m.target.translation.vector;
                let so = m.so.translation.vector;
                write!(
                    f,
                    ",{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5}",
                    t.x,
                    t.y,
                    t.z,
                    so.x,
                    so.y,
                    yaw_of(&m.so),
                    m.radial_distance,
                    m.stylus_yaw
                )
            }
        }
    }
}
