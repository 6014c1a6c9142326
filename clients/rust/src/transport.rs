//! Transports: whole message bodies in and out (SPEC.md 2).

use std::fs::File;
use std::io::{BufReader, Read, Write};
use std::os::fd::{FromRawFd, OwnedFd, RawFd};

use crate::error::{Error, Result};
use crate::wire::{read_frame, write_frame, MAX_FRAME};

/// What a session needs from a connection (`Send`, so a session may move between threads).
pub trait Transport: Send {
    /// Sends one message body.
    ///
    /// # Errors
    ///
    /// [`Error::ConnectionClosed`] when the peer is gone, or an I/O error.
    fn send(&mut self, body: &[u8]) -> Result<()>;

    /// Receives one message body; `None` when the peer closed the connection cleanly.
    ///
    /// # Errors
    ///
    /// A truncated or oversized frame, a deadline passed, a refused handshake, or an I/O error.
    fn recv(&mut self) -> Result<Option<Vec<u8>>>;
}

/// Length-prefixed frames over any byte stream (SPEC.md 2.1): pipes, or in tests a `Cursor`.
pub struct StreamTransport<R, W> {
    reader: R,
    writer: W,
    max_frame: usize,
}

impl<R: Read, W: Write> StreamTransport<R, W> {
    /// Frames read from `reader` and written to `writer`, with the 64 MiB frame limit.
    pub fn new(reader: R, writer: W) -> Self {
        StreamTransport {
            reader,
            writer,
            max_frame: MAX_FRAME,
        }
    }
}

impl<R: Read + Send, W: Write + Send> Transport for StreamTransport<R, W> {
    fn send(&mut self, body: &[u8]) -> Result<()> {
        write_frame(&mut self.writer, body)
    }

    fn recv(&mut self) -> Result<Option<Vec<u8>>> {
        read_frame(&mut self.reader, self.max_frame)
    }
}

/// Frames over two inherited pipe ends.
pub type PipeTransport = StreamTransport<BufReader<File>, File>;

/// Parses `fd:R,W` into its two descriptors.
///
/// # Errors
///
/// [`Error::Usage`] for any other form.
pub fn parse_fd_address(address: &str) -> Result<(RawFd, RawFd)> {
    let usage = || {
        Error::Usage(format!(
            "malformed rlbench address {address:?}; expected fd:READ_FD,WRITE_FD"
        ))
    };
    let rest = address.strip_prefix("fd:").ok_or_else(usage)?;
    let (read, write) = rest.split_once(',').ok_or_else(usage)?;
    let parse = |text: &str| {
        text.parse::<RawFd>()
            .ok()
            .filter(|&fd| fd >= 0)
            .ok_or_else(usage)
    };
    Ok((parse(read)?, parse(write)?))
}

/// Takes ownership of the descriptors of an `fd:R,W` address.
///
/// # Errors
///
/// [`Error::Usage`] for a malformed address or descriptors that are not open.
pub fn pipe_transport(address: &str) -> Result<PipeTransport> {
    let (read, write) = parse_fd_address(address)?;
    for fd in [read, write] {
        // SAFETY: fcntl(F_GETFD) only queries the descriptor's flags.
        if unsafe { libc::fcntl(fd, libc::F_GETFD) } < 0 {
            return Err(Error::Usage(format!(
                "{address}: descriptor {fd} is not open"
            )));
        }
    }
    // SAFETY: the runner hands these descriptors to this process for the session alone
    // (SPEC.md 2.2), so nothing else owns them; they were just checked to be open.
    let (reader, writer) = unsafe { (OwnedFd::from_raw_fd(read), OwnedFd::from_raw_fd(write)) };
    Ok(StreamTransport::new(
        BufReader::with_capacity(1 << 16, File::from(reader)),
        File::from(writer),
    ))
}
