//! The simulated haptic device: its tip follows a script (a function of time, or a CSV
//! recording) and it records the forces the controller renders.

use std::path::Path;
use std::sync::Arc;

use nalgebra::{UnitQuaternion, Vector3};
use parking_lot::Mutex;
use serde::Deserialize;
use tandem_hal::{
    Buttons, ErrorType, HapticDevice, HapticInfo, HapticSample, Isometry3, MonoTime, Translation3,
    haptic::check_force,
};

use crate::config::{InvalidConfig, in_range};
use crate::error::SimError;
use crate::world::{Model, SimLink, SimWorld, seconds_between};

const DEVICE: &str = "sim haptic";

/// Where the operator's hand puts the stylus at one instant, in `mo`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HapticInput {
    /// Tip position in `mo`, m.
    pub position: Vector3<f64>,
    /// Tip orientation `R_mi^mo`.
    pub orientation: UnitQuaternion<f64>,
    /// Buttons.
    pub buttons: Buttons,
}

impl HapticInput {
    /// The tip at the workspace origin, level, no button.
    pub const fn rest() -> Self {
        HapticInput {
            position: Vector3::new(0.0, 0.0, 0.0),
            orientation: UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(
                1.0, 0.0, 0.0, 0.0,
            )),
            buttons: Buttons::NONE,
        }
    }
}

/// A source of operator input for [`SimHaptic`].
///
/// `time` is the world time in seconds; `force` is the force the controller last asked the
/// device to render, N in `mo`, so an operator model can react to it. Closures
/// `FnMut(f64, &Vector3<f64>) -> HapticInput` are sources.
pub trait HapticSource: Send {
    /// The input at world time `time` (s).
    fn input_at(&mut self, time: f64, force: &Vector3<f64>) -> HapticInput;
}

impl<F: FnMut(f64, &Vector3<f64>) -> HapticInput + Send> HapticSource for F {
    fn input_at(&mut self, time: f64, force: &Vector3<f64>) -> HapticInput {
        self(time, force)
    }
}

/// The tip held still at one input.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Still(pub HapticInput);

impl HapticSource for Still {
    fn input_at(&mut self, _time: f64, _force: &Vector3<f64>) -> HapticInput {
        self.0
    }
}

/// Why a haptic recording cannot be read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordingError {
    /// The file could not be read.
    #[error("cannot read haptic recording {path}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The header is missing a required column or names an unknown one.
    #[error("line 1: {reason}")]
    Header {
        /// What is wrong.
        reason: String,
    },
    /// A row is malformed.
    #[error("line {line}, column `{column}`: {reason}")]
    Row {
        /// 1-based line number.
        line: usize,
        /// The column's name.
        column: String,
        /// What is wrong.
        reason: String,
    },
    /// No data rows.
    #[error("the recording has no samples")]
    Empty,
}

/// A recorded stylus trajectory, replayed with linear interpolation of position, spherical
/// interpolation of orientation and the buttons of the sample at or before the time.
///
/// # CSV format
/// A header row naming the columns, in any order; `#` starts a comment line.
/// - `t` (s, strictly increasing), `x`, `y`, `z` (m, in `mo`): required;
/// - `roll`, `pitch`, `yaw` (rad, ZYX Euler angles of `R_mi^mo`): optional, default 0;
/// - `primary`, `secondary`, `docked` (0/1 or true/false): optional, default 0.
///
/// Times are relative: the recording starts when the device is added to the world. Before the
/// first sample the first is held; after the last, the last (or, if looped, it starts over).
#[derive(Clone, Debug, PartialEq)]
pub struct HapticRecording {
    times: Vec<f64>,
    inputs: Vec<HapticInput>,
    looped: bool,
    start: Option<f64>,
}

const COLUMNS: [&str; 10] = [
    "t",
    "x",
    "y",
    "z",
    "roll",
    "pitch",
    "yaw",
    "primary",
    "secondary",
    "docked",
];

fn parse_flag(text: &str) -> Option<bool> {
    match text {
        "1" | "true" | "TRUE" | "True" => Some(true),
        "0" | "false" | "FALSE" | "False" | "" => Some(false),
        _ => None,
    }
}

