//! The decoded option values and [`Navdata`], the packet they make up.

use serde::Serialize;

use super::{CHECKSUM_LEN, ControlState, DroneStateFlags, NAVDATA_MAX_SIZE, checksum, encode};

/// Tag 0, 148 bytes: `navdata_demo_t` (`docs/protocols/ardrone.md` §3.5), the option of demo mode. Units as on the
/// wire, named in the field. Angles are the drone's attitude estimate; velocities are the
/// estimate in the drone's body axes (`docs/protocols/ardrone.md` §3.5 "body frame estimate").
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Demo {
    /// Major state: `ctrl_state >> 16`.
    pub control_state: ControlState,
    /// Minor state: `ctrl_state & 0xFFFF` (FLYING_OK, HOVERING_YAW ... by major state; each
    /// enum starts at 0, `docs/protocols/ardrone.md` §3.5).
    pub minor_state: u16,
    /// Battery charge, percent (`vbat_flying_percentage`; the SDK comment's "mV" is wrong).
    pub battery_percent: u32,
    /// Pitch, millidegrees (`theta`).
    pub theta_mdeg: f32,
    /// Roll, millidegrees (`phi`).
    pub phi_mdeg: f32,
    /// Yaw, millidegrees, about ±180000 (`psi`).
    pub psi_mdeg: f32,
    /// Altitude above ground, millimetres (the SDK comment's "cm" is wrong).
    pub altitude_mm: i32,
    /// Velocity along the body x axis, mm/s.
    pub vx_mm_s: f32,
    /// Velocity along the body y axis, mm/s.
    pub vy_mm_s: f32,
    /// Velocity along the body z axis, mm/s.
    pub vz_mm_s: f32,
    /// Frame counter (unused by the firmware).
    pub num_frames: u32,
    /// Deprecated: detection camera rotation, row-major 3x3.
    pub detection_camera_rot: [f32; 9],
    /// Deprecated: detection camera translation.
    pub detection_camera_trans: [f32; 3],
    /// Deprecated: detection tag index.
    pub detection_tag_index: u32,
    /// Type of tag searched in detection.
    pub detection_camera_type: u32,
    /// Deprecated: drone camera rotation, row-major 3x3.
    pub drone_camera_rot: [f32; 9],
    /// Deprecated: drone camera translation.
    pub drone_camera_trans: [f32; 3],
}

/// Tag 1, 8 bytes: the drone's clock word (`docs/protocols/ardrone.md` §3.6): top 11 bits seconds, low 21 bits
/// microseconds, counted from the drone's boot.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
pub struct DroneTime(pub u32);

impl DroneTime {
    /// Whole seconds: the top 11 bits.
    pub const fn seconds(self) -> u32 {
        self.0 >> 21
    }

    /// Microseconds: the low 21 bits. They may exceed 10^6 (the fw 2.4.8 GPS capture holds
    /// 1 s + 1409591 µs, which node-ar-drone and clj-drone both read as 2.409591 s).
    pub const fn microseconds(self) -> u32 {
        self.0 & 0x1F_FFFF
    }

    /// The time in seconds since the drone's boot.
    pub fn as_secs_f64(self) -> f64 {
        f64::from(self.seconds()) + f64::from(self.microseconds()) * 1e-6
    }

    /// The clock word of `seconds` (modulo 2048) and `microseconds` (modulo 2^21).
    pub const fn from_parts(seconds: u32, microseconds: u32) -> Self {
        Self(((seconds & 0x7FF) << 21) | (microseconds & 0x1F_FFFF))
    }
}

