//! Atomic file output: write to a temporary file beside the target, sync, then rename, so an
//! interrupted run never leaves a half-written file under the final name.

use crate::{Error, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

fn temp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = format!(".{name}.{}.tmp", std::process::id());
    path.with_file_name(tmp)
}

/// Write `path` atomically with the bytes produced by `fill`.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()>,
) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io("create folder", dir, e))?;
    }
    let tmp = temp_path(path);
    let result = (|| -> std::io::Result<()> {
        let file = std::fs::File::create(&tmp)?;
        let mut w = std::io::BufWriter::new(file);
        fill(&mut w)?;
        w.flush()?;
        w.get_ref().sync_all()?;
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io("write", path, e));
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io("rename into place", path, e)
    })
}

/// Write `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// Read a whole file, with an error naming it. Only regular files: a device or pipe
/// (`/dev/zero`) could be read forever.
pub fn read(path: &Path) -> Result<Vec<u8>> {
    regular_file_len(path, "read")?;
    std::fs::read(path).map_err(|e| Error::io("read", path, e))
}

/// Largest text file (script, plug-in, module, JSON, checkpoint text) read whole: far beyond
/// any real one, and refused before reading.
pub const MAX_TEXT_BYTES: u64 = 16 << 20;

/// Read a whole text file of at most [`MAX_TEXT_BYTES`] (a regular file; `what` names it in
/// the errors, e.g. "script").
pub fn read_text(path: &Path, what: &str) -> Result<String> {
    use std::io::Read;
    let len = regular_file_len(path, &format!("read {what}"))?;
    let too_big = |n: u64| {
        Error::new(format!(
            "{what} '{}' is {n} bytes, more than the {} MiB a {what} may have",
            path.display(),
            MAX_TEXT_BYTES >> 20
        ))
        .in_file(path)
        .with_help(format!("is this the right file? a {what} is a text file of a few kilobytes"))
    };
    if len > MAX_TEXT_BYTES {
        return Err(too_big(len));
    }
    let mut bytes = Vec::new();
    let f = std::fs::File::open(path).map_err(|e| Error::io(&format!("read {what}"), path, e))?;
    // The file may grow while read: never take more than the limit.
    f.take(MAX_TEXT_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(&format!("read {what}"), path, e))?;
    if bytes.len() as u64 > MAX_TEXT_BYTES {
        return Err(too_big(bytes.len() as u64));
    }
    // A byte-order mark some editors write is not part of the text.
    let bytes = match bytes.strip_prefix("\u{feff}".as_bytes()) {
        Some(rest) => rest.to_vec(),
        None => bytes,
    };
    String::from_utf8(bytes).map_err(|e| {
        Error::new(format!(
            "{what} '{}' is not UTF-8 text (byte {})",
            path.display(),
            e.utf8_error().valid_up_to()
        ))
        .in_file(path)
        .with_help(format!("save the {what} as UTF-8 text"))
    })
}

/// The length of `path` if it is a regular file (after links), else an error for `op` (e.g.
/// "read"). Check it before opening: opening a named pipe for reading waits for a writer.
pub fn regular_file_len(path: &Path, op: &str) -> Result<u64> {
    let m = std::fs::metadata(path).map_err(|e| Error::io(op, path, e))?;
    if m.is_file() {
        return Ok(m.len());
    }
    let kind = if m.is_dir() { "a folder" } else { "not a regular file (a device, pipe or socket)" };
    Err(Error::new(format!("cannot {op} '{}': it is {kind}", path.display()))
        .in_file(path)
        .with_help("give the path of a file"))
}

/// Check that a folder can be written to, before any work starts.
pub fn check_writable_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io("create output folder", dir, e))?;
    let probe = dir.join(format!(".nimbus-write-probe.{}", std::process::id()));
    std::fs::write(&probe, b"").map_err(|e| Error::io("write into output folder", dir, e))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_reads_refuse_devices_folders_oversized_and_non_utf8_files() {
        let dir = std::env::temp_dir().join(format!("nimbus-fsio-text-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let ok = dir.join("a.rhai");
        std::fs::write(&ok, "grid(8, 8, 8);").unwrap();
        assert_eq!(read_text(&ok, "script").unwrap(), "grid(8, 8, 8);");
        let e = read_text(&dir, "script").unwrap_err().to_string();
        assert!(e.contains("it is a folder"), "{e}");
        #[cfg(unix)]
        {
            let e = read_text(Path::new("/dev/zero"), "script").unwrap_err().to_string();
            assert!(e.contains("not a regular file"), "{e}");
            assert!(read(Path::new("/dev/zero")).is_err());
        }
        let big = dir.join("big.json");
        let f = std::fs::File::create(&big).unwrap();
        f.set_len(MAX_TEXT_BYTES + 1).unwrap();
        let e = read_text(&big, "rule file").unwrap_err().to_string();
        assert!(e.contains("more than the 16 MiB"), "{e}");
        let bin = dir.join("bin.rhai");
        std::fs::write(&bin, [b'a', 0xff, 0xfe]).unwrap();
        let e = read_text(&bin, "script").unwrap_err().to_string();
        assert!(e.contains("not UTF-8 text (byte 1)"), "{e}");
        assert!(read_text(&dir.join("missing.rhai"), "script").is_err());
        let bom = dir.join("bom.rhai");
        std::fs::write(&bom, "\u{feff}grid(8, 8, 8);").unwrap();
        assert_eq!(read_text(&bom, "script").unwrap(), "grid(8, 8, 8);");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp() {
        let dir = std::env::temp_dir().join(format!("nimbus-fsio-{}", std::process::id()));
        let p = dir.join("a.bin");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let leftovers: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
            .collect();
        assert!(leftovers.is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
