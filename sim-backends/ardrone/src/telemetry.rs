//! The navdata packets the emulator sends (`docs/protocols/ardrone.md` §3.1-§3.6), built from the drone's state
//! with the conventions.md signs and units.

use core::time::Duration;

use tandem_ardrone::navdata::{
    Altitude, ControlState, Demo, DroneStateFlags, DroneTime, EulerAngles, KalmanPressure, Magneto,
    Navdata, PressureRaw, Pwm, RawMeasures, Wifi, WindSpeed, tag,
};
use tandem_hal::FlightState;

use super::machine::{Machine, NavdataMode};

/// The options this emulator can fill, as a `general:navdata_options` mask (`1 << tag`).
/// VISION_DETECT (16) of the default mask is not among them: the navdata codec has no layout
/// for it, so a demo packet is header + demo + checksum (172 bytes), not the drone's 500.
pub(crate) const SUPPORTED_OPTIONS: u32 = 1 << tag::DEMO
    | 1 << tag::TIME
    | 1 << tag::RAW_MEASURES
    | 1 << tag::EULER_ANGLES
    | 1 << tag::PWM
    | 1 << tag::ALTITUDE
    | 1 << tag::PRESSURE_RAW
    | 1 << tag::MAGNETO
    | 1 << tag::WIND_SPEED
    | 1 << tag::KALMAN_PRESSURE
    | 1 << tag::WIFI;

/// Sea-level pressure of the barometer model, Pa.
const GROUND_PRESSURE: f64 = 101_325.0;

/// One packet: `sequence`, the drone's state at `uptime` since start-up.
pub(crate) fn packet(machine: &Machine, sequence: u32, uptime: Duration) -> Navdata {
    let mut n = Navdata {
        state: DroneStateFlags(machine.state_bits()),
        sequence,
        ..Navdata::default()
    };
    let mask = match machine.navdata_mode() {
        // Header and checksum only (`docs/protocols/ardrone.md` §3.1 step 2, the captured bootstrap packet).
        NavdataMode::Bootstrap => return n,
        // The demo option always, then what else navdata_options asks for.
        NavdataMode::Demo => {
            (machine.settings().navdata_options | 1 << tag::DEMO) & SUPPORTED_OPTIONS
        }
        NavdataMode::Full => SUPPORTED_OPTIONS,
    };
    n.vision_defined = true;
    let want = |t: u16| mask & (1 << t) != 0;

    let state = machine.state();
    let (major, minor) = machine.control_state();
    let (pitch, roll) = machine.commanded_tilt();
    let theta_mdeg = (pitch.to_degrees() * 1000.0) as f32;
    let phi_mdeg = (roll.to_degrees() * 1000.0) as f32;
    // conventions.md: psi + = clockwise (hal yaw = -psi), wrapped to (-180000, 180000].
    let yaw = state.pose.rotation.euler_angles().2;
    let psi_mdeg = wrap_mdeg(-yaw.to_degrees() * 1000.0);
    let z = state.pose.translation.z.max(0.0);
    let altitude_mm = mm(z);
    let v = state.velocity;
    let airborne = matches!(
        state.flight,
        FlightState::TakingOff | FlightState::Hovering | FlightState::Flying | FlightState::Landing
    );

    if want(tag::DEMO) {
        n.demo = Some(Demo {
            control_state: ControlState::from_raw(major),
            minor_state: minor,
            battery_percent: percent(state.battery),
            theta_mdeg,
            phi_mdeg,
            psi_mdeg: psi_mdeg as f32,
            altitude_mm,
            // Body frame x forward, y right, z down (conventions.md); the hal's y is left, z up.
            vx_mm_s: (v.x * 1000.0) as f32,
            vy_mm_s: (-v.y * 1000.0) as f32,
            vz_mm_s: (-v.z * 1000.0) as f32,
            ..Demo::default()
        });
    }
    if want(tag::TIME) {
        let secs = u32::try_from(uptime.as_secs() % 2048).unwrap_or(0);
        n.time = Some(DroneTime::from_parts(secs, uptime.subsec_micros()));
    }
    if want(tag::RAW_MEASURES) {
        n.raw_measures = Some(RawMeasures {
            // Gravity on z at rest, ADC mid-scale elsewhere (roughly the captured values).
            raw_accs: [2048, 2048, 2528],
            vbat_raw_mv: battery_millivolts(state.battery),
            alt_temp_raw_mm: altitude_mm,
            ..RawMeasures::default()
        });
    }
    if want(tag::EULER_ANGLES) {
        n.euler_angles = Some(EulerAngles {
            theta_a_mdeg: theta_mdeg,
            phi_a_mdeg: phi_mdeg,
        });
    }
    if want(tag::PWM) {
        let throttle = if airborne { 160 } else { 0 };
        n.pwm = Some(Pwm {
            motor: [throttle; 4],
            sat_motor: [255; 4],
            vz_ref_mm_s: (v.z * 1000.0) as f32,
            ..Pwm::default()
        });
    }
    if want(tag::ALTITUDE) {
        n.altitude = Some(Altitude {
            altitude_vision_mm: altitude_mm,
            altitude_vz_mm_s: (v.z * 1000.0) as f32,
            altitude_ref_mm: altitude_mm,
            altitude_raw_mm: altitude_mm,
            ..Altitude::default()
        });
    }
    if want(tag::PRESSURE_RAW) {
        n.pressure_raw = Some(PressureRaw {
            pressure_pa: pressure_at(z).round() as i32,
            temperature_dc: 250,
            ..PressureRaw::default()
        });
    }
    if want(tag::MAGNETO) {
        // A level field of 400 mG pointing to magnetic north, seen in the body frame.
        let heading = -yaw;
        let field = [400.0 * heading.cos(), -400.0 * heading.sin(), -300.0];
        let degrees = (psi_mdeg / 1000.0) as f32;
        n.magneto = Some(Magneto {
            mx: field[0] as i16,
            my: field[1] as i16,
            mz: field[2] as i16,
            magneto_raw_mg: field.map(|f| f as f32),
            magneto_rectified_mg: field.map(|f| f as f32),
            heading_unwrapped: degrees,
            heading_gyro_unwrapped: degrees,
            heading_fusion_unwrapped: degrees,
            calibration_ok: 1,
            state: 2,
            radius_mg: 400.0,
            ..Magneto::default()
        });
    }
    if want(tag::WIND_SPEED) {
        // No wind in the simulated world.
        n.wind_speed = Some(WindSpeed::default());
    }
    if want(tag::KALMAN_PRESSURE) {
        n.kalman_pressure = Some(KalmanPressure {
            offset_pressure_pa: GROUND_PRESSURE as f32,
            est_z: z as f32,
            est_zdot: v.z as f32,
            effet_sol: z < 0.3,
            ..KalmanPressure::default()
        });
    }
    if want(tag::WIFI) {
        // 0: a perfect link (node-ar-drone reports quality = 1 - value).
        n.wifi = Some(Wifi::default());
    }
    n
}

