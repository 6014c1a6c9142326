//! The shared byte-level vectors of protocol/vectors/ (SPEC.md 13), both directions.

use std::path::PathBuf;

use rlbench::messages::{
    Ack, Actions, Bare, ErrorReply, Factored, Hello, Observe, Outcome, Reset, Resets, Sample,
    Start, Starts, Steps, Tables, Transitions, Welcome,
};
use rlbench::wire::{decode, decode_value, encode, read_frame, validate, write_frame, MAX_FRAME};
use rlbench::{Array, Dtype, Error, ErrorCode, NdArray, Value};
use serde_json::Value as Json;

fn vectors(file: &str) -> Vec<Json> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../protocol/vectors")
        .join(file);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|error| panic!("{}: {error}", path.display()));
    let document: Json = serde_json::from_str(&text).expect("vector files are JSON");
    document["vectors"]
        .as_array()
        .expect("a vectors list")
        .clone()
}

fn unhex(text: &str) -> Vec<u8> {
    assert!(text.len().is_multiple_of(2), "odd hex {text}");
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).expect("hex digits"))
        .collect()
}

fn hex_of(vector: &Json, key: &str) -> Vec<u8> {
    unhex(vector[key].as_str().expect("a hex string"))
}

fn special_float(text: &str) -> f64 {
    match text {
        "inf" => f64::INFINITY,
        "-inf" => f64::NEG_INFINITY,
        "nan" => f64::NAN,
        other => panic!("unknown special float {other}"),
    }
}

fn float_of(json: &Json) -> f64 {
    json.as_f64()
        .unwrap_or_else(|| special_float(json.as_str().expect("a number or a special float")))
}

fn typed<T: rlbench::Element>(
    shape: Vec<usize>,
    data: &[Json],
    element: impl Fn(&Json) -> T,
) -> Array<T> {
    Array::new(shape, data.iter().map(element).collect())
        .expect("the vector's data fills its shape")
}

fn ndarray(spec: &Json) -> NdArray {
    let shape: Vec<usize> = spec["shape"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d.as_u64().unwrap() as usize)
        .collect();
    let data = spec["data"].as_array().unwrap();
    let int = |json: &Json| json.as_i64().expect("an integer element");
    match Dtype::from_name(spec["dtype"].as_str().unwrap()).expect("a known dtype") {
        Dtype::Bool => typed(shape, data, |j| j.as_bool().unwrap()).into(),
        Dtype::Int8 => typed(shape, data, |j| int(j) as i8).into(),
        Dtype::Uint8 => typed(shape, data, |j| int(j) as u8).into(),
        Dtype::Int16 => typed(shape, data, |j| int(j) as i16).into(),
        Dtype::Uint16 => typed(shape, data, |j| int(j) as u16).into(),
        Dtype::Int32 => typed(shape, data, |j| int(j) as i32).into(),
        Dtype::Uint32 => typed(shape, data, |j| int(j) as u32).into(),
        Dtype::Int64 => typed(shape, data, int).into(),
        Dtype::Uint64 => typed(shape, data, |j| j.as_u64().unwrap()).into(),
        Dtype::Float32 => typed(shape, data, |j| float_of(j) as f32).into(),
        Dtype::Float64 => typed(shape, data, float_of).into(),
    }
}

/// The logical value of a vector, by the JSON conventions of protocol/vectors/README.md.
fn logical(json: &Json) -> Value {
    match json {
        Json::Null => Value::Nil,
        Json::Bool(value) => Value::Bool(*value),
        Json::Number(number) if number.is_f64() => Value::Float(number.as_f64().unwrap()),
        Json::Number(number) => Value::Int(
            number
                .as_i64()
                .map(i128::from)
                .or(number.as_u64().map(i128::from))
                .expect("an integer"),
        ),
        Json::String(text) => Value::Str(text.clone()),
        Json::Array(items) => Value::Array(items.iter().map(logical).collect()),
        Json::Object(entries) if entries.len() == 1 => {
            let (key, inner) = entries.iter().next().unwrap();
            match key.as_str() {
                "$float" => Value::Float(special_float(inner.as_str().unwrap())),
                "$bin" => Value::Bin(unhex(inner.as_str().unwrap())),
                "$ext" => Value::Ext(
                    inner["code"].as_i64().unwrap() as i8,
                    unhex(inner["hex"].as_str().unwrap()),
                ),
                "$ndarray" => Value::NdArray(ndarray(inner)),
                _ => Value::Map(vec![(key.clone(), logical(inner))]),
            }
        }
        Json::Object(entries) => Value::Map(
            entries
                .iter()
                .map(|(key, value)| (key.clone(), logical(value)))
                .collect(),
        ),
    }
}

/// Bytes identify a value exactly (kinds, key order, float bits), so values compare by them.
fn bytes_of(value: &Value) -> Vec<u8> {
    encode(value).expect("vector values can be encoded")
}

