//! The option tags of `navdata_keys.h` (`docs/protocols/ardrone.md` §3.4). Those without a
//! decoder are skipped by [`decode`](super::decode) and counted in
//! [`Navdata::skipped_options`](super::Navdata::skipped_options).

/// `navdata_demo_t`, 148 bytes: [`super::Demo`].
pub const DEMO: u16 = 0;
/// Drone time, 8 bytes: [`super::DroneTime`].
pub const TIME: u16 = 1;
/// Raw sensor words, 52 bytes: [`super::RawMeasures`].
pub const RAW_MEASURES: u16 = 2;
/// Calibrated sensors, 46 bytes: [`super::PhysMeasures`].
pub const PHYS_MEASURES: u16 = 3;
/// Gyro offsets, 16 bytes: [`super::GyrosOffsets`].
pub const GYROS_OFFSETS: u16 = 4;
/// Accelerometer euler angles, 12 bytes: [`super::EulerAngles`].
pub const EULER_ANGLES: u16 = 5;
/// Control references, 88 bytes (not decoded).
pub const REFERENCES: u16 = 6;
/// Trims, 16 bytes (not decoded).
pub const TRIMS: u16 = 7;
/// Radio-control references, 24 bytes (not decoded).
pub const RC_REFERENCES: u16 = 8;
/// Motor commands, 76 bytes: [`super::Pwm`].
pub const PWM: u16 = 9;
/// Altitude estimator, 56 bytes: [`super::Altitude`].
pub const ALTITUDE: u16 = 10;
/// Vision raw, 16 bytes (not decoded).
pub const VISION_RAW: u16 = 11;
/// Optical flow, 44 bytes (not decoded).
pub const VISION_OF: u16 = 12;
/// Vision state, 92 bytes (not decoded).
pub const VISION: u16 = 13;
/// Vision timings, 108 bytes (not decoded).
pub const VISION_PERF: u16 = 14;
/// Trackers, 364 bytes (not decoded).
pub const TRACKERS_SEND: u16 = 15;
/// Tag detection, 328 bytes (not decoded).
pub const VISION_DETECT: u16 = 16;
/// Watchdog, 8 bytes: [`super::Watchdog`].
pub const WATCHDOG: u16 = 17;
/// ADC data frame, 40 bytes (not decoded).
pub const ADC_DATA_FRAME: u16 = 18;
/// Video stream statistics, 65 bytes (not decoded).
pub const VIDEO_STREAM: u16 = 19;
/// Games counters, 12 bytes (not decoded).
pub const GAMES: u16 = 20;
/// Barometer words, 18 bytes: [`super::PressureRaw`].
pub const PRESSURE_RAW: u16 = 21;
/// Magnetometer, 75 bytes: [`super::Magneto`].
pub const MAGNETO: u16 = 22;
/// Wind estimator, 56 bytes: [`super::WindSpeed`].
pub const WIND_SPEED: u16 = 23;
/// Barometric Kalman filter, 72 bytes: [`super::KalmanPressure`].
pub const KALMAN_PRESSURE: u16 = 24;
/// HD video stream state, 32 bytes (not decoded).
pub const HDVIDEO_STREAM: u16 = 25;
/// Wi-Fi link, 8 bytes: [`super::Wifi`].
pub const WIFI: u16 = 26;
/// GPS (zimmu_3000 on old firmware), 216 or 480 bytes: [`super::Gps`].
pub const GPS: u16 = 27;
/// The checksum option ([`super::CHECKSUM_TAG`]).
pub const CHECKSUM: u16 = super::CHECKSUM_TAG;
