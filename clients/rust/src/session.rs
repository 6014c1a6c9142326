//! Sessions: one method per protocol call (SPEC.md 7).

use std::borrow::Cow;
use std::ffi::OsStr;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::error::{Error, Result, ServerError};
use crate::messages::{
    Ack, Actions, Bare, CheckpointRecord, ErrorReply, Evaluate, Factored, Hello, Observe, Outcome,
    Record, Reset, Resets, Sample, Start, Starts, Steps, Tables, Transitions, Welcome,
};
use crate::ndarray::Array;
use crate::space::{Batch, Space};
use crate::transport::{pipe_transport, StreamTransport, Transport};
use crate::value::Value;
use crate::wire::{decode, decode_value, encode, inspect};
use crate::zmq_transport::{CurveKeys, ZmqTransport, CLIENT_KEY_VARIABLE, SERVER_KEY_VARIABLE};

/// Where to connect, when not given: `fd:R,W`, `ipc:///PATH` or `tcp://HOST:PORT`.
pub const ADDRESS_VARIABLE: &str = "RLBENCH_ADDRESS";
/// The access model to ask for, when not given.
pub const ACCESS_VARIABLE: &str = "RLBENCH_ACCESS";
/// An optional seed for the agent's own randomness.
pub const SEED_VARIABLE: &str = "RLBENCH_SEED";
/// The protocol versions this crate speaks.
pub const PROTOCOL_VERSIONS: [u32; 1] = [1];

const CLIENT_NAME: &str = concat!("rlbench-rust/", env!("CARGO_PKG_VERSION"));

/// How to open a session. Unset fields fall back to the environment of SPEC.md 2.2 and 2.3.
#[derive(Debug, Clone, Default)]
pub struct Options {
    address: Option<String>,
    access: Option<String>,
    instances: Option<u64>,
    timeout: Option<Duration>,
    keys: Option<CurveKeys>,
}

impl Options {
    /// No options set: everything from the environment, one instance, no deadline.
    pub fn new() -> Self {
        Options::default()
    }

    /// The server's address (default: `$RLBENCH_ADDRESS`).
    pub fn address(mut self, address: impl Into<String>) -> Self {
        self.address = Some(address.into());
        self
    }

    /// The access model to ask for (default: `$RLBENCH_ACCESS`).
    pub fn access(mut self, access: impl Into<String>) -> Self {
        self.access = Some(access.into());
        self
    }

    /// Parallel instances for `reset`/`step` (default 1).
    pub fn instances(mut self, instances: u64) -> Self {
        self.instances = Some(instances);
        self
    }

    /// The deadline of every reply over ZeroMQ (default: none). Past it the call fails with
    /// [`Error::Timeout`] and the session is closed, since a late reply would be taken for the next.
    pub fn timeout(mut self, timeout: Duration) -> Self {
        self.timeout = Some(timeout);
        self
    }

    /// CURVE keys for tcp (default: `$RLBENCH_SERVER_KEY` and `$RLBENCH_CLIENT_KEY`): the
    /// server's public key and this client's secret key, Z85.
    pub fn curve_keys(
        mut self,
        server_public: impl Into<String>,
        client_secret: impl Into<String>,
    ) -> Self {
        self.keys = Some(CurveKeys {
            server_public: server_public.into(),
            client_secret: client_secret.into(),
        });
        self
    }

    fn access_or_env(&self) -> Result<String> {
        self.access
            .clone()
            .or_else(|| {
                std::env::var(ACCESS_VARIABLE)
                    .ok()
                    .filter(|access| !access.is_empty())
            })
            .ok_or_else(|| {
                Error::Usage(format!(
                    "no access model given: pass one or set {ACCESS_VARIABLE}"
                ))
            })
    }

