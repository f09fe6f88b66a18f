//! The controller's RTDE variable table: which names exist, in which direction, of which
//! type (the RTDE guide's tables for CB3 3.x and e-series 5.x; register banks 0–47, bit
//! registers 64–127). A name not in the table is answered with `NOT_FOUND`.

use crate::DataType;

/// Register banks.
pub const REGISTER_COUNT: usize = 48;
/// First register of the range reserved for external RTDE clients (24–47).
pub const UPPER_RANGE_OFFSET: usize = 24;

const OUTPUTS: &[(&str, DataType)] = {
    use DataType::*;
    &[
        ("timestamp", Double),
        ("target_q", Vector6d),
        ("target_qd", Vector6d),
        ("target_qdd", Vector6d),
        ("target_current", Vector6d),
        ("target_moment", Vector6d),
        ("actual_q", Vector6d),
        ("actual_qd", Vector6d),
        ("actual_qdd", Vector6d),
        ("actual_current", Vector6d),
        ("actual_current_as_torque", Vector6d),
        ("actual_moment", Vector6d),
        ("joint_control_output", Vector6d),
        ("actual_TCP_pose", Vector6d),
        ("actual_TCP_speed", Vector6d),
        ("actual_TCP_force", Vector6d),
        ("target_TCP_pose", Vector6d),
        ("target_TCP_speed", Vector6d),
        ("actual_digital_input_bits", Uint64),
        ("joint_temperatures", Vector6d),
        ("actual_execution_time", Double),
        ("robot_mode", Int32),
        ("joint_mode", Vector6Int32),
        ("safety_mode", Int32),
        ("safety_status", Int32),
        ("actual_tool_accelerometer", Vector3d),
        ("speed_scaling", Double),
        ("target_speed_fraction", Double),
        ("actual_momentum", Double),
        ("actual_main_voltage", Double),
        ("actual_robot_voltage", Double),
        ("actual_robot_current", Double),
        ("actual_joint_voltage", Vector6d),
        ("actual_digital_output_bits", Uint64),
        ("runtime_state", Uint32),
        ("elbow_position", Vector3d),
        ("elbow_velocity", Vector3d),
        ("robot_status_bits", Uint32),
        ("safety_status_bits", Uint32),
        ("analog_io_types", Uint32),
        ("standard_analog_input0", Double),
        ("standard_analog_input1", Double),
        ("standard_analog_output0", Double),
        ("standard_analog_output1", Double),
        ("io_current", Double),
        ("tool_mode", Uint32),
        ("tool_analog_input_types", Uint32),
        ("tool_analog_input0", Double),
        ("tool_analog_input1", Double),
        ("tool_output_voltage", Int32),
        ("tool_output_current", Double),
        ("tool_temperature", Double),
        ("tcp_force_scalar", Double),
        ("output_bit_registers0_to_31", Uint32),
        ("output_bit_registers32_to_63", Uint32),
        ("input_bit_registers0_to_31", Uint32),
        ("input_bit_registers32_to_63", Uint32),
        ("ft_raw_wrench", Vector6d),
        ("payload", Double),
        ("payload_cog", Vector3d),
        ("payload_inertia", Vector6d),
        ("script_control_line", Uint32),
    ]
};

const INPUTS: &[(&str, DataType)] = {
    use DataType::*;
    &[
        ("speed_slider_mask", Uint32),
        ("speed_slider_fraction", Double),
        ("standard_digital_output_mask", Uint8),
        ("standard_digital_output", Uint8),
        ("configurable_digital_output_mask", Uint8),
        ("configurable_digital_output", Uint8),
        ("tool_digital_output_mask", Uint8),
        ("tool_digital_output", Uint8),
        ("standard_analog_output_mask", Uint8),
        ("standard_analog_output_type", Uint8),
        ("standard_analog_output_0", Double),
        ("standard_analog_output_1", Double),
        ("input_bit_registers0_to_31", Uint32),
        ("input_bit_registers32_to_63", Uint32),
        ("external_force_torque", Vector6d),
    ]
};

