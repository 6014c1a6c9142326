//! The typed messages of SPEC.md section 7. Fields are declared in encoding order, so
//! rmp-serde writes them exactly as the message tables list them; unknown fields of a reply are
//! ignored. Requests borrow the caller's batches (`Cow`), replies own theirs.

use std::borrow::Cow;

use serde::{Deserialize, Serialize};

use crate::ndarray::Array;
use crate::space::{Batch, Space};
use crate::value::Value;

/// A request without fields: `tables`, `factored`, `evaluate`, `ping`, `close`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bare {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<u64>,
}

/// `hello` (SPEC.md 7.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hello {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<u64>,
    pub protocol: Vec<u32>,
    pub access: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub instances: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub client: Option<String>,
}

/// `start` (SPEC.md 7.3): exactly one of `count` and `seeds`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Start<'a> {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub count: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seeds: Option<Cow<'a, Array<u64>>>,
}

/// `sample` (SPEC.md 7.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sample<'a> {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<u64>,
    pub states: Cow<'a, Batch>,
    pub actions: Cow<'a, Batch>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seeds: Option<Cow<'a, Array<u64>>>,
}

/// `reset` (SPEC.md 7.5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reset<'a> {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub instances: Option<Cow<'a, Array<i64>>>,
}

/// `step` and `act` (SPEC.md 7.6, 7.7): one action per instance or running episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Actions<'a> {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<u64>,
    pub actions: Cow<'a, Batch>,
}

/// `welcome` (SPEC.md 7.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Welcome {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<Value>,
    pub protocol: u32,
    /// The session id, 16 lowercase hex digits.
    pub session: String,
    pub problem: Problem,
    pub access: String,
    /// Every access model the server offers for the problem, richest first.
    pub offered: Vec<String>,
    pub spaces: Spaces,
    /// Bounds on a single step's reward.
    pub reward_range: (f64, f64),
    pub discount: f64,
    pub horizon: u64,
    pub budget: u64,
    pub evaluation_episodes: u64,
    pub instances: u64,
    pub limits: Limits,
    /// Episodes of one checkpoint evaluation (absent from older servers' welcomes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint_episodes: Option<u64>,
    /// `"tables"` or `"factored"`, at explicit only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub explicit_form: Option<String>,
    /// Under trace: the first observation of each instance's life.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observations: Option<Batch>,
}

/// `welcome.problem`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Problem {
    pub id: String,
    pub version: i64,
    /// `"<id>-v<version>"`.
    pub name: String,
    /// The problem's parameters, a map (empty for none).
    pub kwargs: Value,
}

/// `welcome.spaces`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Spaces {
    pub observation: Space,
    pub action: Space,
    /// Present at explicit, seeded-generative and generative only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<Space>,
}

/// `welcome.limits`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Limits {
    /// Largest request the server reads, in bytes.
    pub max_frame: u64,
    /// Largest reply the server sends, in bytes (absent from older servers' welcomes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_reply: Option<u64>,
    pub max_batch: u64,
    pub max_instances: u64,
    /// Checkpoint evaluations a session may ask for (absent from older servers' welcomes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_checkpoints: Option<u64>,
}

/// `tables_reply` (SPEC.md 7.2): coordinate lists; absent entries are 0, duplicates add up.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tables {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<Value>,
    pub num_states: u64,
    pub num_actions: u64,
    pub num_observations: u64,
    pub transition: TransitionTable,
    pub observation: ObservationTable,
    /// R(s, a), shape (S, A).
    pub reward: Array<f64>,
    pub start: StartTable,
    /// Shape (S,): entering such a state ends the episode.
    pub terminal: Array<bool>,
    /// The set the true transition model lies in, for robust problems (SPEC.md 7.2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<Value>,
}

/// P(next_state | state, action) = probability, entry by entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransitionTable {
    pub state: Array<i64>,
    pub action: Array<i64>,
    pub next_state: Array<i64>,
    pub probability: Array<f64>,
}

/// p(observation | state) = probability, entry by entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObservationTable {
    pub state: Array<i64>,
    pub observation: Array<i64>,
    pub probability: Array<f64>,
}

/// The start distribution, entry by entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StartTable {
    pub state: Array<i64>,
    pub probability: Array<f64>,
}

/// `factored_reply` (SPEC.md 7.2b): a dynamic Bayesian network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Factored {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<Value>,
    pub state_values: Array<i64>,
    pub action_values: Array<i64>,
    pub transition: Vec<Factor>,
    pub reward: Vec<Factor>,
    pub start: Vec<Array<f64>>,
}

