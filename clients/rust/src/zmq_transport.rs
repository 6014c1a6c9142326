//! The ZeroMQ transport (SPEC.md 2.3): a DEALER socket, one frame per message, CURVE on tcp.

use std::ffi::CString;
use std::time::{Duration, Instant};

use crate::error::{Error, Result};
use crate::transport::Transport;

/// The server's CURVE public key (Z85, 40 characters).
pub const SERVER_KEY_VARIABLE: &str = "RLBENCH_SERVER_KEY";
/// This client's CURVE secret key (Z85, 40 characters).
pub const CLIENT_KEY_VARIABLE: &str = "RLBENCH_CLIENT_KEY";

/// CURVE keys for a tcp connection, as `rlbench keygen` prints them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CurveKeys {
    /// The server's public key, Z85.
    pub server_public: String,
    /// This client's secret key, Z85; its public key is derived from it.
    pub client_secret: String,
}

/// A DEALER socket connected to a server's ROUTER, with a socket monitor that reports a
/// refused handshake.
pub struct ZmqTransport {
    socket: zmq::Socket,
    monitor: zmq::Socket,
    timeout: Option<Duration>,
    _context: zmq::Context,
}

// zmq-sys 0.11 binds zmq_curve_public but does not export it; libzmq is linked through it.
extern "C" {
    fn zmq_curve_public(
        z85_public_key: *mut std::ffi::c_char,
        z85_secret_key: *const std::ffi::c_char,
    ) -> i32;
}

const HANDSHAKE_FAILURES: i32 = zmq_sys::ZMQ_EVENT_HANDSHAKE_FAILED_AUTH as i32
    | zmq_sys::ZMQ_EVENT_HANDSHAKE_FAILED_PROTOCOL as i32
    | zmq_sys::ZMQ_EVENT_HANDSHAKE_FAILED_NO_DETAIL as i32;

fn zmq_error(what: &str) -> impl Fn(zmq::Error) -> Error + '_ {
    move |error| Error::Io(std::io::Error::other(format!("{what}: {error}")))
}

fn decode_key(key: &str, name: &str) -> Result<Vec<u8>> {
    match zmq::z85_decode(key.trim()) {
        Ok(bytes) if bytes.len() == 32 => Ok(bytes),
        _ => Err(Error::Usage(format!(
            "{name} must be a CURVE key of 40 characters of Z85 text (rlbench keygen prints them)"
        ))),
    }
}

/// The public key that belongs to a Z85 secret key (`zmq_curve_public`).
///
/// # Errors
///
/// [`Error::Usage`] when `secret` is not a Z85 CURVE key.
pub fn curve_public(secret: &str) -> Result<Vec<u8>> {
    decode_key(secret, CLIENT_KEY_VARIABLE)?;
    let secret =
        CString::new(secret.trim()).map_err(|_| Error::Usage("a CURVE key holds no NUL".into()))?;
    let mut public = [0u8; 41];
    // SAFETY: both buffers are 41 bytes (40 Z85 characters and a NUL), as zmq_curve_public needs.
    let status = unsafe { zmq_curve_public(public.as_mut_ptr().cast(), secret.as_ptr()) };
    if status != 0 {
        return Err(Error::Usage(
            "this libzmq cannot derive CURVE public keys (built without CURVE)".into(),
        ));
    }
    let text = std::str::from_utf8(&public[..40])
        .map_err(|_| Error::Usage("libzmq wrote a bad key".into()))?;
    decode_key(text, "the derived public key")
}