impl HapticRecording {
    /// Parses a recording from CSV text.
    ///
    /// # Errors
    /// [`RecordingError`] naming the line and column at fault.
    pub fn parse(text: &str) -> Result<Self, RecordingError> {
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim()))
            .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
        let (_, header) = lines.next().ok_or(RecordingError::Empty)?;
        let mut index = [None::<usize>; COLUMNS.len()];
        for (position, name) in header.split(',').map(str::trim).enumerate() {
            let Some(k) = COLUMNS.iter().position(|c| *c == name) else {
                return Err(RecordingError::Header {
                    reason: format!("unknown column `{name}`; known: {}", COLUMNS.join(", ")),
                });
            };
            if let Some(slot) = index.get_mut(k) {
                if slot.is_some() {
                    return Err(RecordingError::Header {
                        reason: format!("column `{name}` appears twice"),
                    });
                }
                *slot = Some(position);
            }
        }
        for required in ["t", "x", "y", "z"] {
            let k = COLUMNS.iter().position(|c| *c == required).unwrap_or(0);
            if index.get(k).copied().flatten().is_none() {
                return Err(RecordingError::Header {
                    reason: format!("missing required column `{required}`"),
                });
            }
        }
        let mut recording = HapticRecording {
            times: Vec::new(),
            inputs: Vec::new(),
            looped: false,
            start: None,
        };
        for (line, row) in lines {
            let cells: Vec<&str> = row.split(',').map(str::trim).collect();
            let cell = |k: usize| -> Option<&str> {
                index
                    .get(k)
                    .copied()
                    .flatten()
                    .map(|p| cells.get(p).copied().unwrap_or(""))
            };
            let mut numbers = [0.0; 7];
            for (k, value) in numbers.iter_mut().enumerate() {
                if let Some(text) = cell(k) {
                    let column = COLUMNS.get(k).copied().unwrap_or("?");
                    *value = text
                        .parse::<f64>()
                        .ok()
                        .filter(|v| v.is_finite())
                        .ok_or_else(|| RecordingError::Row {
                            line,
                            column: column.to_string(),
                            reason: format!("`{text}` is not a finite number"),
                        })?;
                }
            }
            let mut flags = [false; 3];
            for (j, flag) in flags.iter_mut().enumerate() {
                if let Some(text) = cell(7 + j) {
                    *flag = parse_flag(text).ok_or_else(|| RecordingError::Row {
                        line,
                        column: COLUMNS.get(7 + j).copied().unwrap_or("?").to_string(),
                        reason: format!("`{text}` is not 0, 1, true or false"),
                    })?;
                }
            }
            let [t, x, y, z, roll, pitch, yaw] = numbers;
            if let Some(&previous) = recording.times.last()
                && t <= previous
            {
                return Err(RecordingError::Row {
                    line,
                    column: "t".into(),
                    reason: format!("time {t} s does not increase (previous {previous} s)"),
                });
            }
            recording.times.push(t);
            recording.inputs.push(HapticInput {
                position: Vector3::new(x, y, z),
                orientation: UnitQuaternion::from_euler_angles(roll, pitch, yaw),
                buttons: Buttons {
                    primary: flags[0],
                    secondary: flags[1],
                    docked: flags[2],
                },
            });
        }
        if recording.times.is_empty() {
            return Err(RecordingError::Empty);
        }
        Ok(recording)
    }

    /// Reads and parses a recording file.
    ///
    /// # Errors
    /// [`RecordingError::Io`], or a parse error.
    pub fn from_file(path: &Path) -> Result<Self, RecordingError> {
        let text = std::fs::read_to_string(path).map_err(|source| RecordingError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text)
    }

    /// Starts over after the last sample instead of holding it.
    #[must_use]
    pub fn looped(mut self, looped: bool) -> Self {
        self.looped = looped;
        self
    }

    /// The recording's duration, s (from its first to its last sample).
    pub fn duration(&self) -> f64 {
        match (self.times.first(), self.times.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }

    /// The input `elapsed` seconds after the first sample.
    pub fn input_after(&self, elapsed: f64) -> HapticInput {
        let first = self.times.first().copied().unwrap_or(0.0);
        let duration = self.duration();
        let mut t = first + elapsed.max(0.0);
        if self.looped && duration > 0.0 {
            t = first + elapsed.max(0.0) % duration;
        }
        // The first sample later than t.
        let next = self.times.partition_point(|&s| s <= t);
        let (Some(a), Some(b)) = (
            next.checked_sub(1)
                .and_then(|i| self.inputs.get(i).zip(self.times.get(i))),
            self.inputs.get(next).zip(self.times.get(next)),
        ) else {
            let held = if next == 0 {
                self.inputs.first()
            } else {
                self.inputs.last()
            };
            return held.copied().unwrap_or(HapticInput::rest());
        };
        let ((ia, ta), (ib, tb)) = (a, b);
        let s = ((t - ta) / (tb - ta)).clamp(0.0, 1.0);
        HapticInput {
            position: ia.position.lerp(&ib.position, s),
            orientation: ia.orientation.slerp(&ib.orientation, s),
            buttons: ia.buttons,
        }
    }
}

