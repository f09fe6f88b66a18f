//! Recipes: the ordered variable lists of data packages, set up once per connection.

use crate::package::{HEADER_LEN, MAX_PACKAGE_LEN, PackageType};
use crate::{DataType, RtdeError, Value};

/// What a setup reply calls a variable the controller does not know, or one another client
/// already writes.
pub const NOT_FOUND: &str = "NOT_FOUND";
pub const IN_USE: &str = "IN_USE";

/// One recipe: its id, its variables and their types.
#[derive(Debug, Clone, PartialEq)]
pub struct Recipe {
    pub id: u8,
    pub names: Vec<String>,
    pub types: Vec<DataType>,
    payload_len: usize,
}

impl Recipe {
    pub fn new(id: u8, names: Vec<String>, types: Vec<DataType>) -> Result<Self, RtdeError> {
        if names.is_empty() {
            return Err(RtdeError::EmptyRecipe);
        }
        if names.len() != types.len() {
            return Err(RtdeError::WrongValueCount { want: names.len(), got: types.len() });
        }
        let payload_len = 1 + types.iter().map(|t| t.size()).sum::<usize>();
        if payload_len + HEADER_LEN > MAX_PACKAGE_LEN {
            return Err(RtdeError::RecipeTooLarge(payload_len + HEADER_LEN));
        }
        Ok(Self { id, names, types, payload_len })
    }

    /// A recipe from the controller's setup reply to a request for `names`. Refused (with the
    /// offending names) when the id is 0 or a type is `NOT_FOUND` / `IN_USE`.
    pub fn from_reply(names: &[String], recipe_id: u8, types: &[String]) -> Result<Self, RtdeError> {
        let bad: Vec<String> = names
            .iter()
            .zip(types)
            .filter(|(_, t)| *t == NOT_FOUND || *t == IN_USE)
            .map(|(n, t)| format!("{n}: {t}"))
            .collect();
        if !bad.is_empty() {
            return Err(RtdeError::SetupRefused(bad.join(", ")));
        }
        if recipe_id == 0 || types.len() != names.len() {
            return Err(RtdeError::SetupRefused(format!(
                "recipe id {recipe_id}, {} types for {} names",
                types.len(),
                names.len()
            )));
        }
        let types = types.iter().map(|t| DataType::from_name(t)).collect::<Result<Vec<_>, _>>()?;
        Self::new(recipe_id, names.to_vec(), types)
    }

    /// Bytes of a data package's payload (recipe id included).
    #[must_use]
    pub fn payload_len(&self) -> usize {
        self.payload_len
    }

    /// Appends a whole data package ('U') with `values` in recipe order.
    pub fn encode_package(&self, values: &[Value], out: &mut Vec<u8>) -> Result<(), RtdeError> {
        if values.len() != self.types.len() {
            return Err(RtdeError::WrongValueCount { want: self.types.len(), got: values.len() });
        }
        for (v, t) in values.iter().zip(&self.types) {
            if v.data_type() != *t {
                return Err(RtdeError::TypeMismatch { want: t.name(), got: v.data_type().name() });
            }
        }
        let size = u16::try_from(HEADER_LEN + self.payload_len)
            .map_err(|_| RtdeError::RecipeTooLarge(HEADER_LEN + self.payload_len))?;
        out.extend_from_slice(&size.to_be_bytes());
        out.push(PackageType::DataPackage as u8);
        out.push(self.id);
        for v in values {
            v.encode(out);
        }
        Ok(())
    }

    /// Decodes a data package's payload (recipe id first) into `out` (cleared first).
    pub fn decode_payload(&self, payload: &[u8], out: &mut Vec<Value>) -> Result<(), RtdeError> {
        let Some(&id) = payload.first() else {
            return Err(RtdeError::Truncated { kind: 'U', needed: 1, got: 0 });
        };
        if id != self.id {
            return Err(RtdeError::WrongRecipe { want: self.id, got: id });
        }
        if payload.len() < self.payload_len {
            return Err(RtdeError::Truncated { kind: 'U', needed: self.payload_len, got: payload.len() });
        }
        if payload.len() > self.payload_len {
            return Err(RtdeError::TrailingBytes { kind: 'U', extra: payload.len() - self.payload_len });
        }
        out.clear();
        let mut at = 1;
        for t in &self.types {
            out.push(t.decode(&payload[at..at + t.size()]));
            at += t.size();
        }
        Ok(())
    }

    /// Position of `name` in the recipe.
    #[must_use]
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ClientPackage, Frame};

    #[test]
    fn data_package_round_trip_and_length_checks() {
        let r = Recipe::new(
            2,
            vec!["timestamp".into(), "actual_q".into(), "robot_mode".into()],
            vec![DataType::Double, DataType::Vector6d, DataType::Int32],
        )
        .expect("valid");
        assert_eq!(r.payload_len(), 1 + 8 + 48 + 4);
        let values = [Value::Double(1.5), Value::Vector6d([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), Value::Int32(7)];
        let mut out = Vec::new();
        r.encode_package(&values, &mut out).expect("encodes");
        let frame = Frame { kind: out[2], payload: out[3..].to_vec() };
        let ClientPackage::Data { recipe_id, payload } = ClientPackage::decode(&frame).expect("decodes") else {
            panic!("not data")
        };
        assert_eq!(recipe_id, 2);
        let mut full = vec![recipe_id];
        full.extend_from_slice(&payload);
        let mut decoded = Vec::new();
        r.decode_payload(&full, &mut decoded).expect("decodes");
        assert_eq!(decoded, values);
        assert!(matches!(r.decode_payload(&full[..full.len() - 1], &mut decoded), Err(RtdeError::Truncated { .. })));
        full.push(0);
        assert!(matches!(r.decode_payload(&full, &mut decoded), Err(RtdeError::TrailingBytes { .. })));
        assert!(matches!(r.decode_payload(&[9], &mut decoded), Err(RtdeError::WrongRecipe { .. })));
        assert!(r.encode_package(&values[..2], &mut Vec::new()).is_err());
        assert!(r.encode_package(&[Value::Int32(0), values[1], values[2]], &mut Vec::new()).is_err());
    }

    #[test]
    fn refused_setups_name_the_variables() {
        let names = vec!["actual_q".to_string(), "bogus".to_string()];
        let e = Recipe::from_reply(&names, 0, &["VECTOR6D".into(), NOT_FOUND.into()]).expect_err("refused");
        assert!(e.to_string().contains("bogus: NOT_FOUND"));
        assert!(Recipe::from_reply(&names[..1], 1, &["VECTOR6D".into()]).is_ok());
    }
}
