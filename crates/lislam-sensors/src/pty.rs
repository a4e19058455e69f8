//! The emulator on a pseudo-terminal: the serial path of a USB unit (URG-04LX,
//! UG01 on `/dev/ttyACM0`) without the unit. Clients open the slave side like any serial
//! port; the emulator answers on the master side.

use crate::emulator::{serve, Emulator, ScanFeed, ServeOptions};
use nix::fcntl::{fcntl, FcntlArg, OFlag};
use nix::poll::{poll, PollFd, PollFlags, PollTimeout};
use nix::sys::termios::{cfmakeraw, tcgetattr, tcsetattr, SetArg};
use std::fs::File;
use std::io::{ErrorKind, Read, Write};
use std::os::fd::{AsFd, OwnedFd};
use std::path::{Path, PathBuf};

/// A pseudo-terminal whose slave side a client opens as a serial device.
pub struct Pty {
    master: File,
    /// Held open so that a client closing the device does not end the session: a real
    /// unit stays powered when a program lets go of its port.
    _slave: OwnedFd,
    path: PathBuf,
}

fn io(e: nix::Error) -> std::io::Error {
    std::io::Error::from_raw_os_error(e as i32)
}

impl Pty {
    /// Opens a pseudo-terminal in raw mode (no echo, no line editing, no CR/LF
    /// translation: bytes pass as on a USB CDC-ACM port).
    pub fn open() -> std::io::Result<Self> {
        let pair = nix::pty::openpty(None, None).map_err(io)?;
        let mut t = tcgetattr(&pair.slave).map_err(io)?;
        cfmakeraw(&mut t);
        tcsetattr(&pair.slave, SetArg::TCSANOW, &t).map_err(io)?;
        let path = nix::unistd::ttyname(&pair.slave).map_err(io)?;
        // Writes never block: with nobody reading, a unit's bytes are lost, not queued.
        fcntl(&pair.master, FcntlArg::F_SETFL(OFlag::O_NONBLOCK)).map_err(io)?;
        Ok(Self {
            master: File::from(pair.master),
            _slave: pair.slave,
            path,
        })
    }

    /// The device a client opens (`/dev/pts/N`).
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Read for Pty {
    /// Waits up to 2 ms for bytes; none is `WouldBlock`, never end of file (clients come
    /// and go on a serial line).
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let mut fds = [PollFd::new(self.master.as_fd(), PollFlags::POLLIN)];
        let ready = poll(&mut fds, PollTimeout::from(2u8)).map_err(io)?;
        if ready == 0 {
            return Err(ErrorKind::WouldBlock.into());
        }
        match self.master.read(buf) {
            Ok(0) => Err(ErrorKind::WouldBlock.into()),
            r => r,
        }
    }
}

impl Write for Pty {
    /// Writes what the terminal takes and drops the rest, as a unit whose host has
    /// stopped reading loses its scans.
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match self.master.write(buf) {
            Err(e) if e.kind() == ErrorKind::WouldBlock => Ok(buf.len()),
            r => r,
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Serves `emu` on `pty` until an error (or forever): one unit, powered on once, for
/// every client that opens the device in turn.
pub fn serve_pty<F: ScanFeed>(
    pty: Pty,
    emu: &mut Emulator<F>,
    options: ServeOptions,
) -> std::io::Result<()> {
    serve(pty, emu, options)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::client::ScipClient;
    use crate::emulator::{Faults, SensorProfile};
    use crate::scip::Encoding;

    #[test]
    fn a_client_on_the_slave_device_gets_scans() {
        let pty = Pty::open().unwrap();
        let path = pty.path().to_path_buf();
        std::thread::spawn(move || {
            let mut k = 0u32;
            let feed = move || {
                k += 1;
                Some(vec![2000 + k; 682])
            };
            let mut emu = Emulator::new(SensorProfile::urg_04lx(), feed, Faults::default());
            serve_pty(pty, &mut emu, ServeOptions::default())
        });
        // Twice, as two programs opening the port one after the other.
        for _ in 0..2 {
            let dev = OpenSlave(
                std::fs::OpenOptions::new()
                    .read(true)
                    .write(true)
                    .open(&path)
                    .unwrap(),
            );
            let mut c = ScipClient::new(dev, 2000);
            let info = c.handshake().unwrap();
            assert_eq!(info.spec.amax, 725);
            c.start_stream(&info, Encoding::Three).unwrap();
            let a = c.next_scan().unwrap();
            let b = c.next_scan().unwrap();
            assert_eq!(b.values[0], a.values[0] + 1);
            assert_eq!(b.time_ms - a.time_ms, 100);
            c.stop().unwrap();
        }
    }

    /// The slave device, read with a short timeout as a serial port is.
    struct OpenSlave(File);

    impl Read for OpenSlave {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            let mut fds = [PollFd::new(self.0.as_fd(), PollFlags::POLLIN)];
            if poll(&mut fds, PollTimeout::from(50u8)).map_err(io)? == 0 {
                return Err(ErrorKind::TimedOut.into());
            }
            self.0.read(buf)
        }
    }

    impl Write for OpenSlave {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.write(buf)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            self.0.flush()
        }
    }
}
