//! Every file the command line reads or writes goes through here
//! (`docs/input-surfaces.md`, "Files the tools read and write"): an input is
//! opened, then accepted only if the opened file is a regular file of at most
//! its kind's cap, and read with that bound; an output path that exists and
//! is not a regular file is refused, and the output is written atomically
//! (a temporary file in the same directory, fsync, rename, fsync of the
//! directory), so a reader never sees half a file.
//!
//! The exception is the flight log, which `dreamflow loop` / `run` write
//! streaming to whatever path they are given, including a device (a test
//! writes it to `/dev/full`).

use dreamflow_common::AlignedBuf;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// Largest weight file read (bytes).
pub const MAX_WEIGHTS_BYTES: u64 = 256 << 20;
/// Largest flight log `dreamflow replay` reads (bytes).
pub const MAX_LOG_BYTES: u64 = 4 << 30;
/// Largest `stages` input (safetensors) read (bytes).
pub const MAX_STAGE_INPUTS_BYTES: u64 = 1 << 30;
/// Largest map-datagram capture `maps decode` reads (bytes).
pub const MAX_DATAGRAM_FILE_BYTES: u64 = 64 << 20;
/// Largest command file `sim export` reads (bytes).
pub const MAX_COMMANDS_BYTES: u64 = 1 << 30;

/// Reads `path` (a `kind` such as "weight file"): only a regular file of at
/// most `cap` bytes, read with that bound. Errors are one line naming the
/// path.
pub fn read_capped(path: &Path, cap: u64, kind: &str) -> Result<Vec<u8>, String> {
    let name = path.display();
    let f =
        std::fs::File::open(path).map_err(|e| format!("{name}: cannot read the {kind}: {e}"))?;
    let meta = f
        .metadata()
        .map_err(|e| format!("{name}: cannot read the {kind}: {e}"))?;
    if !meta.is_file() {
        return Err(format!("{name}: {kind} is not a regular file"));
    }
    let too_big =
        |len: u64| format!("{name}: {kind} of {len} bytes is larger than the cap of {cap} bytes");
    if meta.len() > cap {
        return Err(too_big(meta.len()));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    f.take(cap + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("{name}: cannot read the {kind}: {e}"))?;
    if bytes.len() as u64 > cap {
        return Err(too_big(bytes.len() as u64));
    }
    Ok(bytes)
}

/// Reads a weight file ([`MAX_WEIGHTS_BYTES`]) into an aligned buffer.
pub fn read_weights(path: &Path) -> Result<AlignedBuf, String> {
    read_capped(path, MAX_WEIGHTS_BYTES, "weight file").map(|b| AlignedBuf::new(&b))
}

/// Refuses an output path that exists and is not a regular file (a
/// directory, a device, a FIFO, a socket).
pub fn check_output(path: &Path) -> Result<(), String> {
    match std::fs::metadata(path) {
        Ok(m) if !m.is_file() => Err(format!(
            "{}: output is not a regular file (refused)",
            path.display()
        )),
        _ => Ok(()),
    }
}

/// Writes `bytes` to `path` atomically: refused if `path` exists and is not
/// a regular file; written to a temporary file beside it, fsynced, renamed
/// over `path`, and the directory fsynced. On error no temporary file is
/// left and `path` is untouched.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), String> {
    write_atomic_with(path, |tmp| {
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(tmp)?;
        f.write_all(bytes)
    })
}

/// As [`write_atomic`], for a writer that takes a path (`write` creates the
/// temporary file it is given and fills it).
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&Path) -> std::io::Result<()>,
) -> Result<(), String> {
    check_output(path)?;
    let tmp = temp_path(path)?;
    let result = (|| -> std::io::Result<()> {
        write(&tmp)?;
        std::fs::OpenOptions::new()
            .write(true)
            .open(&tmp)?
            .sync_all()?;
        std::fs::rename(&tmp, path)?;
        if let Some(dir) = dir_of(path) {
            // Best effort: not every filesystem lets a directory be fsynced.
            if let Ok(d) = std::fs::File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(())
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        format!("{}: cannot write: {e}", path.display())
    })
}

fn dir_of(path: &Path) -> Option<&Path> {
    match path.parent() {
        Some(p) if p.as_os_str().is_empty() => Some(Path::new(".")),
        other => other,
    }
}

fn temp_path(path: &Path) -> Result<PathBuf, String> {
    let name = path
        .file_name()
        .ok_or_else(|| format!("{}: not a file name", path.display()))?;
    let mut tmp = std::ffi::OsString::from(".");
    tmp.push(name);
    tmp.push(format!(".tmp.{}", std::process::id()));
    Ok(match path.parent() {
        Some(p) => p.join(tmp),
        None => PathBuf::from(tmp),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("dreamflow-files-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn inputs_are_regular_files_within_their_cap() {
        let d = dir("in");
        let f = d.join("a.bin");
        std::fs::write(&f, [1u8; 100]).unwrap();
        assert_eq!(read_capped(&f, 100, "thing").unwrap().len(), 100);
        let e = read_capped(&f, 99, "thing").unwrap_err();
        assert!(e.contains("larger than the cap of 99 bytes"), "{e}");
        let e = read_capped(&d, 1 << 20, "thing").unwrap_err();
        assert!(e.contains("thing is not a regular file"), "{e}");
        let e = read_capped(Path::new("/dev/zero"), 1 << 20, "weight file").unwrap_err();
        assert!(e.contains("not a regular file"), "{e}");
        let e = read_capped(&d.join("missing"), 1, "thing").unwrap_err();
        assert!(
            e.contains("cannot read the thing") && !e.contains('\n'),
            "{e}"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn outputs_are_written_atomically_and_never_to_a_non_regular_file() {
        let d = dir("out");
        let f = d.join("o.bin");
        write_atomic(&f, b"first").unwrap();
        write_atomic(&f, b"second").unwrap();
        assert_eq!(std::fs::read(&f).unwrap(), b"second");
        let e = write_atomic(&d, b"x").unwrap_err();
        assert!(e.contains("not a regular file"), "{e}");
        let e = write_atomic(Path::new("/dev/null"), b"x").unwrap_err();
        assert!(e.contains("not a regular file"), "{e}");
        let e = write_atomic(&d.join("missing-dir").join("o.bin"), b"x").unwrap_err();
        assert!(e.contains("cannot write"), "{e}");
        // Only the output is left: no temporary file.
        let names: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("o.bin")]);
        std::fs::remove_dir_all(&d).unwrap();
    }
}
