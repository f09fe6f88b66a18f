//! The Virtuose 6D over the vendor library: opened in impedance mode, read and commanded by
//! the device loop.

use std::sync::Arc;

use crate::{
    api::{Context, VirtuoseLibrary},
    device::HapticArm,
    error::DeviceError,
    types::ArmReading,
};

/// How the Virtuose is opened. The numeric constants are the public header's (v4.x:
/// `COMMAND_TYPE_IMPEDANCE = 3`, `INDEXING_NONE = 2`); they are configuration so that a
/// library that numbers them otherwise can still be driven.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VirtuoseConfig {
    /// `host#port` of the device controller.
    pub address: String,
    pub command_type_impedance: i32,
    /// Indexing by the controller is off: the clutch is the operator mapping's, so that the
    /// follower's target and the leader's pose never jump behind the mapping's back.
    pub indexing_mode: i32,
    pub time_step_s: f64,
    pub force_factor: f64,
    pub speed_factor: f64,
    /// Saturation the controller applies on top of ours (`virtSaturateTorque`).
    pub force_saturation_n: f64,
    pub torque_saturation_nm: f64,
    /// Button numbers passed to `virtGetButton`; the i-th one is bit i of the readings'
    /// button mask. (How the handle's buttons are numbered: unconfirmed.)
    pub buttons: Vec<i32>,
}

impl Default for VirtuoseConfig {
    fn default() -> Self {
        Self {
            address: "localhost#53210".into(),
            command_type_impedance: 3,
            indexing_mode: 2,
            time_step_s: 0.001,
            force_factor: 1.0,
            speed_factor: 1.0,
            force_saturation_n: 10.0,
            torque_saturation_nm: 1.0,
            buttons: vec![0, 1],
        }
    }
}

/// An open Virtuose.
#[derive(Debug)]
pub struct VirtuoseArm {
    ctx: Context,
    buttons: Vec<i32>,
}

impl VirtuoseArm {
    /// Opens and configures the device, powered on, with zero force.
    pub fn open(lib: &Arc<VirtuoseLibrary>, config: &VirtuoseConfig) -> Result<Self, DeviceError> {
        if config.buttons.len() > 32 {
            return Err(DeviceError::Config(format!("{} buttons configured; at most 32", config.buttons.len())));
        }
        let mut ctx = Context::open(lib, &config.address)?;
        ctx.set_indexing_mode(config.indexing_mode)?;
        ctx.set_force_factor(config.force_factor as f32)?;
        ctx.set_speed_factor(config.speed_factor as f32)?;
        ctx.set_time_step(config.time_step_s as f32)?;
        ctx.set_command_type(config.command_type_impedance)?;
        ctx.saturate_torque(config.force_saturation_n as f32, config.torque_saturation_nm as f32)?;
        ctx.set_force(&[0.0; 6])?;
        ctx.set_power_on(true)?;
        Ok(Self { ctx, buttons: config.buttons.clone() })
    }

    #[must_use]
    pub fn context(&self) -> &Context {
        &self.ctx
    }
}

impl HapticArm for VirtuoseArm {
    fn describe(&self) -> String {
        format!("Virtuose at {}", self.ctx.address())
    }

    fn read(&mut self) -> Result<ArmReading, DeviceError> {
        let pose = self.ctx.position()?;
        let physical_pose = self.ctx.physical_position()?;
        let velocity = self.ctx.speed()?;
        let dead_man = self.ctx.dead_man()?;
        let emergency_stop = self.ctx.emergency_stop()?;
        let mut buttons = 0u32;
        for (bit, number) in self.buttons.iter().enumerate() {
            if self.ctx.button(*number)? {
                buttons |= 1 << bit;
            }
        }
        let powered = self.ctx.power_on()?;
        Ok(ArmReading { pose, physical_pose, velocity, dead_man, emergency_stop, buttons, powered })
    }

    fn write_wrench(&mut self, wrench: &[f64; 6]) -> Result<(), DeviceError> {
        self.ctx.set_force(wrench)
    }

    fn set_power(&mut self, on: bool) -> Result<(), DeviceError> {
        self.ctx.set_power_on(on)
    }
}

impl Drop for VirtuoseArm {
    fn drop(&mut self) {
        // Leave the device safe whatever happened: no force, motors off.
        let _ = self.ctx.set_force(&[0.0; 6]);
        let _ = self.ctx.set_power_on(false);
    }
}
