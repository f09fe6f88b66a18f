//! The HGlove over the same library: three finger devices (thumb, index, middle), each
//! opened at its own address, three angles each, one force per finger.

use std::sync::Arc;

use crate::{
    api::{Context, VirtuoseLibrary},
    device::HapticGlove,
    error::DeviceError,
    types::{ANGLES_PER_FINGER, GLOVE_FINGERS},
};

/// How the glove's finger devices are opened and driven. Which articular axis carries the
/// finger's force, how many axes a finger device has and which command type drives it are
/// (unconfirmed) facts of the device: they are configuration values.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HGloveConfig {
    /// Addresses of the thumb, index and middle devices (the ports after the Virtuose's).
    pub addresses: [String; 3],
    /// `COMMAND_TYPE_ARTICULAR_IMPEDANCE` in the public header.
    pub command_type: i32,
    pub time_step_s: f64,
    /// Articular axes of one finger device (the length of the force array written).
    pub axes: usize,
    /// The axis that renders the finger force (default: finger pitch).
    pub actuated_axis: usize,
    /// +1 if a positive articular force resists closing, -1 otherwise.
    pub force_sign: f64,
}

impl Default for HGloveConfig {
    fn default() -> Self {
        Self {
            addresses: ["localhost#53211".into(), "localhost#53212".into(), "localhost#53213".into()],
            command_type: 7,
            time_step_s: 0.002,
            axes: 3,
            actuated_axis: 1,
            force_sign: 1.0,
        }
    }
}

#[derive(Debug)]
pub struct HGlove {
    fingers: Vec<Context>,
    axes: usize,
    actuated_axis: usize,
    force_sign: f64,
}

impl HGlove {
    /// Opens the three finger devices, powered, with zero force.
    pub fn open(lib: &Arc<VirtuoseLibrary>, config: &HGloveConfig) -> Result<Self, DeviceError> {
        if config.axes < ANGLES_PER_FINGER || config.axes > 16 || config.actuated_axis >= config.axes {
            return Err(DeviceError::Config(format!(
                "glove: {} axes with actuated axis {} (need 3..=16 axes and the actuated one among them)",
                config.axes, config.actuated_axis
            )));
        }
        let mut fingers = Vec::with_capacity(3);
        for address in &config.addresses {
            let mut ctx = Context::open(lib, address)?;
            ctx.set_time_step(config.time_step_s as f32)?;
            ctx.set_command_type(config.command_type)?;
            ctx.set_articular_force(&vec![0.0; config.axes])?;
            ctx.set_power_on(true)?;
            fingers.push(ctx);
        }
        Ok(Self { fingers, axes: config.axes, actuated_axis: config.actuated_axis, force_sign: config.force_sign })
    }

    /// The finger devices (thumb, index, middle).
    #[must_use]
    pub fn contexts(&self) -> &[Context] {
        &self.fingers
    }

    fn finger(&mut self, finger: usize) -> Result<&mut Context, DeviceError> {
        self.fingers.get_mut(finger).ok_or_else(|| DeviceError::Config(format!("no glove finger {finger}")))
    }
}

impl HapticGlove for HGlove {
    fn describe(&self) -> String {
        let names: Vec<String> =
            self.fingers.iter().zip(GLOVE_FINGERS).map(|(c, n)| format!("{n} at {}", c.address())).collect();
        format!("HGlove ({})", names.join(", "))
    }

    fn read_finger(&mut self, finger: usize) -> Result<[f64; ANGLES_PER_FINGER], DeviceError> {
        self.finger(finger)?.articular_position::<ANGLES_PER_FINGER>()
    }

    fn write_finger_force(&mut self, finger: usize, force_n: f64) -> Result<(), DeviceError> {
        let mut forces = [0.0; 16];
        forces[self.actuated_axis] = self.force_sign * force_n;
        let axes = self.axes;
        self.finger(finger)?.set_articular_force(&forces[..axes])
    }

    fn set_power(&mut self, on: bool) -> Result<(), DeviceError> {
        let mut first_error = None;
        for ctx in &mut self.fingers {
            if let Err(e) = ctx.set_power_on(on) {
                first_error.get_or_insert(e);
            }
        }
        first_error.map_or(Ok(()), Err)
    }
}

impl Drop for HGlove {
    fn drop(&mut self) {
        let zeros = vec![0.0; self.axes];
        for ctx in &mut self.fingers {
            let _ = ctx.set_articular_force(&zeros);
            let _ = ctx.set_power_on(false);
        }
    }
}
