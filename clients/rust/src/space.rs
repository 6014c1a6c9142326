//! Spaces and batches (SPEC.md 4).

use std::fmt;

use serde::de::{self, Deserializer, MapAccess, SeqAccess, Visitor};
use serde::ser::{SerializeMap, SerializeSeq, Serializer};
use serde::{Deserialize, Serialize};

use crate::ndarray::{Array, ArrayError, NdArray};
use crate::value::Value;

/// What values an action, a state or an observation takes.
#[derive(Debug, Clone, PartialEq)]
pub enum Space {
    /// The integers `start .. start + n`.
    Discrete { n: i64, start: i64 },
    /// Arrays of the bounds' shape and dtype with `low <= x <= high` elementwise.
    Box { low: NdArray, high: NdArray },
    /// Integer vectors with `start[i] <= x[i] < start[i] + nvec[i]` (`start` absent: zeros).
    MultiDiscrete {
        nvec: Array<i64>,
        start: Option<Array<i64>>,
    },
    /// Vectors of `n` bits, travelling as int8.
    MultiBinary { n: i64 },
    /// A value per name, in the declared order.
    Dict(Vec<(String, Space)>),
    /// A value per position.
    Tuple(Vec<Space>),
}

impl Space {
    /// The shape of one value, for the spaces whose batches are one ndarray.
    pub fn shape(&self) -> Option<Vec<usize>> {
        match self {
            Space::Discrete { .. } => Some(Vec::new()),
            Space::Box { low, .. } => Some(low.shape().to_vec()),
            Space::MultiDiscrete { nvec, .. } => Some(vec![nvec.data().len()]),
            Space::MultiBinary { n } => Some(vec![usize::try_from(*n).unwrap_or(0)]),
            Space::Dict(_) | Space::Tuple(_) => None,
        }
    }

    fn to_value(&self) -> Value {
        let kind = |name: &str| ("kind".to_owned(), Value::Str(name.to_owned()));
        Value::Map(match self {
            Space::Discrete { n, start } => {
                let mut fields = vec![kind("discrete"), ("n".into(), Value::Int((*n).into()))];
                if *start != 0 {
                    fields.push(("start".into(), Value::Int((*start).into())));
                }
                fields
            }
            Space::Box { low, high } => vec![
                kind("box"),
                ("low".into(), Value::NdArray(low.clone())),
                ("high".into(), Value::NdArray(high.clone())),
            ],
            Space::MultiDiscrete { nvec, start } => {
                let mut fields = vec![
                    kind("multi_discrete"),
                    ("nvec".into(), Value::NdArray(nvec.clone().into())),
                ];
                if let Some(start) = start {
                    fields.push(("start".into(), Value::NdArray(start.clone().into())));
                }
                fields
            }
            Space::MultiBinary { n } => {
                vec![kind("multi_binary"), ("n".into(), Value::Int((*n).into()))]
            }
            Space::Dict(spaces) => vec![
                kind("dict"),
                (
                    "spaces".into(),
                    Value::Map(
                        spaces
                            .iter()
                            .map(|(name, space)| (name.clone(), space.to_value()))
                            .collect(),
                    ),
                ),
            ],
            Space::Tuple(spaces) => {
                vec![
                    kind("tuple"),
                    (
                        "spaces".into(),
                        Value::Array(spaces.iter().map(Space::to_value).collect()),
                    ),
                ]
            }
        })
    }