/// Tag 2, 52 bytes: raw sensor words, `navdata_raw_measures_t` (`docs/protocols/ardrone.md` §3.6). ADC counts
/// unless stated.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RawMeasures {
    /// Accelerometers x, y, z, raw ADC counts (sensor axes).
    pub raw_accs: [u16; 3],
    /// Gyrometers x, y, z, raw ADC counts (sensor axes).
    pub raw_gyros: [i16; 3],
    /// Gyrometers x, y at 110 deg/s range, raw counts.
    pub raw_gyros_110: [i16; 2],
    /// Battery voltage, millivolts.
    pub vbat_raw_mv: u32,
    /// Ultrasound echo start, raw.
    pub us_debut_echo: u16,
    /// Ultrasound echo end, raw.
    pub us_fin_echo: u16,
    /// Ultrasound echo association, raw.
    pub us_association_echo: u16,
    /// Ultrasound echo distance, raw.
    pub us_distance_echo: u16,
    /// Ultrasound curve time, raw.
    pub us_courbe_temps: u16,
    /// Ultrasound curve value, raw.
    pub us_courbe_valeur: u16,
    /// Ultrasound curve reference, raw.
    pub us_courbe_ref: u16,
    /// Ultrasound echo-init flag.
    pub flag_echo_ini: u16,
    /// Number of ultrasound echoes.
    pub nb_echo: u16,
    /// Sum of ultrasound echoes, raw.
    pub sum_echo: u32,
    /// Ultrasound altitude, millimetres (`alt_temp_raw`).
    pub alt_temp_raw_mm: i32,
    /// Ultrasound gradient, raw.
    pub gradient: i16,
}

/// Tag 3, 46 bytes: calibrated sensors, `navdata_phys_measures_t` (`docs/protocols/ardrone.md` §3.4,
/// `navdata_common.h`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PhysMeasures {
    /// Accelerometer temperature, °C as reported.
    pub accs_temp: f32,
    /// Gyrometer temperature, raw.
    pub gyro_temp: u16,
    /// Accelerations x, y, z, milli-g (sensor axes).
    pub phys_accs_mg: [f32; 3],
    /// Angular rates x, y, z, deg/s (sensor axes).
    pub phys_gyros_deg_s: [f32; 3],
    /// 3.3 V rail, raw ADC (`alim3V3`).
    pub alim_3v3: u32,
    /// Epson gyro reference, raw ADC.
    pub vref_epson: u32,
    /// IDG gyro reference, raw ADC.
    pub vref_idg: u32,
}

/// Tag 4, 16 bytes: gyro offsets x, y, z, deg/s (sensor axes; `navdata_gyros_offsets_t`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct GyrosOffsets {
    /// Offsets x, y, z, deg/s.
    pub offset_g: [f32; 3],
}

/// Tag 5, 12 bytes: attitude from the accelerometers alone (`navdata_euler_angles_t`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct EulerAngles {
    /// Pitch, millidegrees (`theta_a`).
    pub theta_a_mdeg: f32,
    /// Roll, millidegrees (`phi_a`).
    pub phi_a_mdeg: f32,
}

/// Tag 9, 76 bytes: motor commands and the altitude loop, `navdata_pwm_t` (`docs/protocols/ardrone.md` §3.6).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Pwm {
    /// Motor PWM commands 1-4, 0-255.
    pub motor: [u8; 4],
    /// Saturated motor PWM commands 1-4, 0-255.
    pub sat_motor: [u8; 4],
    /// Gaz feed-forward, PWM units.
    pub gaz_feed_forward: f32,
    /// Gaz of the altitude loop, PWM units.
    pub gaz_altitude: f32,
    /// Altitude integral term.
    pub altitude_integral: f32,
    /// Vertical speed reference, mm/s.
    pub vz_ref_mm_s: f32,
    /// Pitch command, PWM units.
    pub u_pitch: i32,
    /// Roll command, PWM units.
    pub u_roll: i32,
    /// Yaw command, PWM units.
    pub u_yaw: i32,
    /// Yaw integral term.
    pub yaw_u_i: f32,
    /// Planned pitch command, PWM units.
    pub u_pitch_planif: i32,
    /// Planned roll command, PWM units.
    pub u_roll_planif: i32,
    /// Planned yaw command, PWM units.
    pub u_yaw_planif: i32,
    /// Planned gaz command, PWM units.
    pub u_gaz_planif: f32,
    /// Motor currents 1-4, raw ADC.
    pub current_motor: [u16; 4],
    /// Altitude proportional term.
    pub altitude_prop: f32,
    /// Altitude derivative term.
    pub altitude_der: f32,
}