/// Millimetres, rounded, saturating.
fn mm(metres: f64) -> i32 {
    (metres * 1000.0).round() as i32
}

/// Battery charge (0 to 1) as the demo option's percentage.
fn percent(charge: f64) -> u32 {
    (charge.clamp(0.0, 1.0) * 100.0).round() as u32
}

/// The pack voltage of a charge, mV: 3S LiPo, 10.5 V empty to 12.5 V full (this project's
/// model).
fn battery_millivolts(charge: f64) -> u32 {
    (10_500.0 + 2_000.0 * charge.clamp(0.0, 1.0)).round() as u32
}

/// Barometric pressure at `altitude` metres above a sea-level ground, Pa (ISA).
fn pressure_at(altitude: f64) -> f64 {
    GROUND_PRESSURE * (1.0 - 2.255_77e-5 * altitude).max(0.0).powf(5.255_88)
}

/// Millidegrees wrapped to (-180000, 180000].
fn wrap_mdeg(mdeg: f64) -> f64 {
    let wrapped = (mdeg + 180_000.0).rem_euclid(360_000.0) - 180_000.0;
    if wrapped == -180_000.0 {
        180_000.0
    } else {
        wrapped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn psi_wraps_into_the_half_open_interval() {
        assert_eq!(wrap_mdeg(-180_000.0), 180_000.0);
        assert_eq!(wrap_mdeg(190_000.0), -170_000.0);
        assert_eq!(wrap_mdeg(0.0), 0.0);
        assert_eq!(wrap_mdeg(180_000.0), 180_000.0);
    }

    #[test]
    fn battery_and_pressure_models() {
        assert_eq!(percent(0.5), 50);
        assert_eq!(battery_millivolts(1.0), 12_500);
        assert!(pressure_at(10.0) < pressure_at(0.0));
        assert_eq!(pressure_at(0.0), GROUND_PRESSURE);
    }
}