    fn keys_or_env(&self) -> Result<Option<CurveKeys>> {
        if let Some(keys) = &self.keys {
            return Ok(Some(keys.clone()));
        }
        let variable = |name| {
            std::env::var(name)
                .ok()
                .filter(|key: &String| !key.is_empty())
        };
        match (variable(SERVER_KEY_VARIABLE), variable(CLIENT_KEY_VARIABLE)) {
            (Some(server_public), Some(client_secret)) => Ok(Some(CurveKeys {
                server_public,
                client_secret,
            })),
            (None, None) => Ok(None),
            _ => Err(Error::Usage(format!(
                "CURVE needs both keys: {SERVER_KEY_VARIABLE} and {CLIENT_KEY_VARIABLE}"
            ))),
        }
    }

    /// Opens a session at the address.
    ///
    /// # Errors
    ///
    /// [`Error::Usage`] for a missing or unsupported address or access model; any error of the
    /// `hello` (e.g. [`Error::AccessUnavailable`]); [`Error::Unauthorized`] when a tcp server
    /// refuses the CURVE handshake.
    ///
    /// # Examples
    ///
    /// ```no_run
    /// // What an agent started by `rlbench run` does: everything comes from the environment.
    /// let mut session = rlbench::Options::new().connect()?;
    /// println!("{} at {}", session.problem(), session.access());
    /// # Ok::<(), rlbench::Error>(())
    /// ```
    pub fn connect(self) -> Result<Session> {
        let address = self
            .address
            .clone()
            .or_else(|| {
                std::env::var(ADDRESS_VARIABLE)
                    .ok()
                    .filter(|address| !address.is_empty())
            })
            .ok_or_else(|| {
                Error::Usage(format!(
                    "no address given: pass one or set {ADDRESS_VARIABLE}"
                ))
            })?;
        let access = self.access_or_env()?;
        let transport: Box<dyn Transport> = if address.starts_with("ipc://")
            || address.starts_with("tcp://")
        {
            Box::new(ZmqTransport::connect(
                &address,
                self.timeout,
                self.keys_or_env()?.as_ref(),
            )?)
        } else if address.starts_with("fd:") {
            Box::new(pipe_transport(&address)?)
        } else {
            return Err(Error::Usage(format!(
                "unsupported rlbench address {address:?}; expected fd:R,W, ipc:///PATH or tcp://HOST:PORT"
            )));
        };
        Session::open(transport, &access, self.instances, None)
    }

    /// Starts `command`, a server speaking the protocol on its stdin and stdout, and opens a
    /// session with it. The server is waited for when the session closes.
    ///
    /// # Errors
    ///
    /// [`Error::Io`] when the command cannot start; otherwise as [`Options::connect`].
    ///
    /// # Examples
    ///
    /// ```
    /// # let python = std::env::var("RLBENCH_PYTHON").unwrap_or("../../.venv/bin/python".into());
    /// let server = [python.as_str(), "-m", "rlbench_server", "serve", "kakade-two-state-v1"];
    /// let mut session = rlbench::Options::new().access("explicit").spawn(&server)?;
    /// assert_eq!(session.problem(), "kakade-two-state-v1");
    /// session.close()?;
    /// # Ok::<(), rlbench::Error>(())
    /// ```
    pub fn spawn<S: AsRef<OsStr>>(self, command: &[S]) -> Result<Session> {
        let access = self.access_or_env()?;
        let (program, arguments) = command
            .split_first()
            .ok_or_else(|| Error::Usage("an empty server command".into()))?;
        let mut child = Command::new(program)
            .args(arguments)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()?;
        let (Some(stdin), Some(stdout)) = (child.stdin.take(), child.stdout.take()) else {
            unreachable!("both ends were asked for as pipes");
        };
        let transport = Box::new(StreamTransport::new(std::io::BufReader::new(stdout), stdin));
        Session::open(transport, &access, self.instances, Some(child))
    }
}

/// Opens a session at `address` with `access`.
///
/// # Errors
///
/// As [`Options::connect`].
pub fn connect(address: &str, access: &str) -> Result<Session> {
    Options::new().address(address).access(access).connect()
}

/// Starts a server `command` speaking on stdin/stdout and opens a session at `access`.
///
/// # Errors
///
/// As [`Options::spawn`].
pub fn spawn<S: AsRef<OsStr>>(command: &[S], access: &str) -> Result<Session> {
    Options::new().access(access).spawn(command)
}