impl HapticSource for HapticRecording {
    fn input_at(&mut self, time: f64, _force: &Vector3<f64>) -> HapticInput {
        let start = *self.start.get_or_insert(time);
        self.input_after(time - start)
    }
}

/// Configuration of [`SimHaptic`] (TOML section `[haptic.sim]`). Defaults model a Phantom
/// Omni (`docs/protocols/haptics.md` §3).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct SimHapticConfig {
    /// Half extents of the reachable box around the `mo` origin, m (default 0.08, 0.08, 0.06:
    /// the Omni's usable reach; the bubble radius `R_V` = 0.05 m leaves a rate zone inside it).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub workspace_half_extents: [f64; 3],
    /// Largest renderable force, N (default 3.3, the Omni's nominal maximum).
    pub max_force: f64,
    /// Servo rate reported by `info()`, Hz (default 1000).
    pub rate_hz: f64,
    /// Position quantisation, m (default 0: none; the Omni resolves about 0.055 mm).
    pub position_resolution: f64,
    /// Where the stylus input comes from when the device is built from configuration.
    pub input: HapticInputConfig,
    /// The longest a force is rendered without a new `set_force`, s (default 0.05); after it
    /// the device renders zero until the next force, as a device whose host went away does.
    pub command_timeout: f64,
}

/// Which [`HapticSource`] a configured simulated haptic device replays.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum InputSource {
    /// The tip held at the workspace origin, no button pressed.
    #[default]
    Still,
    /// A [`HapticRecording`] CSV file.
    Recording,
}

/// The input section of [`SimHapticConfig`] (TOML `[haptic.sim.input]`).
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct HapticInputConfig {
    /// The kind of source (default `still`).
    pub source: InputSource,
    /// The recording file, for `source = "recording"` (a relative path is resolved against
    /// the configuration file's folder by the loader).
    pub recording: Option<std::path::PathBuf>,
    /// Whether the recording starts over at its end (default false: it holds its last sample).
    pub looped: bool,
}

impl HapticInputConfig {
    /// Checks the section.
    ///
    /// # Errors
    /// [`InvalidConfig`] at `recording` when a recording is asked for without a file.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        if self.source == InputSource::Recording && self.recording.is_none() {
            return Err(InvalidConfig::new(
                "recording",
                "`source = \"recording\"` needs the path of a CSV recording",
            ));
        }
        Ok(())
    }

    /// Builds the source: for a recording, reads and parses the file.
    ///
    /// # Errors
    /// [`InvalidConfig`] at `recording` naming the file and what is wrong with it.
    pub fn build(&self) -> Result<Box<dyn HapticSource>, InvalidConfig> {
        self.validate()?;
        match (self.source, &self.recording) {
            (InputSource::Recording, Some(path)) => {
                let recording = HapticRecording::from_file(path).map_err(|e| {
                    InvalidConfig::new("recording", format!("{}: {e}", path.display()))
                })?;
                Ok(Box::new(recording.looped(self.looped)))
            }
            _ => Ok(Box::new(Still(HapticInput::rest()))),
        }
    }
}

