//! The error type: one variant per error code of SPEC.md section 8, plus the failures a client
//! meets on its own side.

use std::fmt;
use std::time::Duration;

/// The error codes of SPEC.md section 8.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorCode {
    MalformedMessage,
    FrameTooLarge,
    UnknownMessage,
    InvalidArgument,
    OutOfRange,
    ProtocolMismatch,
    AccessUnavailable,
    AccessDenied,
    BudgetExhausted,
    OutOfSequence,
    LimitExceeded,
    InternalError,
    ServerClosing,
    Unauthorized,
}

const CODES: [(ErrorCode, &str); 14] = [
    (ErrorCode::MalformedMessage, "malformed_message"),
    (ErrorCode::FrameTooLarge, "frame_too_large"),
    (ErrorCode::UnknownMessage, "unknown_message"),
    (ErrorCode::InvalidArgument, "invalid_argument"),
    (ErrorCode::OutOfRange, "out_of_range"),
    (ErrorCode::ProtocolMismatch, "protocol_mismatch"),
    (ErrorCode::AccessUnavailable, "access_unavailable"),
    (ErrorCode::AccessDenied, "access_denied"),
    (ErrorCode::BudgetExhausted, "budget_exhausted"),
    (ErrorCode::OutOfSequence, "out_of_sequence"),
    (ErrorCode::LimitExceeded, "limit_exceeded"),
    (ErrorCode::InternalError, "internal_error"),
    (ErrorCode::ServerClosing, "server_closing"),
    (ErrorCode::Unauthorized, "unauthorized"),
];

impl ErrorCode {
    /// The code as it travels: `"budget_exhausted"`, ...
    pub fn as_str(self) -> &'static str {
        CODES
            .iter()
            .find(|(code, _)| *code == self)
            .map(|(_, name)| *name)
            .expect("every code is listed")
    }

    /// The code named `name`, if version 1 defines it.
    pub fn from_name(name: &str) -> Option<ErrorCode> {
        CODES
            .iter()
            .find(|(_, text)| *text == name)
            .map(|(code, _)| *code)
    }

    /// Whether SPEC.md marks the code fatal.
    pub fn is_fatal(self) -> bool {
        matches!(
            self,
            ErrorCode::FrameTooLarge
                | ErrorCode::ProtocolMismatch
                | ErrorCode::AccessUnavailable
                | ErrorCode::ServerClosing
                | ErrorCode::Unauthorized
        )
    }
}

impl fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What an `error` reply said.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServerError {
    /// The server's explanation, naming the offending field or rule.
    pub message: String,
    /// Whether the server closed the session after this reply.
    pub fatal: bool,
    /// The type of the request it answers (`None` when the request could not be decoded).
    pub in_reply_to: Option<String>,
}

/// Every failure of this crate.
#[derive(Debug)]
pub enum Error {
    MalformedMessage(ServerError),
    FrameTooLarge(ServerError),
    UnknownMessage(ServerError),
    InvalidArgument(ServerError),
    OutOfRange(ServerError),
    ProtocolMismatch(ServerError),
    AccessUnavailable(ServerError),
    AccessDenied(ServerError),
    BudgetExhausted(ServerError),
    OutOfSequence(ServerError),
    LimitExceeded(ServerError),
    InternalError(ServerError),
    ServerClosing(ServerError),
    /// An error reply with a code this version does not define (non-fatal unless it says so).
    OtherCode {
        code: String,
        error: ServerError,
    },
    /// The transport refused this client's handshake (wrong or missing CURVE keys).
    Unauthorized(String),
    /// The peer closed the connection, or this session was closed before.
    ConnectionClosed(String),
    /// The stream ended inside a frame.
    TruncatedFrame(String),
    /// A received length prefix exceeds the frame limit; the body was not read.
    OversizedFrame {
        length: u64,
        limit: usize,
    },
    /// No reply came within the deadline; the connection has been given up.
    Timeout(Duration),
    /// Reading or writing the transport failed.
    Io(std::io::Error),
    /// A received body is not a valid message, or not the message it should be.
    Decode(String),
    /// A bad argument to this library: an unsupported address, a malformed key, ...
    Usage(String),
}