/// Tag 10, 56 bytes: the altitude estimator, `navdata_altitude_t` (`docs/protocols/ardrone.md` §3.6).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Altitude {
    /// Altitude from the vision/ultrasound fusion, millimetres.
    pub altitude_vision_mm: i32,
    /// Vertical speed, mm/s (up positive).
    pub altitude_vz_mm_s: f32,
    /// Altitude reference, millimetres.
    pub altitude_ref_mm: i32,
    /// Raw ultrasound altitude, millimetres.
    pub altitude_raw_mm: i32,
    /// Observer: vertical acceleration (`obs_accZ`), as sent.
    pub obs_acc_z: f32,
    /// Observer: altitude, as sent.
    pub obs_alt: f32,
    /// Observer state vector, as sent.
    pub obs_x: [f32; 3],
    /// Observer state word.
    pub obs_state: u32,
    /// Estimator bias vector (`est_vb`), as sent.
    pub est_vb: [f32; 2],
    /// Estimator state word.
    pub est_state: u32,
}

/// Tag 17, 8 bytes: the watchdog word (`navdata_watchdog_t`), as sent.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
pub struct Watchdog {
    /// The watchdog counter, as sent.
    pub watchdog: u32,
}

/// Tag 21, 18 bytes: barometer words, `navdata_pressure_raw_t` (`docs/protocols/ardrone.md` §3.6).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
pub struct PressureRaw {
    /// Uncompensated pressure, raw (`up`).
    pub up: i32,
    /// Uncompensated temperature, raw (`ut`).
    pub ut: i16,
    /// Temperature, tenths of °C.
    pub temperature_dc: i32,
    /// Pressure, pascals.
    pub pressure_pa: i32,
}

/// Tag 22, 75 bytes: the magnetometer, `navdata_magneto_t` (`docs/protocols/ardrone.md` §3.6). Sensor axes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Magneto {
    /// Field x, raw counts.
    pub mx: i16,
    /// Field y, raw counts.
    pub my: i16,
    /// Field z, raw counts.
    pub mz: i16,
    /// Field x, y, z, milligauss.
    pub magneto_raw_mg: [f32; 3],
    /// Rectified field x, y, z, milligauss.
    pub magneto_rectified_mg: [f32; 3],
    /// Calibration offset x, y, z, milligauss.
    pub magneto_offset_mg: [f32; 3],
    /// Magnetic heading, unwrapped, as sent (degrees per node-ar-drone's fixture).
    pub heading_unwrapped: f32,
    /// Gyro-integrated heading, unwrapped, as sent.
    pub heading_gyro_unwrapped: f32,
    /// Fused heading, unwrapped, as sent.
    pub heading_fusion_unwrapped: f32,
    /// Calibration done (1) or not (0).
    pub calibration_ok: u8,
    /// Magnetometer state word.
    pub state: u32,
    /// Calibration sphere radius, milligauss.
    pub radius_mg: f32,
    /// Mean calibration error, as sent.
    pub error_mean: f32,
    /// Calibration error variance, as sent.
    pub error_var: f32,
}

/// Tag 23, 56 bytes: the wind estimator, `navdata_wind_speed_t` (`docs/protocols/ardrone.md` §3.6).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct WindSpeed {
    /// Wind speed, m/s.
    pub wind_speed_m_s: f32,
    /// Wind direction, as sent (degrees in the firmware's world frame).
    pub wind_angle: f32,
    /// Pitch compensation, as sent.
    pub wind_compensation_theta: f32,
    /// Roll compensation, as sent.
    pub wind_compensation_phi: f32,
    /// Estimator state vector, as sent (the first two follow the body velocity, m/s).
    pub state_x: [f32; 6],
    /// Debug values, as sent.
    pub debug: [f32; 3],
}

