//! The wheel behind an emulated CSV drive: the speed ramps toward a target at a bounded rate and
//! the position integrates it exactly (`docs/protocols/cia402.md` §1.2 and §1.5). Shared by the CANopen and
//! the EtherCAT drive emulators so both buses move their wheels the same way.

/// A wheel's motion in drive units: speed in increments/s, position in increments (not wrapped).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WheelModel {
    /// Speed, increments/s.
    pub velocity: f64,
    /// Position, increments (unwrapped; [`position_counts`](Self::position_counts) wraps it).
    pub position: f64,
}

impl WheelModel {
    /// A wheel at rest at position 0.
    pub const fn new() -> Self {
        WheelModel {
            velocity: 0.0,
            position: 0.0,
        }
    }

    /// Moves `dt` seconds: the speed goes toward `target` (increments/s) by at most `rate`
    /// (increments/s^2) times `dt`, and the position integrates the ramp and then the constant
    /// speed exactly. A `dt` of zero or less, or a non-finite one, changes nothing.
    pub fn step(&mut self, dt: f64, target: f64, rate: f64) {
        if !dt.is_finite() || dt <= 0.0 {
            return;
        }
        let rate = if rate.is_finite() { rate.max(0.0) } else { 0.0 };
        let target = if target.is_finite() { target } else { 0.0 };
        let v0 = self.velocity;
        let dv = (target - v0).clamp(-rate * dt, rate * dt);
        let v1 = v0 + dv;
        // The ramp lasts |dv| / rate, at most the whole step; then the speed is constant.
        let t_ramp = if rate > 0.0 {
            (dv.abs() / rate).min(dt)
        } else {
            dt
        };
        self.position += (v0 + v1) / 2.0 * t_ramp + v1 * (dt - t_ramp);
        self.velocity = v1;
    }

    /// 0x6064 position actual value: the position rounded, wrapped like a 32-bit counter.
    pub fn position_counts(&self) -> i32 {
        // `as` saturates to i64 (far beyond any travel), then truncation wraps to 32 bits.
        (self.position.round() as i64) as i32
    }

    /// 0x606C velocity actual value: the speed rounded, saturating to the i32 range.
    pub fn velocity_counts(&self) -> i32 {
        self.velocity.round() as i32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramps_then_cruises() {
        let mut w = WheelModel::new();
        // 1000 inc/s^2 toward 500 inc/s over 1 s: 0.5 s ramp (125 inc) + 0.5 s at 500 (250).
        w.step(1.0, 500.0, 1000.0);
        assert_eq!(w.velocity, 500.0);
        assert!((w.position - 375.0).abs() < 1e-9);
        assert_eq!(w.position_counts(), 375);
        // 0.25 more: 125 inc.
        w.step(0.25, 500.0, 1000.0);
        assert!((w.position - 500.0).abs() < 1e-9);
        w.step(0.0, 0.0, 1000.0);
        assert_eq!(w.velocity, 500.0);
        w.step(f64::NAN, 0.0, 1000.0);
        assert_eq!(w.velocity, 500.0);
    }

    #[test]
    fn brakes_to_rest() {
        let mut w = WheelModel {
            velocity: -100.0,
            position: 0.0,
        };
        w.step(1.0, 0.0, 50.0);
        assert_eq!(w.velocity, -50.0);
        w.step(2.0, 0.0, 50.0);
        assert_eq!(w.velocity, 0.0);
        assert_eq!(w.velocity_counts(), 0);
    }
}