/// A step of an evaluation: the server asks for actions, or has scored the session.
#[derive(Debug, Clone, PartialEq)]
pub enum Evaluation {
    Observe(Observe),
    Result(Box<Record>),
}

/// A session with a problem server, opened by `hello`.
///
/// Replies are decoded into owned values: arrays stay valid for as long as you keep them.
/// Every call is one request and one reply; a fatal error or a broken connection closes the
/// session, and later calls fail with [`Error::ConnectionClosed`].
pub struct Session {
    connection: Connection,
    welcome: Welcome,
}

/// The request/reply plumbing under a session.
struct Connection {
    transport: Option<Box<dyn Transport>>,
    child: Option<Child>,
    next_id: u64,
}

impl Session {
    /// Says `hello` over `transport` (any [`Transport`], e.g. a [`StreamTransport`] over a
    /// test's `Cursor`).
    ///
    /// # Errors
    ///
    /// Any error of the `hello`, or a `welcome` with a space kind this crate does not know.
    pub fn over(
        transport: Box<dyn Transport>,
        access: &str,
        instances: Option<u64>,
    ) -> Result<Session> {
        Session::open(transport, access, instances, None)
    }

    fn open(
        transport: Box<dyn Transport>,
        access: &str,
        instances: Option<u64>,
        child: Option<Child>,
    ) -> Result<Session> {
        let mut connection = Connection {
            transport: Some(transport),
            child,
            next_id: 0,
        };
        let hello = Hello {
            r#type: "hello".into(),
            id: Some(connection.take_id()),
            protocol: PROTOCOL_VERSIONS.to_vec(),
            access: access.to_owned(),
            instances: Some(instances.unwrap_or(1)),
            client: Some(CLIENT_NAME.into()),
        };
        let welcome = connection.call(&hello, "welcome")?;
        Ok(Session {
            connection,
            welcome,
        })
    }
}

impl Connection {
    fn take_id(&mut self) -> u64 {
        self.next_id += 1;
        self.next_id
    }

    /// Sends `request` and returns the reply's type and body; error replies become errors.
    fn exchange<T: Serialize>(&mut self, request: &T) -> Result<(String, Vec<u8>)> {
        // Every request is built with the id taken last.
        let request_id = self.next_id;
        let body = encode(request)?;
        let transport = self
            .transport
            .as_mut()
            .ok_or_else(|| Error::ConnectionClosed("the session is closed".into()))?;
        let outcome = transport.send(&body).and_then(|()| transport.recv());
        let reply = match outcome {
            Ok(Some(reply)) => reply,
            Ok(None) => {
                return Err(self.shut(Error::ConnectionClosed(
                    "the server closed the connection".into(),
                )))
            }
            Err(error) => return Err(self.shut(error)),
        };
        let (kind, id) = inspect(&reply)?;
        // A reply carrying another request's id means the stream is out of step: give it up.
        if let Some(id) = id {
            if decode_value(id)? != Value::Int(request_id.into()) {
                let error = Error::Decode(format!("a reply to another request than #{request_id}"));
                return Err(self.shut(error));
            }
        }
        let kind = kind.to_owned();
        if kind == "error" {
            let error: ErrorReply = decode(&reply)?;
            let error = Error::from_reply(
                &error.code,
                ServerError {
                    message: error.message,
                    fatal: error.fatal,
                    in_reply_to: error.in_reply_to,
                },
            );
            return Err(if error.is_fatal() {
                self.shut(error)
            } else {
                error
            });
        }
        Ok((kind, reply))
    }

    fn call<T: Serialize, R: DeserializeOwned>(
        &mut self,
        request: &T,
        expected: &str,
    ) -> Result<R> {
        let (kind, body) = self.exchange(request)?;
        if kind != expected {
            return Err(Error::Decode(format!(
                "expected {expected} in reply, got {kind}"
            )));
        }
        decode(&body)
    }

