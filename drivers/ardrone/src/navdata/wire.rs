//! The little-endian wire form of every option layout, shared by decoding and encoding.

use super::{
    Altitude, ControlState, Demo, DroneTime, EulerAngles, GpsChannel, GpsFix, GpsFw247,
    GyrosOffsets, KalmanPressure, Magneto, PhysMeasures, PressureRaw, Pwm, RawMeasures, Watchdog,
    Wifi, WindSpeed, tag,
};

/// Reads fields from the front of an option's data.
pub(super) struct Reader<'a> {
    pub(super) bytes: &'a [u8],
}

impl<'a> Reader<'a> {
    fn array<const N: usize>(&mut self) -> Option<[u8; N]> {
        let (head, rest) = self.bytes.split_first_chunk::<N>()?;
        self.bytes = rest;
        Some(*head)
    }

    fn skip(&mut self, n: usize) -> Option<()> {
        self.bytes = self.bytes.get(n..)?;
        Some(())
    }
}

/// Writes fields to the front of a buffer.
pub(super) struct Writer<'a> {
    pub(super) out: &'a mut [u8],
}

impl Writer<'_> {
    fn array<const N: usize>(&mut self, bytes: [u8; N]) -> Option<()> {
        let out = core::mem::take(&mut self.out);
        let (head, rest) = out.split_first_chunk_mut::<N>()?;
        *head = bytes;
        self.out = rest;
        Some(())
    }

    fn zeros(&mut self, n: usize) -> Option<()> {
        let out = core::mem::take(&mut self.out);
        let (head, rest) = out.split_at_mut_checked(n)?;
        head.fill(0);
        self.out = rest;
        Some(())
    }
}