/// A general-purpose register.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Register {
    InputInt(usize),
    InputDouble(usize),
    InputBit(usize),
    OutputInt(usize),
    OutputDouble(usize),
    OutputBit(usize),
}

impl Register {
    /// Parses `input_int_register_N`, `output_double_register_N`, `input_bit_register_N`, …
    #[must_use]
    pub fn parse(name: &str) -> Option<Self> {
        let (ctor, rest, bits): (fn(usize) -> Register, &str, bool) =
            if let Some(r) = name.strip_prefix("input_int_register_") {
                (Register::InputInt, r, false)
            } else if let Some(r) = name.strip_prefix("input_double_register_") {
                (Register::InputDouble, r, false)
            } else if let Some(r) = name.strip_prefix("input_bit_register_") {
                (Register::InputBit, r, true)
            } else if let Some(r) = name.strip_prefix("output_int_register_") {
                (Register::OutputInt, r, false)
            } else if let Some(r) = name.strip_prefix("output_double_register_") {
                (Register::OutputDouble, r, false)
            } else if let Some(r) = name.strip_prefix("output_bit_register_") {
                (Register::OutputBit, r, true)
            } else {
                return None;
            };
        if rest.is_empty() || !rest.bytes().all(|b| b.is_ascii_digit()) || (rest.len() > 1 && rest.starts_with('0')) {
            return None;
        }
        let n: usize = rest.parse().ok()?;
        let ok = if bits { (64..128).contains(&n) } else { n < REGISTER_COUNT };
        ok.then(|| ctor(n))
    }

    #[must_use]
    pub fn data_type(self) -> DataType {
        match self {
            Self::InputInt(_) | Self::OutputInt(_) => DataType::Int32,
            Self::InputDouble(_) | Self::OutputDouble(_) => DataType::Double,
            Self::InputBit(_) | Self::OutputBit(_) => DataType::Bool,
        }
    }

    #[must_use]
    pub fn is_input(self) -> bool {
        matches!(self, Self::InputInt(_) | Self::InputDouble(_) | Self::InputBit(_))
    }
}

/// Type of `name` as an output (controller → client); input registers can be read back too.
#[must_use]
pub fn output_type(name: &str) -> Option<DataType> {
    if let Some(r) = Register::parse(name) {
        return Some(r.data_type());
    }
    OUTPUTS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

/// Type of `name` as an input (client → controller).
#[must_use]
pub fn input_type(name: &str) -> Option<DataType> {
    if let Some(r) = Register::parse(name) {
        return r.is_input().then(|| r.data_type());
    }
    INPUTS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
}

/// Name of input integer register `n`.
#[must_use]
pub fn input_int(n: usize) -> String {
    format!("input_int_register_{n}")
}
#[must_use]
pub fn input_double(n: usize) -> String {
    format!("input_double_register_{n}")
}
#[must_use]
pub fn output_int(n: usize) -> String {
    format!("output_int_register_{n}")
}
#[must_use]
pub fn output_double(n: usize) -> String {
    format!("output_double_register_{n}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_lookups() {
        assert_eq!(output_type("actual_q"), Some(DataType::Vector6d));
        assert_eq!(output_type("runtime_state"), Some(DataType::Uint32));
        assert_eq!(output_type("output_int_register_47"), Some(DataType::Int32));
        assert_eq!(output_type("input_double_register_3"), Some(DataType::Double));
        assert_eq!(output_type("output_int_register_48"), None);
        assert_eq!(output_type("output_int_register_07"), None);
        assert_eq!(output_type("actual_qq"), None);
        assert_eq!(input_type("input_int_register_24"), Some(DataType::Int32));
        assert_eq!(input_type("input_bit_register_64"), Some(DataType::Bool));
        assert_eq!(input_type("input_bit_register_63"), None);
        assert_eq!(input_type("output_int_register_0"), None);
        assert_eq!(input_type("external_force_torque"), Some(DataType::Vector6d));
        assert_eq!(input_type("actual_q"), None);
    }
}
