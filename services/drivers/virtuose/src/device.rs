//! The device capabilities, one small trait each (as in openrr's arci): the loop and the
//! services are written against these, and the backend (vendor library or simulation) is
//! chosen by configuration.

use crate::{
    error::DeviceError,
    types::{ANGLES_PER_FINGER, ArmReading},
};

/// A 6-D haptic arm in impedance mode: pose in, wrench out.
pub trait HapticArm: Send {
    /// Human-readable identity, for errors and logs (e.g. the device address).
    fn describe(&self) -> String;
    /// One reading of pose, speed, dead-man, emergency stop, buttons and power.
    fn read(&mut self) -> Result<ArmReading, DeviceError>;
    /// Renders a wrench (force N, torque N·m). Callers clamp first; backends saturate again.
    fn write_wrench(&mut self, wrench: &[f64; 6]) -> Result<(), DeviceError>;
    fn set_power(&mut self, on: bool) -> Result<(), DeviceError>;
}

/// A force-feedback glove of three fingers (thumb, index, middle).
pub trait HapticGlove: Send {
    fn describe(&self) -> String;
    /// The angles of one finger (abduction, finger pitch, tip pitch).
    fn read_finger(&mut self, finger: usize) -> Result<[f64; ANGLES_PER_FINGER], DeviceError>;
    /// Renders one finger's force (N, positive resists closing).
    fn write_finger_force(&mut self, finger: usize, force_n: f64) -> Result<(), DeviceError>;
    fn set_power(&mut self, on: bool) -> Result<(), DeviceError>;
}