    fn bare(&mut self, kind: &str) -> Bare {
        Bare {
            r#type: kind.into(),
            id: Some(self.take_id()),
        }
    }

    /// Closes the transport and reaps a spawned server, then hands `error` back.
    fn shut(&mut self, error: Error) -> Error {
        self.transport = None;
        if let Some(mut child) = self.child.take() {
            let deadline = Instant::now() + Duration::from_secs(10);
            while matches!(child.try_wait(), Ok(None)) && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(10));
            }
            if matches!(child.try_wait(), Ok(None)) {
                let _ = child.kill();
            }
            let _ = child.wait();
        }
        error
    }
}

impl Session {
    /// Whether the session has ended (closed, a fatal error, or a lost connection).
    pub fn is_closed(&self) -> bool {
        self.connection.transport.is_none()
    }

    /// The `welcome`, every field of it.
    pub fn welcome(&self) -> &Welcome {
        &self.welcome
    }

    /// The problem's versioned name, e.g. `mountain-car-v1`.
    pub fn problem(&self) -> &str {
        &self.welcome.problem.name
    }

    /// The session's access model.
    pub fn access(&self) -> &str {
        &self.welcome.access
    }

    /// Samples the session may draw.
    pub fn budget(&self) -> u64 {
        self.welcome.budget
    }

    /// Instances granted for `reset`/`step`.
    pub fn instances(&self) -> u64 {
        self.welcome.instances
    }

    /// Episodes of the evaluation (blocks under trace).
    pub fn evaluation_episodes(&self) -> u64 {
        self.welcome.evaluation_episodes
    }

    /// The discount γ.
    pub fn discount(&self) -> f64 {
        self.welcome.discount
    }

    /// The horizon H.
    pub fn horizon(&self) -> u64 {
        self.welcome.horizon
    }

    /// The observation space.
    pub fn observation_space(&self) -> &Space {
        &self.welcome.spaces.observation
    }

    /// The action space.
    pub fn action_space(&self) -> &Space {
        &self.welcome.spaces.action
    }

    /// The state space, at generative access or richer.
    pub fn state_space(&self) -> Option<&Space> {
        self.welcome.spaces.state.as_ref()
    }

    /// Under trace: the first observation of every instance's life.
    pub fn initial_observations(&self) -> Option<&Batch> {
        self.welcome.observations.as_ref()
    }

    /// The full tabular description (explicit access). Costs no budget.
    ///
    /// # Errors
    ///
    /// [`Error::AccessDenied`] below explicit; [`Error::LimitExceeded`] on a factored problem.
    ///
    /// # Examples
    ///
    /// ```
    /// # let python = std::env::var("RLBENCH_PYTHON").unwrap_or("../../.venv/bin/python".into());
    /// # let server = [python.as_str(), "-m", "rlbench_server", "serve", "kakade-two-state-v1"];
    /// let mut session = rlbench::spawn(&server, "explicit")?;
    /// let tables = session.tables()?;
    /// assert_eq!(tables.reward.shape(), &[tables.num_states as usize, tables.num_actions as usize]);
    /// # Ok::<(), rlbench::Error>(())
    /// ```
    pub fn tables(&mut self) -> Result<Tables> {
        let request = self.connection.bare("tables");
        self.connection.call(&request, "tables_reply")
    }

    /// The factored description (explicit access, `welcome.explicit_form == "factored"`).
    ///
    /// # Errors
    ///
    /// [`Error::AccessDenied`] below explicit; [`Error::InvalidArgument`] on a tabular problem.
    pub fn factored(&mut self) -> Result<Factored> {
        let request = self.connection.bare("factored");
        self.connection.call(&request, "factored_reply")
    }

    /// `count` start states drawn with the server's randomness (generative). Costs `count`.
    ///
    /// # Errors
    ///
    /// [`Error::AccessDenied`] below generative; [`Error::BudgetExhausted`]; [`Error::LimitExceeded`].
    pub fn start_count(&mut self, count: u64) -> Result<Starts> {
        let request = Start {
            r#type: "start".into(),
            id: Some(self.connection.take_id()),
            count: Some(count),
            seeds: None,
        };
        self.connection.call(&request, "start_reply")
    }

