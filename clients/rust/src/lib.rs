#![doc = include_str!("../README.md")]

pub mod error;
pub mod messages;
pub mod ndarray;
pub mod session;
pub mod space;
pub mod transport;
pub mod value;
pub mod wire;
pub mod zmq_transport;

pub use error::{Error, ErrorCode, Result, ServerError};
pub use messages::{
    CheckpointRecord, Observe, Record, Resets, Starts, Steps, Tables, Transitions, Welcome,
};
pub use ndarray::{Array, Dtype, Element, NdArray};
pub use session::{connect, spawn, Evaluation, Options, Session};
pub use space::{Batch, Space};
pub use value::Value;