/// Tag 24, 72 bytes: the barometric Kalman filter, `navdata_kalman_pressure_t`
/// (`navdata_common.h`; `bool_t` is 4 bytes, `docs/protocols/ardrone.md` §3.2).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct KalmanPressure {
    /// Pressure offset, pascals.
    pub offset_pressure_pa: f32,
    /// Estimated altitude, as sent.
    pub est_z: f32,
    /// Estimated vertical speed, as sent.
    pub est_zdot: f32,
    /// Estimated PWM bias.
    pub est_bias_pwm: f32,
    /// Estimated pressure bias.
    pub est_biais_pression: f32,
    /// Ultrasound offset.
    pub offset_us: f32,
    /// Ultrasound prediction.
    pub prediction_us: f32,
    /// Altitude covariance.
    pub cov_alt: f32,
    /// PWM covariance.
    pub cov_pwm: f32,
    /// Speed covariance.
    pub cov_vitesse: f32,
    /// Ground effect detected.
    pub effet_sol: bool,
    /// Innovation sum.
    pub somme_inno: f32,
    /// Ultrasound rejected.
    pub flag_rejet_us: bool,
    /// Multisine excitation.
    pub u_multisinus: f32,
    /// Gaz of the altitude loop.
    pub gaz_altitude: f32,
    /// Multisine identification on.
    pub flag_multisinus: bool,
    /// Multisine identification starting.
    pub flag_multisinus_debut: bool,
}

/// Tag 26, 8 bytes: the Wi-Fi link word (`docs/protocols/ardrone.md` §3.6).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Wifi {
    /// The word as a float, as sent; node-ar-drone reports the link quality as `1 - raw`
    /// ([`Wifi::link_quality`]).
    pub raw: f32,
}

impl Wifi {
    /// Link quality, 1 = best (node-ar-drone's reading of the word, `docs/protocols/ardrone.md` §3.6).
    pub fn link_quality(self) -> f32 {
        1.0 - self.raw
    }
}

/// One satellite channel of the GPS option: satellite number and carrier-to-noise ratio.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
pub struct GpsChannel {
    /// Satellite (PRN) number.
    pub sat: u8,
    /// Carrier-to-noise density, dB-Hz.
    pub cn0: u8,
}