    fn from_value(value: &Value) -> Result<Space, String> {
        let field = |name: &str| value.get(name);
        let integer = |name: &str| {
            field(name)
                .and_then(Value::as_i64)
                .ok_or(format!("a space needs an int '{name}'"))
        };
        let array = |name: &str| match field(name) {
            Some(Value::NdArray(array)) => Ok(array.clone()),
            _ => Err(format!("a space needs an ndarray '{name}'")),
        };
        let ints = |name: &str| {
            array(name).and_then(|a| Array::<i64>::try_from(a).map_err(|ArrayError(why)| why))
        };
        let kind = field("kind")
            .and_then(Value::as_str)
            .ok_or("a space needs a str 'kind'")?;
        Ok(match kind {
            "discrete" => Space::Discrete {
                n: integer("n")?,
                start: if field("start").is_some() {
                    integer("start")?
                } else {
                    0
                },
            },
            "box" => Space::Box {
                low: array("low")?,
                high: array("high")?,
            },
            "multi_discrete" => Space::MultiDiscrete {
                nvec: ints("nvec")?,
                start: if field("start").is_some() {
                    Some(ints("start")?)
                } else {
                    None
                },
            },
            "multi_binary" => Space::MultiBinary { n: integer("n")? },
            "dict" => match field("spaces") {
                Some(Value::Map(entries)) => Space::Dict(
                    entries
                        .iter()
                        .map(|(name, space)| Ok((name.clone(), Space::from_value(space)?)))
                        .collect::<Result<_, String>>()?,
                ),
                _ => return Err("a dict space needs a map 'spaces'".into()),
            },
            "tuple" => match field("spaces") {
                Some(Value::Array(items)) => Space::Tuple(
                    items
                        .iter()
                        .map(Space::from_value)
                        .collect::<Result<_, _>>()?,
                ),
                _ => return Err("a tuple space needs a list 'spaces'".into()),
            },
            other => {
                return Err(format!(
                    "unknown space kind {other:?}: this client cannot take part in the session"
                ))
            }
        })
    }
}

impl Serialize for Space {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        self.to_value().serialize(serializer)
    }
}

impl<'de> Deserialize<'de> for Space {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        Space::from_value(&Value::deserialize(deserializer)?).map_err(de::Error::custom)
    }
}

/// A batch of N values of a space: one ndarray whose first axis is N, or for dict and tuple
/// spaces a batch per sub-space.
#[derive(Debug, Clone, PartialEq)]
pub enum Batch {
    Array(NdArray),
    Dict(Vec<(String, Batch)>),
    Tuple(Vec<Batch>),
}

impl Batch {
    /// The ndarray, for the spaces whose batches are one.
    pub fn as_array(&self) -> Option<&NdArray> {
        match self {
            Batch::Array(array) => Some(array),
            _ => None,
        }
    }

    /// N, the number of values (that of the first sub-batch for dict and tuple batches).
    pub fn len(&self) -> usize {
        match self {
            Batch::Array(array) => array.len(),
            Batch::Dict(entries) => entries.first().map_or(0, |(_, batch)| batch.len()),
            Batch::Tuple(items) => items.first().map_or(0, Batch::len),
        }
    }

    /// Whether the batch holds no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl From<NdArray> for Batch {
    fn from(array: NdArray) -> Self {
        Batch::Array(array)
    }
}

impl<T: crate::ndarray::Element> From<Array<T>> for Batch
where
    NdArray: From<Array<T>>,
{
    fn from(array: Array<T>) -> Self {
        Batch::Array(array.into())
    }
}

impl Serialize for Batch {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            Batch::Array(array) => array.serialize(serializer),
            Batch::Dict(entries) => {
                let mut map = serializer.serialize_map(Some(entries.len()))?;
                for (name, batch) in entries {
                    map.serialize_entry(name, batch)?;
                }
                map.end()
            }
            Batch::Tuple(items) => {
                let mut seq = serializer.serialize_seq(Some(items.len()))?;
                for batch in items {
                    seq.serialize_element(batch)?;
                }
                seq.end()
            }
        }
    }
}

struct BatchVisitor;

impl<'de> Visitor<'de> for BatchVisitor {
    type Value = Batch;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a batch: an ndarray, a map of batches or a list of batches")
    }
    fn visit_newtype_struct<D: Deserializer<'de>>(
        self,
        deserializer: D,
    ) -> Result<Batch, D::Error> {
        let parts = crate::ndarray::ExtParts::deserialize(deserializer)?;
        crate::ndarray::ndarray_from_ext(parts).map(Batch::Array)
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Batch, A::Error> {
        let mut entries = Vec::new();
        while let Some((name, batch)) = map.next_entry::<String, Batch>()? {
            entries.push((name, batch));
        }
        Ok(Batch::Dict(entries))
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Batch, A::Error> {
        let mut items = Vec::new();
        while let Some(batch) = seq.next_element()? {
            items.push(batch);
        }
        Ok(Batch::Tuple(items))
    }
}

impl<'de> Deserialize<'de> for Batch {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_any(BatchVisitor)
    }
}
