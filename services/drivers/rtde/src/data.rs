//! RTDE data types: names as the controller spells them, sizes on the wire, big-endian.

use crate::RtdeError;

/// A data type of the RTDE variable table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DataType {
    Bool,
    Uint8,
    Uint32,
    Uint64,
    Int32,
    Double,
    Vector3d,
    Vector6d,
    Vector6Int32,
    Vector6Uint32,
}

impl DataType {
    /// The name used in recipe replies.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Bool => "BOOL",
            Self::Uint8 => "UINT8",
            Self::Uint32 => "UINT32",
            Self::Uint64 => "UINT64",
            Self::Int32 => "INT32",
            Self::Double => "DOUBLE",
            Self::Vector3d => "VECTOR3D",
            Self::Vector6d => "VECTOR6D",
            Self::Vector6Int32 => "VECTOR6INT32",
            Self::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    pub fn from_name(name: &str) -> Result<Self, RtdeError> {
        Ok(match name {
            "BOOL" => Self::Bool,
            "UINT8" => Self::Uint8,
            "UINT32" => Self::Uint32,
            "UINT64" => Self::Uint64,
            "INT32" => Self::Int32,
            "DOUBLE" => Self::Double,
            "VECTOR3D" => Self::Vector3d,
            "VECTOR6D" => Self::Vector6d,
            "VECTOR6INT32" => Self::Vector6Int32,
            "VECTOR6UINT32" => Self::Vector6Uint32,
            other => return Err(RtdeError::UnknownDataType(other.to_owned())),
        })
    }

    /// Bytes on the wire.
    #[must_use]
    pub fn size(self) -> usize {
        match self {
            Self::Bool | Self::Uint8 => 1,
            Self::Uint32 | Self::Int32 => 4,
            Self::Uint64 | Self::Double => 8,
            Self::Vector3d | Self::Vector6Int32 | Self::Vector6Uint32 => 24,
            Self::Vector6d => 48,
        }
    }

    /// The zero value of this type.
    #[must_use]
    pub fn zero(self) -> Value {
        match self {
            Self::Bool => Value::Bool(false),
            Self::Uint8 => Value::Uint8(0),
            Self::Uint32 => Value::Uint32(0),
            Self::Uint64 => Value::Uint64(0),
            Self::Int32 => Value::Int32(0),
            Self::Double => Value::Double(0.0),
            Self::Vector3d => Value::Vector3d([0.0; 3]),
            Self::Vector6d => Value::Vector6d([0.0; 6]),
            Self::Vector6Int32 => Value::Vector6Int32([0; 6]),
            Self::Vector6Uint32 => Value::Vector6Uint32([0; 6]),
        }
    }

    /// Decodes one value of this type from the front of `bytes` (which must hold
    /// [`Self::size`] bytes).
    #[must_use]
    pub(crate) fn decode(self, b: &[u8]) -> Value {
        let f = |i: usize| f64::from_be_bytes(arr8(&b[8 * i..8 * i + 8]));
        let i32_at = |i: usize| i32::from_be_bytes(arr4(&b[4 * i..4 * i + 4]));
        let u32_at = |i: usize| u32::from_be_bytes(arr4(&b[4 * i..4 * i + 4]));
        match self {
            Self::Bool => Value::Bool(b[0] != 0),
            Self::Uint8 => Value::Uint8(b[0]),
            Self::Uint32 => Value::Uint32(u32_at(0)),
            Self::Uint64 => Value::Uint64(u64::from_be_bytes(arr8(&b[..8]))),
            Self::Int32 => Value::Int32(i32_at(0)),
            Self::Double => Value::Double(f(0)),
            Self::Vector3d => Value::Vector3d([f(0), f(1), f(2)]),
            Self::Vector6d => Value::Vector6d(std::array::from_fn(f)),
            Self::Vector6Int32 => Value::Vector6Int32(std::array::from_fn(i32_at)),
            Self::Vector6Uint32 => Value::Vector6Uint32(std::array::from_fn(u32_at)),
        }
    }
}

fn arr8(b: &[u8]) -> [u8; 8] {
    let mut a = [0u8; 8];
    a.copy_from_slice(b);
    a
}