/// The GPS option common to both firmware layouts: the whole 216-byte option of fw 2.4.8, the
/// first 212 bytes after the option header of the 480-byte option of fw 2.4.7 (`docs/protocols/ardrone.md` §3.6;
/// the 2.4.7 capture holds the same values at the same offsets). Positions are WGS-84.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct GpsFix {
    /// Latitude, degrees (north positive).
    pub latitude_deg: f64,
    /// Longitude, degrees (east positive).
    pub longitude_deg: f64,
    /// Elevation, metres.
    pub elevation_m: f64,
    /// Horizontal dilution of precision.
    pub hdop: f64,
    /// Data-available word (a bit set, as sent).
    pub data_available: i32,
    /// Home (zero) position validated.
    pub zero_validated: i32,
    /// Waypoint validated.
    pub wpt_validated: i32,
    /// Home latitude, degrees.
    pub lat0_deg: f64,
    /// Home longitude, degrees.
    pub lon0_deg: f64,
    /// Fused latitude, degrees.
    pub lat_fuse_deg: f64,
    /// Fused longitude, degrees.
    pub lon_fuse_deg: f64,
    /// GPS state word.
    pub gps_state: u32,
    /// Trajectory x, as sent.
    pub x_traj: f32,
    /// Reference x, as sent.
    pub x_ref: f32,
    /// Trajectory y, as sent.
    pub y_traj: f32,
    /// Reference y, as sent.
    pub y_ref: f32,
    /// Position loop: pitch proportional term.
    pub theta_p: f32,
    /// Position loop: roll proportional term.
    pub phi_p: f32,
    /// Position loop: pitch integral term.
    pub theta_i: f32,
    /// Position loop: roll integral term.
    pub phi_i: f32,
    /// Position loop: pitch derivative term.
    pub theta_d: f32,
    /// Position loop: roll derivative term.
    pub phi_d: f32,
    /// Vertical dilution of precision.
    pub vdop: f64,
    /// Position dilution of precision.
    pub pdop: f64,
    /// Ground speed, m/s.
    pub speed_m_s: f32,
    /// Drone time of the last GPS frame (the [`DroneTime`] word).
    pub last_frame_timestamp: DroneTime,
    /// Course over ground, degrees.
    pub degree: f32,
    /// Magnetic course, degrees.
    pub degree_mag: f32,
    /// Estimated horizontal position error, metres.
    pub ehpe_m: f32,
    /// Estimated vertical position error, metres.
    pub ehve_m: f32,
    /// Mean carrier-to-noise density, dB-Hz.
    pub c_n0: f32,
    /// Satellites used.
    pub nb_satellites: u32,
    /// The 12 receiver channels.
    pub channels: [GpsChannel; 12],
    /// GPS accessory plugged (1) or not (0).
    pub gps_plugged: i32,
    /// Ephemeris status word.
    pub ephemeris_status: u32,
    /// Trajectory speed x, as sent.
    pub vx_traj: f32,
    /// Trajectory speed y, as sent.
    pub vy_traj: f32,
    /// GPS firmware status word.
    pub firmware_status: u32,
}

/// The 480-byte GPS option of fw 2.4.7 (`docs/protocols/ardrone.md` §3.4): [`GpsFix`], then receiver fields at
/// the offsets of paparazzi's `at_com.h`, as clj-drone decodes the node-ar-drone 2cef874
/// capture (`node-ar-drone_navdata_fw247_2cef874.bin`). The bytes between the named fields are
/// not decoded and encode as zeros. Offsets below are from the start of the option's data
/// (after its 4-byte header).
///
/// That capture holds `nn e3 nn e3` words every 16 bytes (data offsets 12 + 16k) over some
/// fields (the high half of `longitude_deg`, `hdop`, `last_frame_timestamp` ...): values there
/// are what the drone sent, not plausible readings.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct GpsFw247 {
    /// Data offsets 0..212: the fields shared with fw 2.4.8.
    pub fix: GpsFix,
    /// Offset 304: receiver time of week, seconds.
    pub gps_time_s: f64,
    /// Offset 312: GPS week number.
    pub week: u16,
    /// Offset 314: fix type, as sent.
    pub gps_fix: u8,
    /// Offset 315: satellites used by the receiver.
    pub num_satellites: u8,
    /// Offset 340: velocity north, east, down, m/s (NED).
    pub ned_velocity_m_s: [f64; 3],
    /// Offset 364: speed accuracy, as sent.
    pub speed_accuracy: f32,
    /// Offset 368: time accuracy, as sent.
    pub time_accuracy: f32,
    /// Offset 444: receiver temperature, as sent.
    pub temperature: f32,
    /// Offset 448: receiver pressure, as sent.
    pub pressure: f32,
}

/// Tag 27, the GPS option (Flight Recorder accessory), in the layout its size tells
/// (`docs/protocols/ardrone.md` §3.4, §3.6). Serializes with a `"layout"` field (`"fw248"`/`"fw247"`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "layout", rename_all = "snake_case")]
pub enum Gps {
    /// 216 bytes, fw 2.4.8.
    Fw248(GpsFix),
    /// 480 bytes, fw 2.4.7.
    Fw247(GpsFw247),
}

