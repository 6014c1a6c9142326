//! Bad server input, from a fake server: every case is an error, never a panic.

use std::io::{Cursor, Write};
use std::path::PathBuf;

use proptest::prelude::*;
use rlbench::messages::Welcome;
use rlbench::transport::StreamTransport;
use rlbench::wire::{decode, decode_value, read_frame, validate, MAX_FRAME};
use rlbench::{Error, ErrorCode, Session};

fn message_vector(name: &str) -> Vec<u8> {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../protocol/vectors/messages.json");
    let document: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let vector = document["vectors"]
        .as_array()
        .unwrap()
        .iter()
        .find(|v| v["name"] == name)
        .expect(name)
        .clone();
    let hex = vector["hex"].as_str().unwrap();
    (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
        .collect()
}

fn frame(body: &[u8]) -> Vec<u8> {
    let mut bytes = (body.len() as u32).to_be_bytes().to_vec();
    bytes.extend_from_slice(body);
    bytes
}

/// A session whose server says `welcome_discrete` and then exactly `rest`.
fn session_then(rest: &[u8]) -> Session {
    let mut stream = frame(&message_vector("welcome_discrete"));
    stream.extend_from_slice(rest);
    let transport = StreamTransport::new(Cursor::new(stream), std::io::sink());
    Session::over(Box::new(transport), "explicit", None).expect("the fake welcome is accepted")
}

#[test]
fn a_truncated_frame_closes_the_session() {
    let mut session = session_then(&[0, 0, 0, 100, 0x81, 0xa4]);
    let error = session.ping().unwrap_err();
    assert!(matches!(error, Error::TruncatedFrame(_)), "{error}");
    assert!(session.is_closed());
    assert!(matches!(session.ping(), Err(Error::ConnectionClosed(_))));
}

#[test]
fn a_truncated_header_closes_the_session() {
    let mut session = session_then(&[0, 0]);
    assert!(matches!(session.tables(), Err(Error::TruncatedFrame(_))));
}

#[test]
fn an_oversized_header_is_refused_without_reading_the_body() {
    let mut stream = Cursor::new(vec![0xff, 0xff, 0xff, 0xff, 1, 2, 3]);
    let error = read_frame(&mut stream, MAX_FRAME).unwrap_err();
    assert!(
        matches!(
            error,
            Error::OversizedFrame {
                length: 0xffff_ffff,
                ..
            }
        ),
        "{error}"
    );
    assert_eq!(stream.position(), 4, "not one body byte read");
    let mut session = session_then(&[0x04, 0, 0, 1]);
    let error = session.ping().unwrap_err();
    assert_eq!(error.code(), Some(ErrorCode::FrameTooLarge));
    assert!(error.is_fatal() && session.is_closed());
}

#[test]
fn garbage_bodies_are_decode_errors() {
    for garbage in [
        &b""[..],
        b"\xc1",
        b"{\"type\": \"pong\"}",
        b"\x93\x01\x02\x03",
        b"\x81\xa4type\x07",
        b"\x82\xa4type\xa4pong\xa4type\xa4pong",
    ] {
        let mut session = session_then(&frame(garbage));
        let error = session.ping().unwrap_err();
        assert!(matches!(error, Error::Decode(_)), "{garbage:?}: {error}");
        assert_eq!(error.code(), Some(ErrorCode::MalformedMessage));
    }
}

#[test]
fn an_unexpected_reply_type_is_an_error() {
    let mut session = session_then(&frame(&message_vector("pong")));
    let error = session.tables().unwrap_err();
    assert!(
        matches!(&error, Error::Decode(why) if why.contains("tables_reply")),
        "{error}"
    );
}

#[test]
fn a_reply_missing_fields_is_an_error() {
    let sample_reply = b"\x81\xa4type\xacsample_reply";
    let mut session = session_then(&frame(sample_reply));
    let states = rlbench::Batch::from(rlbench::Array::vector(vec![0i64]));
    assert!(matches!(
        session.sample(&states, &states, None),
        Err(Error::Decode(_))
    ));
}

#[test]
fn a_clean_end_of_stream_is_a_closed_connection() {
    let mut session = session_then(&[]);
    assert!(matches!(session.ping(), Err(Error::ConnectionClosed(_))));
    assert!(session.is_closed());
}

#[test]
fn an_unknown_error_code_is_a_non_fatal_error() {
    let reply = b"\x85\xa4type\xa5error\xa4code\xa8new_code\xa7message\xa2hm\xa5fatal\xc2\xabin_reply_to\xa4ping";
    let mut session = session_then(&frame(reply));
    let error = session.ping().unwrap_err();
    assert!(
        matches!(&error, Error::OtherCode { code, .. } if code == "new_code"),
        "{error}"
    );
    assert!(!error.is_fatal() && !session.is_closed());
}

#[test]
fn a_welcome_with_an_unknown_space_kind_is_refused() {
    let welcome = message_vector("welcome_discrete");
    let needle = b"\xa8discrete";
    let at = welcome
        .windows(needle.len())
        .position(|w| w == needle)
        .unwrap();
    let mut changed = welcome.clone();
    changed[at + 1..at + needle.len()].copy_from_slice(b"discrets");
    let transport = StreamTransport::new(Cursor::new(frame(&changed)), std::io::sink());
    let error = Session::over(Box::new(transport), "explicit", None)
        .err()
        .unwrap();
    assert!(
        matches!(&error, Error::Decode(why) if why.contains("unknown space kind")),
        "{error}"
    );
}

#[test]
fn bad_bytes_through_a_real_pipe() {
    let (reader, mut writer) = std::io::pipe().unwrap();
    writer
        .write_all(&frame(&message_vector("welcome_discrete")))
        .unwrap();
    writer.write_all(&[0, 0, 0, 9, 1, 2, 3]).unwrap();
    drop(writer);
    let transport = StreamTransport::new(reader, std::io::sink());
    let mut session = Session::over(Box::new(transport), "explicit", None).unwrap();
    assert!(matches!(session.ping(), Err(Error::TruncatedFrame(_))));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]

    #[test]
    fn decoding_arbitrary_bytes_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
        let _ = validate(&bytes);
        let _ = decode_value(&bytes);
        let _ = decode::<Welcome>(&bytes);
        let _ = read_frame(&mut &bytes[..], MAX_FRAME);
    }

    #[test]
    fn decoding_damaged_messages_never_panics(index in 0usize..4096, byte in any::<u8>(), cut in 0usize..4096) {
        let mut body = message_vector(if index % 2 == 0 { "welcome_box" } else { "tables_reply" });
        let at = index % body.len();
        body[at] = byte;
        body.truncate(body.len() - cut % 3);
        let _ = decode::<Welcome>(&body);
        let _ = decode::<rlbench::messages::Tables>(&body);
        let _ = decode_value(&body);
        let mut session = session_then(&frame(&body));
        let _ = session.tables();
    }
}

#[test]
fn a_reply_to_another_request_gives_up_the_stream() {
    let mut session = session_then(&frame(b"\x82\xa4type\xa4pong\xa2id\x09"));
    let error = session.ping().unwrap_err();
    assert!(
        matches!(&error, Error::Decode(why) if why.contains("another request")),
        "{error}"
    );
    assert!(session.is_closed());
}

#[test]
fn sessions_may_move_between_threads() {
    fn sendable<T: Send>() {}
    sendable::<Session>();
}