/// One factor of a [`Factored`] description.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Factor {
    pub state_parents: Array<i64>,
    pub action_parents: Array<i64>,
    pub table: Array<f64>,
}

/// `start_reply` (SPEC.md 7.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Starts {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<Value>,
    pub states: Batch,
    pub observations: Batch,
}

/// `sample_reply` (SPEC.md 7.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transitions {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<Value>,
    pub states: Batch,
    pub observations: Batch,
    pub rewards: Array<f64>,
    pub terminal: Array<bool>,
}

/// `reset_reply` (SPEC.md 7.5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Resets {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<Value>,
    /// The instances reset, in request order.
    pub instances: Array<i64>,
    pub observations: Batch,
}

/// `step_reply` (SPEC.md 7.6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Steps {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<Value>,
    pub observations: Batch,
    pub rewards: Array<f64>,
    pub terminated: Array<bool>,
    pub truncated: Array<bool>,
}

/// `observe` (SPEC.md 7.7): the server asks for one action per running episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observe {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<Value>,
    /// Ids (0 .. K-1) of the episodes still running, ascending.
    pub episodes: Array<i64>,
    /// The time step of those episodes (lockstep).
    pub step: u64,
    pub observations: Batch,
}

/// `evaluate` with `checkpoint` (SPEC.md 7.7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluate {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<u64>,
    pub checkpoint: bool,
}

/// `result` (SPEC.md 7.7): the final record, or a checkpoint's (`Outcome<CheckpointRecord>`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome<R = Record> {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<Value>,
    pub record: R,
}

/// The record of a checkpoint evaluation (SPEC.md 7.7); the session goes on after it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointRecord {
    /// `"checkpoint"`.
    pub status: String,
    /// 0, 1, ... in the order taken.
    pub checkpoint: u64,
    pub samples_used: u64,
    pub budget: u64,
    pub score: f64,
    pub ci95: Option<(f64, f64)>,
    pub returns: Vec<f64>,
    pub episodes: u64,
}

/// The result record (SPEC.md 10); fields this version does not define are ignored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Record {
    pub status: String,
    pub problem: String,
    pub problem_id: String,
    pub problem_version: i64,
    pub problem_kwargs: Value,
    pub access: String,
    pub protocol_version: i64,
    /// `"discounted_return"`, or `"average_reward"` under trace.
    pub criterion: String,
    pub score: f64,
    /// The two-sided 95% Student-t interval (`None` for one episode).
    pub ci95: Option<(f64, f64)>,
    /// Per episode (per block under trace).
    pub returns: Vec<f64>,
    pub episodes: u64,
    /// Each episode's length (`None` under trace, and from older servers), their mean (under
    /// trace, of the episodes that ended; `None` if none did), and how the episodes ended.
    #[serde(default)]
    pub episode_lengths: Option<Vec<u64>>,
    #[serde(default)]
    pub mean_episode_length: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub terminated: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truncated: Option<u64>,
    /// Terminated episodes whose terminal state the problem declares a failure; `None` when it
    /// declares none (or the server is older).
    #[serde(default)]
    pub failures: Option<u64>,
    pub samples_used: u64,
    pub budget: u64,
    pub counts: Counts,
    /// Calls refused with `budget_exhausted` (absent from older servers' records).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub budget_refusals: Option<u64>,
    /// The checkpoint evaluations of the session, in order (absent from older servers' records).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoints: Option<Vec<Checkpoint>>,
    pub instances: u64,
    pub training_seed: Option<u64>,
    pub eval_seed_commitment: String,
    pub session: String,
    pub wall_time_s: f64,
    /// The server's version, and below those of its protocol library, numpy and Python
    /// (absent from older servers' records).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub server_version: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rlbench_version: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub numpy_version: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub python_version: Option<String>,
    /// The commit of the server's source tree; `None` when it ran from no git checkout.
    #[serde(default)]
    pub git_commit: Option<String>,
}

/// One checkpoint evaluation, as the final record lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The session's samples used when the checkpoint was taken.
    pub samples_used: u64,
    pub score: f64,
    pub ci95: Option<(f64, f64)>,
    pub episodes: u64,
}

/// Samples spent per call.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Counts {
    pub start: u64,
    pub sample: u64,
    pub reset: u64,
    pub step: u64,
    /// The starts and steps of checkpoint evaluations (absent from older servers' records).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<u64>,
}

/// `pong` and `close_reply`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ack {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<Value>,
}

/// `error` (SPEC.md 7.9).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorReply {
    pub r#type: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<Value>,
    pub code: String,
    #[serde(default)]
    pub message: String,
    #[serde(default)]
    pub fatal: bool,
    #[serde(default)]
    pub in_reply_to: Option<String>,
}