/// `Result` with this crate's error.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// The error for an `error` reply.
    pub fn from_reply(code: &str, error: ServerError) -> Error {
        let Some(known) = ErrorCode::from_name(code) else {
            return Error::OtherCode {
                code: code.to_owned(),
                error,
            };
        };
        match known {
            ErrorCode::MalformedMessage => Error::MalformedMessage(error),
            ErrorCode::FrameTooLarge => Error::FrameTooLarge(error),
            ErrorCode::UnknownMessage => Error::UnknownMessage(error),
            ErrorCode::InvalidArgument => Error::InvalidArgument(error),
            ErrorCode::OutOfRange => Error::OutOfRange(error),
            ErrorCode::ProtocolMismatch => Error::ProtocolMismatch(error),
            ErrorCode::AccessUnavailable => Error::AccessUnavailable(error),
            ErrorCode::AccessDenied => Error::AccessDenied(error),
            ErrorCode::BudgetExhausted => Error::BudgetExhausted(error),
            ErrorCode::OutOfSequence => Error::OutOfSequence(error),
            ErrorCode::LimitExceeded => Error::LimitExceeded(error),
            ErrorCode::InternalError => Error::InternalError(error),
            ErrorCode::ServerClosing => Error::ServerClosing(error),
            ErrorCode::Unauthorized => Error::Unauthorized(error.message),
        }
    }

    /// The SPEC.md code of this error. Locally detected failures map to the code a server
    /// would use for them (`Decode` to `malformed_message`, `OversizedFrame` to
    /// `frame_too_large`); `None` for a closed connection, a timeout, I/O, usage or an
    /// unknown code.
    pub fn code(&self) -> Option<ErrorCode> {
        Some(match self {
            Error::MalformedMessage(_) | Error::Decode(_) => ErrorCode::MalformedMessage,
            Error::FrameTooLarge(_) | Error::OversizedFrame { .. } => ErrorCode::FrameTooLarge,
            Error::UnknownMessage(_) => ErrorCode::UnknownMessage,
            Error::InvalidArgument(_) => ErrorCode::InvalidArgument,
            Error::OutOfRange(_) => ErrorCode::OutOfRange,
            Error::ProtocolMismatch(_) => ErrorCode::ProtocolMismatch,
            Error::AccessUnavailable(_) => ErrorCode::AccessUnavailable,
            Error::AccessDenied(_) => ErrorCode::AccessDenied,
            Error::BudgetExhausted(_) => ErrorCode::BudgetExhausted,
            Error::OutOfSequence(_) => ErrorCode::OutOfSequence,
            Error::LimitExceeded(_) => ErrorCode::LimitExceeded,
            Error::InternalError(_) => ErrorCode::InternalError,
            Error::ServerClosing(_) => ErrorCode::ServerClosing,
            Error::Unauthorized(_) => ErrorCode::Unauthorized,
            Error::OtherCode { .. }
            | Error::ConnectionClosed(_)
            | Error::TruncatedFrame(_)
            | Error::Timeout(_)
            | Error::Io(_)
            | Error::Usage(_) => return None,
        })
    }

    /// What the server said, for errors that came in an `error` reply.
    pub fn server_error(&self) -> Option<&ServerError> {
        match self {
            Error::MalformedMessage(e)
            | Error::FrameTooLarge(e)
            | Error::UnknownMessage(e)
            | Error::InvalidArgument(e)
            | Error::OutOfRange(e)
            | Error::ProtocolMismatch(e)
            | Error::AccessUnavailable(e)
            | Error::AccessDenied(e)
            | Error::BudgetExhausted(e)
            | Error::OutOfSequence(e)
            | Error::LimitExceeded(e)
            | Error::InternalError(e)
            | Error::ServerClosing(e)
            | Error::OtherCode { error: e, .. } => Some(e),
            _ => None,
        }
    }

    /// Whether the session is over: a fatal error reply, or a broken connection.
    pub fn is_fatal(&self) -> bool {
        match self {
            Error::Decode(_) | Error::Usage(_) => false,
            other => other.server_error().is_none_or(|error| error.fatal),
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(error) = self.server_error() {
            let code = match self {
                Error::OtherCode { code, .. } => code.as_str(),
                other => other.code().map_or("error", ErrorCode::as_str),
            };
            let fatal = if error.fatal { " (fatal)" } else { "" };
            return write!(f, "server error {code}{fatal}: {}", error.message);
        }
        match self {
            Error::Unauthorized(why) => write!(f, "unauthorized: {why}"),
            Error::ConnectionClosed(why) => write!(f, "connection closed: {why}"),
            Error::TruncatedFrame(why) => write!(f, "truncated frame: {why}"),
            Error::OversizedFrame { length, limit } => {
                write!(f, "frame too large: a length prefix of {length} bytes exceeds the {limit}-byte limit")
            }
            Error::Timeout(deadline) => write!(
                f,
                "no reply within {deadline:?}; the connection was given up"
            ),
            Error::Io(error) => write!(f, "I/O error: {error}"),
            Error::Decode(why) => write!(f, "undecodable message: {why}"),
            Error::Usage(why) => f.write_str(why),
            _ => unreachable!("server errors are written above"),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Io(error) => Some(error),
            _ => None,
        }
    }
}

impl From<std::io::Error> for Error {
    fn from(error: std::io::Error) -> Self {
        match error.kind() {
            std::io::ErrorKind::BrokenPipe | std::io::ErrorKind::ConnectionReset => {
                Error::ConnectionClosed(format!("the server went away: {error}"))
            }
            _ => Error::Io(error),
        }
    }
}
