//! Pseudo-terminal pairs for the serial-link tests: the master side is
//! the test's, the slave's path is what a process under test opens as its
//! serial device.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::time::{Duration, Instant};

/// A pseudo-terminal pair: the master (ours) and the slave's path. The
/// slave stays open here too, so that the master never reads EIO while the
/// process on the slave side is down.
pub struct Pty {
    /// The test's end.
    pub master: OwnedFd,
    _slave: OwnedFd,
    /// The slave's path (`/dev/pts/N`).
    pub path: String,
}

/// A new pair: the slave in raw mode, the master non-blocking.
pub fn pty() -> Pty {
    let (mut m, mut s) = (0, 0);
    let mut name = [0 as libc::c_char; 128];
    // SAFETY: valid pointers; openpty fills the two fds and the name.
    let r = unsafe {
        libc::openpty(
            &mut m,
            &mut s,
            name.as_mut_ptr(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    assert_eq!(r, 0, "openpty: {}", std::io::Error::last_os_error());
    // SAFETY: fds just returned by openpty, owned from here on.
    let (master, slave) = unsafe { (OwnedFd::from_raw_fd(m), OwnedFd::from_raw_fd(s)) };
    // Raw mode on the slave (no echo, no line discipline), non-blocking
    // master.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        libc::tcgetattr(slave.as_raw_fd(), &mut t);
        libc::cfmakeraw(&mut t);
        libc::tcsetattr(slave.as_raw_fd(), libc::TCSANOW, &t);
        let fl = libc::fcntl(master.as_raw_fd(), libc::F_GETFL);
        libc::fcntl(master.as_raw_fd(), libc::F_SETFL, fl | libc::O_NONBLOCK);
    }
    // SAFETY: name is NUL-terminated by openpty.
    let path = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }
        .to_string_lossy()
        .into_owned();
    Pty {
        master,
        _slave: slave,
        path,
    }
}

/// Reads what `fd` has now (0 when nothing).
pub fn read_fd(fd: &OwnedFd, buf: &mut [u8]) -> usize {
    // SAFETY: valid fd and buffer.
    let n = unsafe { libc::read(fd.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len()) };
    n.max(0) as usize
}

/// Writes all of `bytes`, retrying for at most 200 ms.
pub fn write_fd(fd: &OwnedFd, bytes: &[u8]) {
    let mut off = 0;
    let t0 = Instant::now();
    while off < bytes.len() && t0.elapsed() < Duration::from_millis(200) {
        // SAFETY: valid fd and buffer.
        let n = unsafe {
            libc::write(
                fd.as_raw_fd(),
                bytes[off..].as_ptr().cast(),
                bytes.len() - off,
            )
        };
        if n > 0 {
            off += n as usize;
        } else {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}