/// A value with a fixed little-endian wire form.
pub(super) trait Wire: Sized {
    fn read(r: &mut Reader<'_>) -> Option<Self>;
    fn write(&self, w: &mut Writer<'_>) -> Option<()>;
}

macro_rules! wire_number {
    ($($t:ty),*) => {$(
        impl Wire for $t {
            fn read(r: &mut Reader<'_>) -> Option<Self> {
                r.array().map(<$t>::from_le_bytes)
            }
            fn write(&self, w: &mut Writer<'_>) -> Option<()> {
                w.array(self.to_le_bytes())
            }
        }
    )*};
}
wire_number!(u8, u16, i16, u32, i32, f32, f64);

/// `bool_t` is a 4-byte word (`docs/protocols/ardrone.md` §3.2); any non-zero word reads as true.
impl Wire for bool {
    fn read(r: &mut Reader<'_>) -> Option<Self> {
        u32::read(r).map(|v| v != 0)
    }
    fn write(&self, w: &mut Writer<'_>) -> Option<()> {
        u32::from(*self).write(w)
    }
}

impl<T: Wire + Copy + Default, const N: usize> Wire for [T; N] {
    fn read(r: &mut Reader<'_>) -> Option<Self> {
        let mut out = [T::default(); N];
        for slot in &mut out {
            *slot = T::read(r)?;
        }
        Some(out)
    }
    fn write(&self, w: &mut Writer<'_>) -> Option<()> {
        self.iter().try_for_each(|v| v.write(w))
    }
}

impl Wire for ControlState {
    fn read(r: &mut Reader<'_>) -> Option<Self> {
        u16::read(r).map(ControlState::from_raw)
    }
    fn write(&self, w: &mut Writer<'_>) -> Option<()> {
        self.raw().write(w)
    }
}

impl Wire for DroneTime {
    fn read(r: &mut Reader<'_>) -> Option<Self> {
        u32::read(r).map(DroneTime)
    }
    fn write(&self, w: &mut Writer<'_>) -> Option<()> {
        self.0.write(w)
    }
}

/// Implements [`Wire`] for a struct whose fields follow each other on the wire in the order
/// listed (struct expressions evaluate their fields in source order). `skip N` stands for N
/// bytes not decoded (written as zeros).
macro_rules! wire_struct {
    ($name:ident { $($item:tt)* }) => {
        impl Wire for $name {
            fn read(r: &mut Reader<'_>) -> Option<Self> {
                wire_struct!(@read r, $name, [] $($item)*)
            }
            fn write(&self, w: &mut Writer<'_>) -> Option<()> {
                wire_struct!(@write self, w, $($item)*);
                Some(())
            }
        }
    };
    (@read $r:ident, $name:ident, [$($done:tt)*]) => {
        Some($name { $($done)* })
    };
    (@read $r:ident, $name:ident, [$($done:tt)*] skip $n:literal) => {
        wire_struct!(@read $r, $name, [$($done)*] skip $n,)
    };
    (@read $r:ident, $name:ident, [$($done:tt)*] $field:ident) => {
        wire_struct!(@read $r, $name, [$($done)*] $field,)
    };
    (@read $r:ident, $name:ident, [$($done:tt)*] skip $n:literal, $($rest:tt)*) => {{
        $r.skip($n)?;
        wire_struct!(@read $r, $name, [$($done)*] $($rest)*)
    }};
    (@read $r:ident, $name:ident, [$($done:tt)*] $field:ident, $($rest:tt)*) => {{
        let $field = Wire::read($r)?;
        wire_struct!(@read $r, $name, [$($done)* $field,] $($rest)*)
    }};
    (@write $s:ident, $w:ident, ) => {};
    (@write $s:ident, $w:ident, skip $n:literal) => {
        wire_struct!(@write $s, $w, skip $n,)
    };
    (@write $s:ident, $w:ident, $field:ident) => {
        wire_struct!(@write $s, $w, $field,)
    };
    (@write $s:ident, $w:ident, skip $n:literal, $($rest:tt)*) => {
        $w.zeros($n)?;
        wire_struct!(@write $s, $w, $($rest)*)
    };
    (@write $s:ident, $w:ident, $field:ident, $($rest:tt)*) => {
        $s.$field.write($w)?;
        wire_struct!(@write $s, $w, $($rest)*)
    };
}

impl Wire for GpsChannel {
    fn read(r: &mut Reader<'_>) -> Option<Self> {
        let [sat, cn0] = r.array::<2>()?;
        Some(GpsChannel { sat, cn0 })
    }
    fn write(&self, w: &mut Writer<'_>) -> Option<()> {
        w.array([self.sat, self.cn0])
    }
}

// ctrl_state is one u32: minor state in its low half, major in its high half (`docs/protocols/ardrone.md` §3.5).
wire_struct! {
    Demo {
        minor_state, control_state, battery_percent, theta_mdeg, phi_mdeg, psi_mdeg, altitude_mm,
        vx_mm_s, vy_mm_s, vz_mm_s, num_frames, detection_camera_rot, detection_camera_trans,
        detection_tag_index, detection_camera_type, drone_camera_rot, drone_camera_trans,
    }
}
wire_struct! {
    RawMeasures {
        raw_accs, raw_gyros, raw_gyros_110, vbat_raw_mv, us_debut_echo, us_fin_echo,
        us_association_echo, us_distance_echo, us_courbe_temps, us_courbe_valeur, us_courbe_ref,
        flag_echo_ini, nb_echo, sum_echo, alt_temp_raw_mm, gradient,
    }
}
wire_struct! {
    PhysMeasures {
        accs_temp, gyro_temp, phys_accs_mg, phys_gyros_deg_s, alim_3v3, vref_epson, vref_idg,
    }
}
wire_struct! {
    GyrosOffsets {
        offset_g,
    }
}
wire_struct! {
    EulerAngles {
        theta_a_mdeg, phi_a_mdeg,
    }
}
wire_struct! {
    Pwm {
        motor, sat_motor, gaz_feed_forward, gaz_altitude, altitude_integral, vz_ref_mm_s, u_pitch,
        u_roll, u_yaw, yaw_u_i, u_pitch_planif, u_roll_planif, u_yaw_planif, u_gaz_planif,
        current_motor, altitude_prop, altitude_der,
    }
}
wire_struct! {
    Altitude {
        altitude_vision_mm, altitude_vz_mm_s, altitude_ref_mm, altitude_raw_mm, obs_acc_z, obs_alt,
        obs_x, obs_state, est_vb, est_state,
    }
}
wire_struct! {
    Watchdog {
        watchdog,
    }
}
wire_struct! {
    PressureRaw {
        up, ut, temperature_dc, pressure_pa,
    }
}
wire_struct! {
    Magneto {
        mx, my, mz, magneto_raw_mg, magneto_rectified_mg, magneto_offset_mg, heading_unwrapped,
        heading_gyro_unwrapped, heading_fusion_unwrapped, calibration_ok, state, radius_mg,
        error_mean, error_var,
    }
}
wire_struct! {
    WindSpeed {
        wind_speed_m_s, wind_angle, wind_compensation_theta, wind_compensation_phi, state_x, debug,
    }
}
wire_struct! {
    KalmanPressure {
        offset_pressure_pa, est_z, est_zdot, est_bias_pwm, est_biais_pression, offset_us,
        prediction_us, cov_alt, cov_pwm, cov_vitesse, effet_sol, somme_inno, flag_rejet_us,
        u_multisinus, gaz_altitude, flag_multisinus, flag_multisinus_debut,
    }
}
wire_struct! {
    Wifi {
        raw,
    }
}
wire_struct! {
    GpsFix {
        latitude_deg, longitude_deg, elevation_m, hdop, data_available, zero_validated,
        wpt_validated, lat0_deg, lon0_deg, lat_fuse_deg, lon_fuse_deg, gps_state, x_traj, x_ref,
        y_traj, y_ref, theta_p, phi_p, theta_i, phi_i, theta_d, phi_d, vdop, pdop, speed_m_s,
        last_frame_timestamp, degree, degree_mag, ehpe_m, ehve_m, c_n0, nb_satellites, channels,
        gps_plugged, ephemeris_status, vx_traj, vy_traj, firmware_status,
    }
}
// Data offsets (`docs/protocols/ardrone.md` §3.6 for the shared part; paparazzi at_com.h for the rest): fix
// 0..212, 92 unknown, gps_time 304, week 312, gps_fix 314, num_satellites 315, 24 unknown,
// ned velocity 340, accuracies 364 and 368, 72 unknown, temperature 444, pressure 448,
// 24 unknown to 476.
wire_struct! {
    GpsFw247 {
        fix, skip 92, gps_time_s, week, gps_fix, num_satellites, skip 24, ned_velocity_m_s,
        speed_accuracy, time_accuracy, skip 72, temperature, pressure, skip 24,
    }
}

/// An option layout: its tag and its wire size, option header included (`docs/protocols/ardrone.md` §3.4).
pub(super) trait Layout: Wire {
    const TAG: u16;
    const SIZE: u16;
}

macro_rules! layout {
    ($($t:ty => $tag:expr, $size:literal;)*) => {$(
        impl Layout for $t {
            const TAG: u16 = $tag;
            const SIZE: u16 = $size;
        }
    )*};
}
layout! {
    Demo => tag::DEMO, 148;
    DroneTime => tag::TIME, 8;
    RawMeasures => tag::RAW_MEASURES, 52;
    PhysMeasures => tag::PHYS_MEASURES, 46;
    GyrosOffsets => tag::GYROS_OFFSETS, 16;
    EulerAngles => tag::EULER_ANGLES, 12;
    Pwm => tag::PWM, 76;
    Altitude => tag::ALTITUDE, 56;
    Watchdog => tag::WATCHDOG, 8;
    PressureRaw => tag::PRESSURE_RAW, 18;
    Magneto => tag::MAGNETO, 75;
    WindSpeed => tag::WIND_SPEED, 56;
    KalmanPressure => tag::KALMAN_PRESSURE, 72;
    Wifi => tag::WIFI, 8;
    GpsFix => tag::GPS, 216;
    GpsFw247 => tag::GPS, 480;
}