    /// One start state per seed (seeded-generative). Costs one sample per seed.
    ///
    /// # Errors
    ///
    /// [`Error::AccessDenied`] below seeded-generative; [`Error::BudgetExhausted`]; [`Error::LimitExceeded`].
    ///
    /// # Examples
    ///
    /// ```
    /// # let python = std::env::var("RLBENCH_PYTHON").unwrap_or("../../.venv/bin/python".into());
    /// # let server = [python.as_str(), "-m", "rlbench_server", "serve", "kakade-two-state-v1"];
    /// let mut session = rlbench::spawn(&server, "seeded-generative")?;
    /// let first = session.start_seeded(&[7, 8])?;
    /// let again = session.start_seeded(&[7, 8])?;
    /// assert_eq!(first.states, again.states); // seeded draws repeat
    /// # Ok::<(), rlbench::Error>(())
    /// ```
    pub fn start_seeded(&mut self, seeds: &[u64]) -> Result<Starts> {
        let seeds = Array::vector(seeds.to_vec());
        let request = Start {
            r#type: "start".into(),
            id: Some(self.connection.take_id()),
            count: None,
            seeds: Some(Cow::Owned(seeds)),
        };
        self.connection.call(&request, "start_reply")
    }

    /// N transitions from `states` under `actions`, with one seed each when `seeds` is given
    /// (seeded-generative) or the server's randomness otherwise (generative). Costs N.
    ///
    /// # Errors
    ///
    /// [`Error::AccessDenied`]; [`Error::OutOfRange`] for a state or action outside its space;
    /// [`Error::InvalidArgument`] for mismatched sizes or dtypes; [`Error::BudgetExhausted`].
    ///
    /// # Examples
    ///
    /// ```
    /// use rlbench::{Array, Batch};
    /// # let python = std::env::var("RLBENCH_PYTHON").unwrap_or("../../.venv/bin/python".into());
    /// # let server = [python.as_str(), "-m", "rlbench_server", "serve", "kakade-two-state-v1"];
    /// let mut session = rlbench::spawn(&server, "seeded-generative")?;
    /// let states = Batch::from(Array::vector(vec![0i64, 1]));
    /// let actions = Batch::from(Array::vector(vec![1i64, 0]));
    /// let batch = session.sample(&states, &actions, Some(&[5, 6]))?;
    /// assert_eq!(batch.rewards.data().len(), 2);
    /// assert!(matches!(session.sample(&states, &actions, Some(&[5])), Err(rlbench::Error::InvalidArgument(_))));
    /// # Ok::<(), rlbench::Error>(())
    /// ```
    pub fn sample(
        &mut self,
        states: &Batch,
        actions: &Batch,
        seeds: Option<&[u64]>,
    ) -> Result<Transitions> {
        let request = Sample {
            r#type: "sample".into(),
            id: Some(self.connection.take_id()),
            states: Cow::Borrowed(states),
            actions: Cow::Borrowed(actions),
            seeds: seeds.map(|seeds| Cow::Owned(Array::vector(seeds.to_vec()))),
        };
        self.connection.call(&request, "sample_reply")
    }

    /// Starts new episodes on `instances` (`None`: all). Costs one sample per instance.
    ///
    /// # Errors
    ///
    /// [`Error::AccessDenied`] below reset; [`Error::OutOfRange`]; [`Error::BudgetExhausted`].
    pub fn reset(&mut self, instances: Option<&[i64]>) -> Result<Resets> {
        let request = Reset {
            r#type: "reset".into(),
            id: Some(self.connection.take_id()),
            instances: instances.map(|instances| Cow::Owned(Array::vector(instances.to_vec()))),
        };
        self.connection.call(&request, "reset_reply")
    }