#[test]
fn values_decode_and_encode_byte_for_byte() {
    let all = vectors("values.json");
    assert!(all.len() >= 81);
    for vector in &all {
        let name = vector["name"].as_str().unwrap();
        let hex = hex_of(vector, "hex");
        let value = logical(&vector["value"]);
        assert_eq!(bytes_of(&value), hex, "{name}: encoding");
        let decoded = decode_value(&hex).unwrap_or_else(|error| panic!("{name}: {error}"));
        assert_eq!(bytes_of(&decoded), hex, "{name}: decoding");
        for alternative in vector["also_decodes_from"].as_array().into_iter().flatten() {
            let other = unhex(alternative.as_str().unwrap());
            let decoded = decode_value(&other)
                .unwrap_or_else(|error| panic!("{name} {alternative}: {error}"));
            assert_eq!(
                bytes_of(&decoded),
                hex,
                "{name}: also decodes from {alternative}"
            );
        }
    }
}

/// Decodes `body` as the typed message `T` and encodes it again.
fn typed_round_trip<T: serde::de::DeserializeOwned + serde::Serialize>(body: &[u8]) -> Vec<u8> {
    encode(&decode::<T>(body).unwrap_or_else(|error| panic!("typed decode: {error}"))).unwrap()
}

#[test]
fn messages_decode_and_encode_byte_for_byte_through_typed_structs() {
    let all = vectors("messages.json");
    assert_eq!(all.len(), 55);
    for vector in &all {
        let name = vector["name"].as_str().unwrap();
        let hex = hex_of(vector, "hex");
        assert_eq!(
            bytes_of(&logical(&vector["message"])),
            hex,
            "{name}: encoding the logical message"
        );
        let kind = validate(&hex).unwrap_or_else(|error| panic!("{name}: {error}"));
        assert_eq!(kind, vector["message"]["type"].as_str().unwrap());
        let again = match kind {
            "hello" => typed_round_trip::<Hello>(&hex),
            "ping" | "tables" | "factored" | "evaluate" | "close" => typed_round_trip::<Bare>(&hex),
            "start" => typed_round_trip::<Start>(&hex),
            "sample" => typed_round_trip::<Sample>(&hex),
            "reset" => typed_round_trip::<Reset>(&hex),
            "step" | "act" => typed_round_trip::<Actions>(&hex),
            "welcome" => typed_round_trip::<Welcome>(&hex),
            "pong" | "close_reply" => typed_round_trip::<Ack>(&hex),
            "tables_reply" => typed_round_trip::<Tables>(&hex),
            "factored_reply" => typed_round_trip::<Factored>(&hex),
            "start_reply" => typed_round_trip::<Starts>(&hex),
            "sample_reply" => typed_round_trip::<Transitions>(&hex),
            "reset_reply" => typed_round_trip::<Resets>(&hex),
            "step_reply" => typed_round_trip::<Steps>(&hex),
            "observe" => typed_round_trip::<Observe>(&hex),
            "result" => typed_round_trip::<Outcome>(&hex),
            "error" => typed_round_trip::<ErrorReply>(&hex),
            other => panic!("{name}: no typed message for {other}"),
        };
        assert_eq!(again, hex, "{name}: typed round trip");
    }
}

#[test]
fn frames_write_and_read_byte_for_byte() {
    for vector in &vectors("frames.json") {
        let name = vector["name"].as_str().unwrap();
        let hex = hex_of(vector, "hex");
        let mut reader = &hex[..];
        let body = read_frame(&mut reader, MAX_FRAME)
            .unwrap()
            .expect("one frame");
        assert_eq!(body, hex[4..], "{name}: reading");
        assert!(
            read_frame(&mut reader, MAX_FRAME).unwrap().is_none(),
            "{name}: then a clean end"
        );
        if vector["message"].is_null() {
            assert_eq!(vector["body_error"], "malformed_message");
            assert_eq!(
                validate(&body).unwrap_err().code(),
                Some(ErrorCode::MalformedMessage),
                "{name}"
            );
            continue;
        }
        let mut written = Vec::new();
        write_frame(&mut written, &bytes_of(&logical(&vector["message"]))).unwrap();
        assert_eq!(written, hex, "{name}: writing");
    }
}

#[test]
fn invalid_inputs_give_the_named_errors() {
    let all = vectors("invalid.json");
    assert_eq!(all.len(), 52);
    for vector in &all {
        let name = vector["name"].as_str().unwrap();
        let hex = hex_of(vector, "hex");
        let expected = vector["error"].as_str().unwrap();
        if vector["input"] == "body" {
            assert_eq!(expected, "malformed_message");
            let error = validate(&hex).expect_err(name);
            assert!(matches!(error, Error::Decode(_)), "{name}: {error}");
            assert!(decode::<Bare>(&hex).is_err(), "{name}: typed decoding");
            continue;
        }
        let mut reader = &hex[..];
        for frame in vector["frames"].as_array().unwrap() {
            let body = read_frame(&mut reader, MAX_FRAME)
                .unwrap()
                .expect("a frame before the error");
            assert_eq!(body, unhex(frame.as_str().unwrap()), "{name}");
        }
        let error = read_frame(&mut reader, MAX_FRAME).expect_err(name);
        match expected {
            "frame_too_large" => {
                assert!(
                    matches!(error, Error::OversizedFrame { .. }),
                    "{name}: {error}"
                );
                assert_eq!(error.code(), Some(ErrorCode::FrameTooLarge));
            }
            "truncated" => assert!(matches!(error, Error::TruncatedFrame(_)), "{name}: {error}"),
            other => panic!("{name}: unknown error {other}"),
        }
        assert!(error.is_fatal(), "{name}: a broken stream ends the session");
    }
}
