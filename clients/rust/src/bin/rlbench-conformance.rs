//! The conformance testee of tests/conformance/README.md: commands on stdin, one JSON line each
//! on stdout, every call through this crate.

use std::io::{BufRead, Write};
use std::time::Duration;

use rlbench::{Array, Batch, Error, NdArray, Options, Session, Space};

/// The JSON the contract asks for; floats are written with `{:?}` so they read back exactly.
enum Json {
    Null,
    Bool(bool),
    Int(i128),
    Float(f64),
    Str(String),
    List(Vec<Json>),
    Object(Vec<(&'static str, Json)>),
}

impl Json {
    fn write(&self, out: &mut String) {
        match self {
            Json::Null => out.push_str("null"),
            Json::Bool(value) => out.push_str(if *value { "true" } else { "false" }),
            Json::Int(value) => out.push_str(&value.to_string()),
            Json::Float(value) if value.is_nan() => out.push_str("\"nan\""),
            Json::Float(value) if value.is_infinite() => {
                out.push_str(if *value > 0.0 { "\"inf\"" } else { "\"-inf\"" })
            }
            Json::Float(value) => out.push_str(&format!("{value:?}")),
            Json::Str(text) => {
                out.push_str(&serde_json::to_string(text).expect("strings serialize"))
            }
            Json::List(items) => {
                out.push('[');
                for (index, item) in items.iter().enumerate() {
                    if index > 0 {
                        out.push_str(", ");
                    }
                    item.write(out);
                }
                out.push(']');
            }
            Json::Object(entries) => {
                out.push('{');
                for (index, (key, value)) in entries.iter().enumerate() {
                    if index > 0 {
                        out.push_str(", ");
                    }
                    out.push_str(&format!("\"{key}\": "));
                    value.write(out);
                }
                out.push('}');
            }
        }
    }
}

fn elements<T: Copy>(data: &[T], json: impl Fn(T) -> Json) -> Vec<Json> {
    data.iter().map(|&element| json(element)).collect()
}

/// Every element of an array, flat.
fn flat(array: &NdArray) -> Vec<Json> {
    let int = |value: i128| Json::Int(value);
    match array {
        NdArray::Bool(a) => elements(a.data(), Json::Bool),
        NdArray::Int8(a) => elements(a.data(), |x| int(x.into())),
        NdArray::Uint8(a) => elements(a.data(), |x| int(x.into())),
        NdArray::Int16(a) => elements(a.data(), |x| int(x.into())),
        NdArray::Uint16(a) => elements(a.data(), |x| int(x.into())),
        NdArray::Int32(a) => elements(a.data(), |x| int(x.into())),
        NdArray::Uint32(a) => elements(a.data(), |x| int(x.into())),
        NdArray::Int64(a) => elements(a.data(), |x| int(x.into())),
        NdArray::Uint64(a) => elements(a.data(), |x| int(x.into())),
        NdArray::Float32(a) => elements(a.data(), |x| Json::Float(x.into())),
        NdArray::Float64(a) => elements(a.data(), Json::Float),
    }
}

/// A batch as a list of points: scalars for a 1-d batch, flat lists for the others.
fn points(batch: &Batch) -> Result<Vec<Json>, Error> {
    let array = batch
        .as_array()
        .ok_or_else(|| Error::Decode("the testee handles single-array spaces only".into()))?;
    let mut items = flat(array);
    if array.shape().len() < 2 {
        return Ok(items);
    }
    let width: usize = array.shape()[1..].iter().product();
    let mut rows = Vec::with_capacity(array.len());
    while !items.is_empty() {
        let rest = items.split_off(width.min(items.len()));
        rows.push(Json::List(std::mem::replace(&mut items, rest)));
    }
    Ok(rows)
}

fn first_point(batch: &Batch) -> Result<Json, Error> {
    points(batch)?
        .into_iter()
        .next()
        .ok_or_else(|| Error::Decode("an empty batch".into()))
}

fn floats(array: &Array<f64>) -> Json {
    Json::List(elements(array.data(), Json::Float))
}

fn bools(array: &Array<bool>) -> Json {
    Json::List(elements(array.data(), Json::Bool))
}

fn ints(array: &Array<i64>) -> Json {
    Json::List(elements(array.data(), |x| Json::Int(x.into())))
}

/// Why a command line could not be run.
enum Failure {
    UnknownCommand,
    Client(Error),
}

impl From<Error> for Failure {
    fn from(error: Error) -> Self {
        Failure::Client(error)
    }
}

fn number<T: std::str::FromStr>(word: Option<&&str>) -> Result<T, Failure> {
    word.and_then(|word| word.parse().ok())
        .ok_or(Failure::UnknownCommand)
}

/// `count` copies of one state given as words, in the state space's wire form; without a state
/// space (below generative) the words decide, and the server refuses the call.
fn states(session: &Session, words: &[&str], count: usize) -> Result<Batch, Failure> {
    let integers: Option<Vec<i64>> = words.iter().map(|word| word.parse().ok()).collect();
    match (session.state_space(), integers) {
        (Some(Space::Discrete { .. }), Some(state)) | (None, Some(state)) if state.len() == 1 => {
            Ok(Array::vector(vec![state[0]; count]).into())
        }
        _ => {
            let state: Vec<f64> = words
                .iter()
                .map(|word| word.parse())
                .collect::<Result<_, _>>()
                .map_err(|_| Failure::UnknownCommand)?;
            let data = state
                .iter()
                .copied()
                .cycle()
                .take(state.len() * count)
                .collect();
            Ok(Array::new(vec![count, state.len()], data)
                .map_err(|_| Failure::UnknownCommand)?
                .into())
        }
    }
}

fn actions(values: Vec<i64>) -> Batch {
    Array::vector(values).into()
}

fn seeds(first: u64, count: u64) -> Vec<u64> {
    (first..first + count).collect()
}

fn run(session: &mut Option<Session>, line: &str) -> Result<Json, Failure> {
    let words: Vec<&str> = line.split(' ').collect();
    let (command, arguments) = words.split_first().ok_or(Failure::UnknownCommand)?;
    if *command == "connect" {
        let access: &str = arguments.first().ok_or(Failure::UnknownCommand)?;
        let instances: u64 = number(arguments.get(1))?;
        let opened = Options::new()
            .access(access)
            .instances(instances)
            .timeout(Duration::from_secs(60))
            .connect()?;
        let answer = Json::Object(vec![
            ("problem", Json::Str(opened.problem().to_owned())),
            ("access", Json::Str(opened.access().to_owned())),
            ("budget", Json::Int(opened.budget().into())),
            ("instances", Json::Int(opened.instances().into())),
            (
                "evaluation_episodes",
                Json::Int(opened.evaluation_episodes().into()),
            ),
        ]);
        *session = Some(opened);
        return Ok(answer);
    }
    let session = session
        .as_mut()
        .ok_or(Failure::Client(Error::ConnectionClosed(
            "no session yet".into(),
        )))?;
    Ok(match *command {
        "ping" => {
            session.ping()?;
            Json::Null
        }
        "tables" => {
            let t = session.tables()?;
            Json::Object(vec![
                ("num_states", Json::Int(t.num_states.into())),
                ("num_actions", Json::Int(t.num_actions.into())),
                ("num_observations", Json::Int(t.num_observations.into())),
                (
                    "transition",
                    Json::Object(vec![
                        ("state", ints(&t.transition.state)),
                        ("action", ints(&t.transition.action)),
                        ("next_state", ints(&t.transition.next_state)),
                        ("probability", floats(&t.transition.probability)),
                    ]),
                ),
                (
                    "observation",
                    Json::Object(vec![
                        ("state", ints(&t.observation.state)),
                        ("observation", ints(&t.observation.observation)),
                        ("probability", floats(&t.observation.probability)),
                    ]),
                ),
                ("reward", floats(&t.reward)),
                (
                    "start",
                    Json::Object(vec![
                        ("state", ints(&t.start.state)),
                        ("probability", floats(&t.start.probability)),
                    ]),
                ),
                ("terminal", bools(&t.terminal)),
            ])
        }
        "start" => first_point(&session.start_seeded(&[number(arguments.first())?])?.states)?,
        "start_batch" => {
            let drawn = session.start_seeded(&seeds(
                number(arguments.first())?,
                number(arguments.get(1))?,
            ))?;
            Json::List(points(&drawn.states)?)
        }
        "start_count" => Json::List(points(
            &session.start_count(number(arguments.first())?)?.states,
        )?),
        "sample" | "sample_unseeded" => {
            let (seed, rest) = if *command == "sample" {
                (Some(number::<u64>(arguments.first())?), &arguments[1..])
            } else {
                (None, arguments)
            };
            let action: i64 = number(rest.first())?;
            let state = states(session, rest.get(1..).unwrap_or_default(), 1)?;
            let seeds = seed.map(|seed| [seed]);
            let drawn = session.sample(
                &state,
                &actions(vec![action]),
                seeds.as_ref().map(|seeds| &seeds[..]),
            )?;
            Json::Object(vec![
                ("state", first_point(&drawn.states)?),
                ("observation", first_point(&drawn.observations)?),
                ("reward", Json::Float(drawn.rewards.data()[0])),
                ("terminal", Json::Bool(drawn.terminal.data()[0])),
            ])
        }
        "sample_batch" => {
            let first: u64 = number(arguments.first())?;
            let count: u64 = number(arguments.get(1))?;
            let action: i64 = number(arguments.get(2))?;
            let state = states(
                session,
                arguments.get(3..).unwrap_or_default(),
                count as usize,
            )?;
            let drawn = session.sample(
                &state,
                &actions(vec![action; count as usize]),
                Some(&seeds(first, count)),
            )?;
            Json::Object(vec![
                ("states", Json::List(points(&drawn.states)?)),
                ("observations", Json::List(points(&drawn.observations)?)),
                ("rewards", floats(&drawn.rewards)),
                ("terminal", bools(&drawn.terminal)),
            ])
        }
        "reset" => Json::List(points(&session.reset(None)?.observations)?),
        "step" => {
            let values = arguments
                .iter()
                .map(|word| number(Some(word)))
                .collect::<Result<_, _>>()?;
            let stepped = session.step(&actions(values))?;
            Json::Object(vec![
                ("observations", Json::List(points(&stepped.observations)?)),
                ("rewards", floats(&stepped.rewards)),
                ("terminated", bools(&stepped.terminated)),
                ("truncated", bools(&stepped.truncated)),
            ])
        }
        "evaluate" => {
            let action: i64 = number(arguments.first())?;
            let record =
                session.evaluate(|_, observe| Ok(actions(vec![action; observe.episodes.len()])))?;
            Json::Object(vec![
                ("score", Json::Float(record.score)),
                ("episodes", Json::Int(record.episodes.into())),
                ("samples_used", Json::Int(record.samples_used.into())),
            ])
        }
        "checkpoint" => {
            let action: i64 = number(arguments.first())?;
            let record = session
                .checkpoint(|_, observe| Ok(actions(vec![action; observe.episodes.len()])))?;
            Json::Object(vec![
                ("checkpoint", Json::Int(record.checkpoint.into())),
                ("score", Json::Float(record.score)),
                ("episodes", Json::Int(record.episodes.into())),
                ("samples_used", Json::Int(record.samples_used.into())),
            ])
        }
        "close" => {
            session.close()?;
            Json::Null
        }
        _ => return Err(Failure::UnknownCommand),
    })
}

fn main() {
    let mut session = None;
    let stdout = std::io::stdout();
    for line in std::io::stdin().lock().lines() {
        let Ok(line) = line else { break };
        let answer = match run(&mut session, line.trim_end_matches('\r')) {
            Ok(value) => Json::Object(vec![("ok", value)]),
            Err(Failure::UnknownCommand) => Json::Object(vec![
                ("error", Json::Str("testee_unknown_command".into())),
                ("fatal", Json::Bool(false)),
            ]),
            Err(Failure::Client(error)) => {
                let code = error
                    .code()
                    .map_or("connection_closed", |code| code.as_str());
                Json::Object(vec![
                    ("error", Json::Str(code.into())),
                    ("fatal", Json::Bool(error.is_fatal())),
                ])
            }
        };
        let mut text = String::new();
        answer.write(&mut text);
        let mut out = stdout.lock();
        if writeln!(out, "{text}").and_then(|()| out.flush()).is_err() {
            break;
        }
    }
    if let Some(mut session) = session {
        let _ = session.close();
    }
}
