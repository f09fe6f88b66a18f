//! The controller's general-purpose registers and the other RTDE inputs, with which client
//! owns which input (a second client asking for an owned input gets `IN_USE`).

use std::collections::HashMap;

use teleop_rtde::Value;
use teleop_rtde::variables::{REGISTER_COUNT, Register};

#[derive(Debug, Clone)]
pub struct Registers {
    pub input_int: [i32; REGISTER_COUNT],
    pub input_double: [f64; REGISTER_COUNT],
    /// Bit registers 64–127 (bit n − 64), and the two 32-bit banks below them.
    pub input_bits_high: u64,
    pub input_bits_low: u64,
    pub output_int: [i32; REGISTER_COUNT],
    pub output_double: [f64; REGISTER_COUNT],
    pub output_bits_high: u64,
    pub output_bits_low: u64,
    /// Twin time of the last RTDE write of each input integer register (the watchdog's view).
    pub input_int_written_s: [f64; REGISTER_COUNT],
    /// Values of the other inputs (speed slider, digital outputs, external wrench, …).
    pub other_inputs: HashMap<String, Value>,
    owners: HashMap<String, u64>,
}

impl Default for Registers {
    fn default() -> Self {
        Self {
            input_int: [0; REGISTER_COUNT],
            input_double: [0.0; REGISTER_COUNT],
            input_bits_high: 0,
            input_bits_low: 0,
            output_int: [0; REGISTER_COUNT],
            output_double: [0.0; REGISTER_COUNT],
            output_bits_high: 0,
            output_bits_low: 0,
            input_int_written_s: [f64::NEG_INFINITY; REGISTER_COUNT],
            other_inputs: HashMap::new(),
            owners: HashMap::new(),
        }
    }
}

impl Registers {
    /// Claims `name` for connection `conn`; `false` when another connection holds it.
    pub fn claim(&mut self, name: &str, conn: u64) -> bool {
        match self.owners.get(name) {
            Some(&owner) if owner != conn => false,
            _ => {
                self.owners.insert(name.to_owned(), conn);
                true
            }
        }
    }

    #[must_use]
    pub fn is_claimed_by_other(&self, name: &str, conn: u64) -> bool {
        self.owners.get(name).is_some_and(|&o| o != conn)
    }

    /// Frees every input of a closed connection.
    pub fn release(&mut self, conn: u64) {
        self.owners.retain(|_, o| *o != conn);
    }

    /// Applies one input value (types were checked against the recipe).
    pub fn write_input(&mut self, name: &str, value: Value, now_s: f64) {
        match (Register::parse(name), value) {
            (Some(Register::InputInt(n)), Value::Int32(v)) => {
                self.input_int[n] = v;
                self.input_int_written_s[n] = now_s;
            }
            (Some(Register::InputDouble(n)), Value::Double(v)) => self.input_double[n] = v,
            (Some(Register::InputBit(n)), Value::Bool(v)) => set_bit(&mut self.input_bits_high, n - 64, v),
            _ => match (name, value) {
                ("input_bit_registers0_to_31", Value::Uint32(v)) => {
                    self.input_bits_low = (self.input_bits_low & !0xffff_ffff) | u64::from(v)
                }
                ("input_bit_registers32_to_63", Value::Uint32(v)) => {
                    self.input_bits_low = (self.input_bits_low & 0xffff_ffff) | (u64::from(v) << 32)
                }
                _ => {
                    self.other_inputs.insert(name.to_owned(), value);
                }
            },
        }
    }

    /// The value of a register as an output variable.
    #[must_use]
    pub fn read(&self, reg: Register) -> Value {
        match reg {
            Register::InputInt(n) => Value::Int32(self.input_int[n]),
            Register::InputDouble(n) => Value::Double(self.input_double[n]),
            Register::InputBit(n) => Value::Bool(self.input_bits_high >> (n - 64) & 1 == 1),
            Register::OutputInt(n) => Value::Int32(self.output_int[n]),
            Register::OutputDouble(n) => Value::Double(self.output_double[n]),
            Register::OutputBit(n) => Value::Bool(self.output_bits_high >> (n - 64) & 1 == 1),
        }
    }
}

fn set_bit(word: &mut u64, bit: usize, v: bool) {
    if v {
        *word |= 1 << bit;
    } else {
        *word &= !(1 << bit);
    }
}