fn arr4(b: &[u8]) -> [u8; 4] {
    let mut a = [0u8; 4];
    a.copy_from_slice(b);
    a
}

/// One value of a data package.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    Bool(bool),
    Uint8(u8),
    Uint32(u32),
    Uint64(u64),
    Int32(i32),
    Double(f64),
    Vector3d([f64; 3]),
    Vector6d([f64; 6]),
    Vector6Int32([i32; 6]),
    Vector6Uint32([u32; 6]),
}

impl Value {
    #[must_use]
    pub fn data_type(&self) -> DataType {
        match self {
            Self::Bool(_) => DataType::Bool,
            Self::Uint8(_) => DataType::Uint8,
            Self::Uint32(_) => DataType::Uint32,
            Self::Uint64(_) => DataType::Uint64,
            Self::Int32(_) => DataType::Int32,
            Self::Double(_) => DataType::Double,
            Self::Vector3d(_) => DataType::Vector3d,
            Self::Vector6d(_) => DataType::Vector6d,
            Self::Vector6Int32(_) => DataType::Vector6Int32,
            Self::Vector6Uint32(_) => DataType::Vector6Uint32,
        }
    }

    /// Appends the big-endian encoding.
    pub fn encode(&self, out: &mut Vec<u8>) {
        match self {
            Self::Bool(v) => out.push(u8::from(*v)),
            Self::Uint8(v) => out.push(*v),
            Self::Uint32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Self::Uint64(v) => out.extend_from_slice(&v.to_be_bytes()),
            Self::Int32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Self::Double(v) => out.extend_from_slice(&v.to_be_bytes()),
            Self::Vector3d(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Self::Vector6d(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Self::Vector6Int32(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Self::Vector6Uint32(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
        }
    }

    /// The value as a double, for scalar numeric types.
    #[must_use]
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Self::Bool(v) => Some(if v { 1.0 } else { 0.0 }),
            Self::Uint8(v) => Some(f64::from(v)),
            Self::Uint32(v) => Some(f64::from(v)),
            #[allow(clippy::cast_precision_loss)]
            Self::Uint64(v) => Some(v as f64),
            Self::Int32(v) => Some(f64::from(v)),
            Self::Double(v) => Some(v),
            _ => None,
        }
    }

    /// The value as an integer, for integer types.
    #[must_use]
    pub fn as_i64(&self) -> Option<i64> {
        match *self {
            Self::Bool(v) => Some(i64::from(v)),
            Self::Uint8(v) => Some(i64::from(v)),
            Self::Uint32(v) => Some(i64::from(v)),
            Self::Uint64(v) => i64::try_from(v).ok(),
            Self::Int32(v) => Some(i64::from(v)),
            _ => None,
        }
    }

    #[must_use]
    pub fn as_vector6(&self) -> Option<[f64; 6]> {
        match *self {
            Self::Vector6d(v) => Some(v),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_type_round_trips_with_its_size() {
        let values = [
            Value::Bool(true),
            Value::Uint8(7),
            Value::Uint32(0xdead_beef),
            Value::Uint64(u64::MAX - 3),
            Value::Int32(-5),
            Value::Double(-1.25),
            Value::Vector3d([1.0, -2.0, 3.5]),
            Value::Vector6d([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]),
            Value::Vector6Int32([-1, 2, -3, 4, -5, 6]),
            Value::Vector6Uint32([1, 2, 3, 4, 5, 6]),
        ];
        for v in values {
            let mut out = Vec::new();
            v.encode(&mut out);
            let t = v.data_type();
            assert_eq!(out.len(), t.size(), "{t:?}");
            assert_eq!(t.decode(&out), v);
            assert_eq!(DataType::from_name(t.name()), Ok(t));
        }
        assert!(DataType::from_name("FLOAT").is_err());
    }

    #[test]
    fn doubles_are_big_endian() {
        let mut out = Vec::new();
        Value::Double(1.0).encode(&mut out);
        assert_eq!(out, [0x3f, 0xf0, 0, 0, 0, 0, 0, 0]);
    }
}
