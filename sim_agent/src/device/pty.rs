//! Pseudo-terminals: the emulator's end of a serial line ([`Pty`]), and a host's way of
//! opening one as it would open a real serial port ([`open_serial`]).
//!
//! Both ends are raw (`cfmakeraw`): no echo, no line editing, no CR/LF translation, 8 data
//! bits, so every byte passes unchanged. The line speed is only a number in the slave's
//! termios (a pty has no clock); the emulator reads it back to emulate a baud mismatch
//! (see [`crate::device::uart`]).

use std::ffi::OsString;
use std::fs::File;
use std::io;
use std::os::fd::{AsFd, BorrowedFd, OwnedFd};
use std::os::unix::ffi::OsStringExt;
use std::path::{Path, PathBuf};

use rustix::fs::{Mode, OFlags};
use rustix::pty::OpenptFlags;
use rustix::termios::OptionalActions;

/// A pseudo-terminal pair: the master, non-blocking, for the emulated device, and the path
/// of the slave (`/dev/pts/N`) for the host.
///
/// The pair also holds the slave open itself. Without that, the master reads `EIO` whenever
/// no host has the slave open (before the first host opens it, and each time a host closes
/// it), and a device would have to tell "no host" from a real error. With it, a master read
/// just finds no bytes (`EAGAIN`), as a UART nobody talks to. The cost: bytes the device
/// sends while no host is attached wait in the slave's input queue (4 KiB at most, then the
/// device's writes are dropped), so a host should flush its input (`tcflush(TCIFLUSH)`)
/// after it opens the port, as it would on a real UART with a stale FIFO.
#[derive(Debug)]
pub struct Pty {
    master: OwnedFd,
    /// Never read or written: held so that the master never sees a hang-up (above).
    slave: OwnedFd,
    path: PathBuf,
}

impl Pty {
    /// A new pair, the slave raw at `baud` (bits per second).
    pub fn open(baud: u32) -> io::Result<Pty> {
        let master =
            rustix::pty::openpt(OpenptFlags::RDWR | OpenptFlags::NOCTTY | OpenptFlags::CLOEXEC)?;
        rustix::pty::grantpt(&master)?;
        rustix::pty::unlockpt(&master)?;
        let name = rustix::pty::ptsname(&master, Vec::new())?;
        let path = PathBuf::from(OsString::from_vec(name.into_bytes()));
        set_nonblocking(&master)?;
        let slave = rustix::fs::open(
            &path,
            OFlags::RDWR | OFlags::NOCTTY | OFlags::CLOEXEC | OFlags::NONBLOCK,
            Mode::empty(),
        )?;
        configure_raw(&slave, baud)?;
        Ok(Pty { master, slave, path })
    }

    /// The master: what the device reads and writes (non-blocking).
    pub fn master(&self) -> BorrowedFd<'_> {
        self.master.as_fd()
    }

    /// The slave's path, which the host opens.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The line speed the slave is configured for now, bits per second: the host's, once it
    /// has set its own (on Linux the master's termios are the slave's).
    pub fn line_speed(&self) -> io::Result<u32> {
        Ok(rustix::termios::tcgetattr(&self.master)?.output_speed())
    }

    /// Sets the slave's line speed, as a host would (for tests).
    pub fn set_line_speed(&self, baud: u32) -> io::Result<()> {
        set_speed(&self.slave, baud)
    }
}

/// Opens the serial port (or pty slave) at `path` as a host does: read-write, not as a
/// controlling terminal, non-blocking (a read with nothing to read fails with
/// [`io::ErrorKind::WouldBlock`]), raw at `baud`.
pub fn open_serial(path: &Path, baud: u32) -> io::Result<File> {
    let fd = rustix::fs::open(
        path,
        OFlags::RDWR | OFlags::NOCTTY | OFlags::CLOEXEC | OFlags::NONBLOCK,
        Mode::empty(),
    )?;
    configure_raw(&fd, baud)?;
    Ok(File::from(fd))
}

/// Puts the terminal `fd` in raw mode (`cfmakeraw`) at `baud`, at once.
pub fn configure_raw(fd: impl AsFd, baud: u32) -> io::Result<()> {
    let mut termios = rustix::termios::tcgetattr(&fd)?;
    termios.make_raw();
    termios.set_speed(baud)?;
    rustix::termios::tcsetattr(&fd, OptionalActions::Now, &termios)?;
    Ok(())
}

/// Sets the line speed of the terminal `fd` (both directions), leaving the rest as it is.
pub fn set_speed(fd: impl AsFd, baud: u32) -> io::Result<()> {
    let mut termios = rustix::termios::tcgetattr(&fd)?;
    termios.set_speed(baud)?;
    rustix::termios::tcsetattr(&fd, OptionalActions::Now, &termios)?;
    Ok(())
}

/// Makes `fd`'s reads and writes non-blocking.
pub fn set_nonblocking(fd: impl AsFd) -> io::Result<()> {
    let flags = rustix::fs::fcntl_getfl(&fd)?;
    rustix::fs::fcntl_setfl(&fd, flags | OFlags::NONBLOCK)?;
    Ok(())
}

/// Reads what `fd` has now without waiting: `Ok(0)` when nothing has arrived (`EAGAIN`).
pub fn read_now(fd: impl AsFd, buf: &mut [u8]) -> io::Result<usize> {
    match rustix::io::read(&fd, buf) {
        Ok(n) => Ok(n),
        Err(rustix::io::Errno::AGAIN | rustix::io::Errno::INTR) => Ok(0),
        Err(error) => Err(error.into()),
    }
}

/// Writes what `fd` takes now without waiting; returns how many bytes (0 when it takes none).
pub fn write_now(fd: impl AsFd, bytes: &[u8]) -> io::Result<usize> {
    match rustix::io::write(&fd, bytes) {
        Ok(n) => Ok(n),
        Err(rustix::io::Errno::AGAIN | rustix::io::Errno::INTR) => Ok(0),
        Err(error) => Err(error.into()),
    }
}
