//! Laser range finder protocols. [`scip`] is the Hokuyo SCIP 2.0 codec: pure functions
//! over bytes (commands out, replies in, checksums verified), with no I/O, so the same
//! code serves a serial port, a TCP socket or a recorded capture.

pub mod acquisition;
pub mod client;
pub mod emulator;
#[cfg(unix)]
pub mod pty;
pub mod scip;