    /// One action per instance, in instance order. Costs one sample per instance.
    ///
    /// # Errors
    ///
    /// [`Error::OutOfSequence`] when an instance has no running episode; [`Error::OutOfRange`];
    /// [`Error::InvalidArgument`]; [`Error::BudgetExhausted`].
    ///
    /// # Examples
    ///
    /// ```
    /// use rlbench::{Array, Batch};
    /// # let python = std::env::var("RLBENCH_PYTHON").unwrap_or("../../.venv/bin/python".into());
    /// # let server = [python.as_str(), "-m", "rlbench_server", "serve", "kakade-two-state-v1"];
    /// let mut session = rlbench::Options::new().access("reset").instances(2).spawn(&server)?;
    /// let actions = Batch::from(Array::vector(vec![1i64, 0]));
    /// assert!(matches!(session.step(&actions), Err(rlbench::Error::OutOfSequence(_))));
    /// session.reset(None)?;
    /// let steps = session.step(&actions)?;
    /// assert_eq!(steps.rewards.data().len(), 2);
    /// # Ok::<(), rlbench::Error>(())
    /// ```
    pub fn step(&mut self, actions: &Batch) -> Result<Steps> {
        let request = Actions {
            r#type: "step".into(),
            id: Some(self.connection.take_id()),
            actions: Cow::Borrowed(actions),
        };
        self.connection.call(&request, "step_reply")
    }

    /// Asks to be evaluated: the first `observe`, or at once the result under trace.
    ///
    /// # Errors
    ///
    /// [`Error::OutOfSequence`] for a second `evaluate`, or under trace before the life is over.
    pub fn begin_evaluation(&mut self) -> Result<Evaluation> {
        let request = self.connection.bare("evaluate");
        self.evaluation(&request)
    }

    /// Answers the last `observe` with one action per running episode.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidArgument`] for a wrong count, [`Error::OutOfRange`] for an invalid
    /// action (the `observe` stays pending); [`Error::OutOfSequence`] outside an evaluation.
    pub fn act(&mut self, actions: &Batch) -> Result<Evaluation> {
        let request = Actions {
            r#type: "act".into(),
            id: Some(self.connection.take_id()),
            actions: Cow::Borrowed(actions),
        };
        self.evaluation(&request)
    }

    fn evaluation<T: Serialize>(&mut self, request: &T) -> Result<Evaluation> {
        let (kind, body) = self.connection.exchange(request)?;
        match kind.as_str() {
            "observe" => Ok(Evaluation::Observe(decode(&body)?)),
            "result" => Ok(Evaluation::Result(Box::new(
                decode::<Outcome>(&body)?.record,
            ))),
            other => Err(not_an_evaluation_reply(other)),
        }
    }

    /// Lets the server score `policy` and returns the result record.
    ///
    /// The server runs its evaluation episodes in lockstep from seeds the agent never sees;
    /// `policy(session, observe)` returns one action per entry of `observe.episodes`. It gets the
    /// session back so that a planner may call `sample` or `start` while it acts (which count
    /// against the budget). Under trace the record comes at once and `policy` is not called.
    ///
    /// # Errors
    ///
    /// Any error of `evaluate`, `act` or the policy's own.
    ///
    /// # Examples
    ///
    /// ```
    /// use rlbench::{Array, Batch};
    /// # let python = std::env::var("RLBENCH_PYTHON").unwrap_or("../../.venv/bin/python".into());
    /// # let server = [python.as_str(), "-m", "rlbench_server", "serve", "kakade-two-state-v1", "--episodes", "3"];
    /// let mut session = rlbench::spawn(&server, "reset")?;
    /// let record = session.evaluate(|_, observe| Ok(Batch::from(Array::vector(vec![0i64; observe.episodes.len()]))))?;
    /// assert_eq!(record.episodes, 3);
    /// # Ok::<(), rlbench::Error>(())
    /// ```
    pub fn evaluate<F>(&mut self, policy: F) -> Result<Record>
    where
        F: FnMut(&mut Session, &Observe) -> Result<Batch>,
    {
        let request = self.connection.bare("evaluate");
        self.lockstep(&request, policy)
    }