impl Default for SimHapticConfig {
    fn default() -> Self {
        SimHapticConfig {
            workspace_half_extents: [0.08, 0.08, 0.06],
            max_force: 3.3,
            rate_hz: 1000.0,
            position_resolution: 0.0,
            input: HapticInputConfig::default(),
            command_timeout: 0.05,
        }
    }
}

impl SimHapticConfig {
    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        use tandem_hal::config::{bounds as b, non_negative_at_most, positive_at_most};
        const DEVICE: &str = "a haptic device";
        for (axis, h) in ["x", "y", "z"].iter().zip(self.workspace_half_extents) {
            positive_at_most(
                "workspace_half_extents",
                h,
                b::HAPTIC_WORKSPACE,
                "m",
                DEVICE,
            )
            .map_err(|e| InvalidConfig::new(e.key, format!("{axis}: {}", e.reason)))?;
        }
        positive_at_most("max_force", self.max_force, b::HAPTIC_FORCE, "N", DEVICE)?;
        positive_at_most("rate_hz", self.rate_hz, b::RATE_HZ, "Hz", DEVICE)?;
        non_negative_at_most(
            "position_resolution",
            self.position_resolution,
            b::HAPTIC_WORKSPACE,
            "m",
            DEVICE,
        )?;
        self.input.validate().map_err(|e| e.within("input"))?;
        in_range("command_timeout", self.command_timeout, 1e-3, 60.0)
    }

    /// The info the simulated device reports.
    pub fn info(&self) -> HapticInfo {
        HapticInfo {
            model: "simulated haptic device",
            workspace_half_extents: Vector3::from(self.workspace_half_extents),
            max_force: self.max_force,
            renders_torque: false,
            rate_hz: self.rate_hz,
        }
    }
}

struct HapticModel {
    info: HapticInfo,
    half_extents: Vector3<f64>,
    resolution: f64,
    source: Box<dyn HapticSource>,
    link: SimLink,
    last: MonoTime,
    command_timeout: f64,
    /// The force last accepted, N in `mo`, and when.
    commanded: Vector3<f64>,
    commanded_at: MonoTime,
    /// The force rendered now, N in `mo`.
    force: Vector3<f64>,
    published: HapticSample,
}

impl HapticModel {
    fn read_input(&mut self, now: MonoTime) -> (Vector3<f64>, UnitQuaternion<f64>, Buttons) {
        let input = self.source.input_at(now.as_secs_f64(), &self.force);
        // The mechanism stops the tip at the workspace's edge.
        let mut p = input.position.zip_map(&self.half_extents, |v, h| {
            if v.is_finite() { v.clamp(-h, h) } else { 0.0 }
        });
        if self.resolution > 0.0 {
            p = p.map(|v| (v / self.resolution).round() * self.resolution);
        }
        let orientation = if input.orientation.coords.iter().all(|c| c.is_finite()) {
            input.orientation
        } else {
            UnitQuaternion::identity()
        };
        (p, orientation, input.buttons)
    }
}

impl Model for HapticModel {
    fn step_to(&mut self, now: MonoTime) {
        let dt = seconds_between(self.last, now);
        self.last = now;
        self.force = if seconds_between(self.commanded_at, now) <= self.command_timeout {
            self.commanded
        } else {
            Vector3::zeros()
        };
        let (p, r, buttons) = self.read_input(now);
        if self.link.frozen {
            return;
        }
        let before = self.published.pose;
        let (velocity, angular_velocity) = if dt > 0.0 {
            let v = (p - before.translation.vector) / dt;
            // R_now = dR R_before, with dR = exp([w dt]) in `mo`.
            let w = (r * before.rotation.inverse()).scaled_axis() / dt;
            (v, w)
        } else {
            (self.published.velocity, self.published.angular_velocity)
        };
        self.published = HapticSample {
            stamp: now,
            pose: Isometry3::from_parts(Translation3::from(p), r),
            velocity,
            angular_velocity,
            buttons,
        };
    }
}