impl Gps {
    /// The fields both layouts share.
    pub fn fix(&self) -> &GpsFix {
        match self {
            Gps::Fw248(fix) => fix,
            Gps::Fw247(gps) => &gps.fix,
        }
    }
}

/// One decoded navdata packet (`docs/protocols/ardrone.md` §3.2). Options not present are `None`. Decoding never
/// allocates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Navdata {
    /// The `ardrone_state` bits (`docs/protocols/ardrone.md` §3.3).
    pub state: DroneStateFlags,
    /// Packet sequence number (`docs/protocols/ardrone.md` §3.1: accept only increasing numbers).
    pub sequence: u32,
    /// The vision flag word is not 0.
    pub vision_defined: bool,
    /// Tag 0.
    pub demo: Option<Demo>,
    /// Tag 1.
    pub time: Option<DroneTime>,
    /// Tag 2.
    pub raw_measures: Option<RawMeasures>,
    /// Tag 3.
    pub phys_measures: Option<PhysMeasures>,
    /// Tag 4.
    pub gyros_offsets: Option<GyrosOffsets>,
    /// Tag 5.
    pub euler_angles: Option<EulerAngles>,
    /// Tag 9.
    pub pwm: Option<Pwm>,
    /// Tag 10.
    pub altitude: Option<Altitude>,
    /// Tag 17.
    pub watchdog: Option<Watchdog>,
    /// Tag 21.
    pub pressure_raw: Option<PressureRaw>,
    /// Tag 22.
    pub magneto: Option<Magneto>,
    /// Tag 23.
    pub wind_speed: Option<WindSpeed>,
    /// Tag 24.
    pub kalman_pressure: Option<KalmanPressure>,
    /// Tag 26.
    pub wifi: Option<Wifi>,
    /// Tag 27, both firmware layouts.
    pub gps: Option<Gps>,
    /// Options seen, the checksum excluded. Filled by [`decode`](super::decode), ignored by
    /// [`encode`](super::encode).
    pub option_count: u16,
    /// Options skipped by their size: unknown tag, or tag 27 in an unknown layout. Filled by
    /// [`decode`](super::decode), ignored by [`encode`](super::encode).
    pub skipped_options: u16,
    /// The verified checksum. Filled by [`decode`](super::decode), ignored by
    /// [`encode`](super::encode).
    pub checksum: u32,
}

impl Navdata {
    /// This navdata with `option_count`, `skipped_options` and `checksum` set to what
    /// [`decode`](super::decode) gives for its [`encode`](super::encode)ing, so that
    /// `decode(encoded) == Ok(n.normalised())`.
    #[must_use]
    pub fn normalised(&self) -> Navdata {
        let mut buffer = [0_u8; NAVDATA_MAX_SIZE];
        let mut out = *self;
        out.option_count = self.present_options();
        out.skipped_options = 0;
        out.checksum = match encode(self, &mut buffer) {
            Ok(len) => buffer
                .get(..len.saturating_sub(CHECKSUM_LEN))
                .map_or(0, checksum),
            Err(_) => 0,
        };
        out
    }

    /// How many options [`encode`](super::encode) writes, the checksum excluded.
    pub fn present_options(&self) -> u16 {
        let present = [
            self.demo.is_some(),
            self.time.is_some(),
            self.raw_measures.is_some(),
            self.phys_measures.is_some(),
            self.gyros_offsets.is_some(),
            self.euler_angles.is_some(),
            self.pwm.is_some(),
            self.altitude.is_some(),
            self.watchdog.is_some(),
            self.pressure_raw.is_some(),
            self.magneto.is_some(),
            self.wind_speed.is_some(),
            self.kalman_pressure.is_some(),
            self.wifi.is_some(),
            self.gps.is_some(),
        ];
        present.iter().map(|&p| u16::from(p)).sum()
    }
}