    /// Scores `policy` at a checkpoint (SPEC.md 7.7): a learning-curve point on the welcome's
    /// `checkpoint_episodes` episodes of seeds of their own. It is paid for like `reset` and
    /// `step` (one sample per episode started and per step taken; the record's `samples_used`
    /// is the session's total after it) and needs `checkpoint_episodes * (horizon + 1)` samples
    /// left to begin. The session goes on afterwards, and the final record lists every checkpoint.
    ///
    /// # Errors
    ///
    /// [`Error::LimitExceeded`] past `limits.max_checkpoints`, [`Error::BudgetExhausted`] when the
    /// budget cannot pay for it, [`Error::InvalidArgument`] under trace, and any error of `act`
    /// or of the policy.
    ///
    /// # Examples
    ///
    /// ```
    /// use rlbench::{Array, Batch};
    /// # let python = std::env::var("RLBENCH_PYTHON").unwrap_or("../../.venv/bin/python".into());
    /// # let server = [python.as_str(), "-m", "rlbench_server", "serve", "kakade-two-state-v1"];
    /// let mut session = rlbench::spawn(&server, "reset")?;
    /// let point = session.checkpoint(|_, observe| Ok(Batch::from(Array::vector(vec![0i64; observe.episodes.len()]))))?;
    /// assert_eq!((point.checkpoint, point.samples_used), (0, 10 * 101)); // 10 episodes, each a start and 100 steps
    /// session.reset(None)?; // the session goes on
    /// # Ok::<(), rlbench::Error>(())
    /// ```
    pub fn checkpoint<F>(&mut self, policy: F) -> Result<CheckpointRecord>
    where
        F: FnMut(&mut Session, &Observe) -> Result<Batch>,
    {
        let request = Evaluate {
            r#type: "evaluate".into(),
            id: Some(self.connection.take_id()),
            checkpoint: true,
        };
        self.lockstep(&request, policy)
    }

    /// Sends `request` (an `evaluate`), answers each `observe` with `policy`'s actions, and
    /// decodes the record of the final `result`: the final record or a checkpoint's.
    fn lockstep<T, R, F>(&mut self, request: &T, mut policy: F) -> Result<R>
    where
        T: Serialize,
        R: DeserializeOwned,
        F: FnMut(&mut Session, &Observe) -> Result<Batch>,
    {
        let (mut kind, mut body) = self.connection.exchange(request)?;
        while kind == "observe" {
            let observe: Observe = decode(&body)?;
            let actions = policy(self, &observe)?;
            let act = Actions {
                r#type: "act".into(),
                id: Some(self.connection.take_id()),
                actions: Cow::Borrowed(&actions),
            };
            (kind, body) = self.connection.exchange(&act)?;
        }
        match kind.as_str() {
            "result" => Ok(decode::<Outcome<R>>(&body)?.record),
            other => Err(not_an_evaluation_reply(other)),
        }
    }

    /// Checks that the server and the session are alive; resets the server's idle clock.
    ///
    /// # Errors
    ///
    /// [`Error::ConnectionClosed`] when the session is gone.
    pub fn ping(&mut self) -> Result<()> {
        let request = self.connection.bare("ping");
        self.connection.call::<_, Ack>(&request, "pong").map(drop)
    }

    /// Ends the session (idempotent) and waits for a spawned server.
    ///
    /// # Errors
    ///
    /// None once the session is closed; the server's refusal otherwise (the session ends anyway).
    pub fn close(&mut self) -> Result<()> {
        if self.is_closed() {
            return Ok(());
        }
        let request = self.connection.bare("close");
        let outcome = self
            .connection
            .call::<_, Ack>(&request, "close_reply")
            .map(drop);
        self.connection
            .shut(Error::ConnectionClosed("closed".into()));
        outcome
    }
}

// Closing the connection ends the session on the server (SPEC.md 2.1, 2.3) without waiting for a
// reply that a vanished server would never send.
impl Drop for Connection {
    fn drop(&mut self) {
        self.shut(Error::ConnectionClosed("dropped".into()));
    }
}

fn not_an_evaluation_reply(kind: &str) -> Error {
    Error::Decode(format!("expected observe or result in reply, got {kind}"))
}