/// A simulated haptic device: the tip pose comes from a [`HapticSource`] (a scripted function
/// of time, a [`HapticRecording`], or an operator model), clamped to the workspace and
/// optionally quantised; velocities are finite differences between world steps; forces are
/// checked against the maximum and recorded (the hand is position-driven, so forces do not
/// move the tip unless the source reacts to them).
#[derive(Clone)]
pub struct SimHaptic {
    model: Arc<Mutex<HapticModel>>,
}

impl core::fmt::Debug for SimHaptic {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SimHaptic")
            .field("force", &self.force())
            .finish()
    }
}

impl SimWorld {
    /// Adds a simulated haptic device driven by the source its configuration names
    /// (`input`): held still, or a recording read from its file.
    ///
    /// # Errors
    /// [`InvalidConfig`] naming the first bad key, `input.recording` for an unreadable file.
    pub fn add_configured_haptic(
        &mut self,
        config: &SimHapticConfig,
    ) -> Result<SimHaptic, InvalidConfig> {
        config.validate()?;
        let source = config.input.build().map_err(|e| e.within("input"))?;
        self.add_haptic(config, source)
    }

    /// Adds a simulated haptic device driven by `source`.
    ///
    /// # Errors
    /// [`InvalidConfig`] naming the first bad key of `config`.
    pub fn add_haptic(
        &mut self,
        config: &SimHapticConfig,
        source: impl HapticSource + 'static,
    ) -> Result<SimHaptic, InvalidConfig> {
        config.validate()?;
        let now = self.now();
        let mut model = HapticModel {
            info: config.info(),
            half_extents: Vector3::from(config.workspace_half_extents),
            resolution: config.position_resolution,
            source: Box::new(source),
            link: SimLink::default(),
            last: now,
            command_timeout: config.command_timeout,
            commanded: Vector3::zeros(),
            commanded_at: now,
            force: Vector3::zeros(),
            published: HapticSample {
                stamp: now,
                pose: Isometry3::identity(),
                velocity: Vector3::zeros(),
                angular_velocity: Vector3::zeros(),
                buttons: Buttons::NONE,
            },
        };
        let (p, r, buttons) = model.read_input(now);
        model.published.pose = Isometry3::from_parts(Translation3::from(p), r);
        model.published.buttons = buttons;
        let model = Arc::new(Mutex::new(model));
        self.register(&model);
        Ok(SimHaptic { model })
    }
}

impl HapticSource for Box<dyn HapticSource> {
    fn input_at(&mut self, time: f64, force: &Vector3<f64>) -> HapticInput {
        (**self).input_at(time, force)
    }
}

impl SimHaptic {
    /// The force the device renders now, N in `mo`: the last accepted by `set_force`, or zero
    /// once none has come for `command_timeout`.
    pub fn force(&self) -> Vector3<f64> {
        self.model.lock().force
    }

    /// The force last accepted by `set_force`, N in `mo`, whether or not it is still rendered.
    pub fn commanded_force(&self) -> Vector3<f64> {
        self.model.lock().commanded
    }

    /// Replaces the input source.
    pub fn set_source(&self, source: impl HapticSource + 'static) {
        self.model.lock().source = Box::new(source);
    }

    /// Sets the fault-injection state of the link.
    pub fn set_link(&self, link: SimLink) {
        self.model.lock().link = link;
    }
}

impl ErrorType for SimHaptic {
    type Error = SimError;
}

impl HapticDevice for SimHaptic {
    fn sample(&mut self) -> Result<HapticSample, SimError> {
        let m = self.model.lock();
        m.link.check(DEVICE)?;
        Ok(m.published)
    }

    fn set_force(&mut self, force: Vector3<f64>) -> Result<(), SimError> {
        let mut m = self.model.lock();
        m.link.check(DEVICE)?;
        check_force(&force, m.info.max_force).map_err(SimError::command(DEVICE))?;
        m.commanded = force;
        m.commanded_at = m.last;
        m.force = force;
        Ok(())
    }

    fn info(&self) -> HapticInfo {
        self.model.lock().info
    }
}