impl ZmqTransport {
    /// Connects to `address` (`ipc://PATH` or `tcp://HOST:PORT`). `timeout` is the deadline of
    /// every reply (`None`: wait for ever); `keys` turn on CURVE.
    ///
    /// # Errors
    ///
    /// [`Error::Usage`] for malformed keys; [`Error::Io`] when ZeroMQ refuses the socket.
    pub fn connect(
        address: &str,
        timeout: Option<Duration>,
        keys: Option<&CurveKeys>,
    ) -> Result<Self> {
        let context = zmq::Context::new();
        let socket = context
            .socket(zmq::DEALER)
            .map_err(zmq_error("cannot make a DEALER socket"))?;
        socket.set_linger(0).map_err(zmq_error("ZMQ_LINGER"))?;
        if let Some(keys) = keys {
            let server = decode_key(&keys.server_public, SERVER_KEY_VARIABLE)?;
            let secret = decode_key(&keys.client_secret, CLIENT_KEY_VARIABLE)?;
            let public = curve_public(&keys.client_secret)?;
            socket
                .set_curve_serverkey(&server)
                .map_err(zmq_error("ZMQ_CURVE_SERVERKEY"))?;
            socket
                .set_curve_publickey(&public)
                .map_err(zmq_error("ZMQ_CURVE_PUBLICKEY"))?;
            socket
                .set_curve_secretkey(&secret)
                .map_err(zmq_error("ZMQ_CURVE_SECRETKEY"))?;
        }
        // inproc endpoints belong to their context, and each transport has its own.
        let endpoint = "inproc://rlbench-monitor";
        socket
            .monitor(endpoint, HANDSHAKE_FAILURES)
            .map_err(zmq_error("zmq_socket_monitor"))?;
        let monitor = context
            .socket(zmq::PAIR)
            .map_err(zmq_error("cannot make a monitor socket"))?;
        monitor
            .connect(endpoint)
            .map_err(zmq_error("cannot connect the monitor"))?;
        socket
            .connect(address)
            .map_err(|error| Error::Usage(format!("cannot connect to {address}: {error}")))?;
        Ok(ZmqTransport {
            socket,
            monitor,
            timeout,
            _context: context,
        })
    }

    fn refusal(&self) -> Error {
        let event = self.monitor.recv_multipart(0).ok().and_then(|frames| {
            frames
                .first()
                .filter(|frame| frame.len() >= 2)
                .map(|frame| u16::from_le_bytes([frame[0], frame[1]]))
        });
        let why = match event.map(u32::from) {
            Some(zmq_sys::ZMQ_EVENT_HANDSHAKE_FAILED_AUTH) => {
                "the server refused this client's CURVE key (it is not among the server's authorized keys)".to_owned()
            }
            Some(zmq_sys::ZMQ_EVENT_HANDSHAKE_FAILED_PROTOCOL) => format!(
                "the handshake failed: client and server disagree on security (a tcp server needs CURVE keys: \
                 set {SERVER_KEY_VARIABLE} and {CLIENT_KEY_VARIABLE})"
            ),
            _ => format!("the handshake failed: is {SERVER_KEY_VARIABLE} the public key of this server?"),
        };
        Error::Unauthorized(why)
    }
}

impl Transport for ZmqTransport {
    fn send(&mut self, body: &[u8]) -> Result<()> {
        self.socket.send(body, 0).map_err(zmq_error("cannot send"))
    }

    fn recv(&mut self) -> Result<Option<Vec<u8>>> {
        let deadline = self.timeout.map(|timeout| Instant::now() + timeout);
        loop {
            let wait = match deadline {
                None => -1,
                Some(deadline) => {
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        return Err(Error::Timeout(self.timeout.unwrap_or_default()));
                    }
                    i64::try_from(left.as_millis().max(1)).unwrap_or(i64::MAX)
                }
            };
            let mut items = [
                self.socket.as_poll_item(zmq::POLLIN),
                self.monitor.as_poll_item(zmq::POLLIN),
            ];
            match zmq::poll(&mut items, wait) {
                Ok(_) => {}
                Err(zmq::Error::EINTR) => continue,
                Err(error) => return Err(zmq_error("zmq_poll")(error)),
            }
            if items[0].is_readable() {
                let message = self
                    .socket
                    .recv_multipart(0)
                    .map_err(zmq_error("cannot receive"))?;
                if message.len() != 1 {
                    return Err(Error::Decode(format!(
                        "a reply of {} ZeroMQ frames; one is one message",
                        message.len()
                    )));
                }
                return Ok(message.into_iter().next());
            }
            if items[1].is_readable() {
                return Err(self.refusal());
            }
        }
    }
}
