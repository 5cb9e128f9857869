//! Frame-sequence names: `frame_####.png` (a run of `#` = the frame number zero-padded to that
//! many digits) or printf style `frame_%04d.png` / `frame_%d.png`. Numbers wider than the padding
//! are written in full, as printf does.
//!
//! Frames are written atomically (temporary file + rename), so a frame is complete if and only
//! if its final file exists — and, to catch a file damaged by something else, starts with its
//! format's signature ([`complete_frame`]): `--resume` skips exactly the frames
//! [`FramePattern::is_complete`] reports, and [`FramePattern::remove_stale_temps`] clears
//! temporaries an interrupted run left.

use nimbus_core::{Error, Result};
use std::path::PathBuf;

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FramePattern {
    prefix: String,
    suffix: String,
    /// Minimum digits, zero-padded (0 = no padding).
    width: usize,
}

fn pattern_help() -> &'static str {
    "put one frame-number placeholder in the name: a run of # (e.g. frame_####.png) or %04d / %d"
}

/// Whether `s` holds a `%d` / `%0Nd` placeholder (not `%%d`).
fn has_printf(s: &str) -> bool {
    let b = s.as_bytes();
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            if b.get(i + 1) == Some(&b'%') {
                i += 2;
                continue;
            }
            let mut j = i + 1;
            while j < b.len() && b[j].is_ascii_digit() {
                j += 1;
            }
            if b.get(j) == Some(&b'd') {
                return true;
            }
        }
        i += 1;
    }
    false
}

impl FramePattern {
    /// Parse a pattern with exactly one placeholder.
    pub fn parse(pattern: &str) -> Result<FramePattern> {
        let err = |why: String| {
            Error::new(format!("bad frame name pattern '{pattern}': {why}")).with_help(pattern_help())
        };
        if pattern.is_empty() {
            return Err(err("it is empty".into()));
        }
        let mut found: Option<(usize, usize, usize)> = None; // (start, end, width)
        let b = pattern.as_bytes();
        // With a printf placeholder, `#` is an ordinary character (e.g. in a folder name).
        let printf = has_printf(pattern);
        let mut i = 0;
        while i < b.len() {
            let start = i;
            let placeholder = if b[i] == b'#' && !printf {
                while i < b.len() && b[i] == b'#' {
                    i += 1;
                }
                Some(i - start)
            } else if b[i] == b'%' {
                i += 1;
                if i < b.len() && b[i] == b'%' {
                    i += 1; // literal %%
                    None
                } else {
                    let ds = i;
                    while i < b.len() && b[i].is_ascii_digit() {
                        i += 1;
                    }
                    let digits = &pattern[ds..i];
                    if i >= b.len() || b[i] != b'd' {
                        return Err(err(format!(
                            "'{}' is not a supported placeholder; only %d and %0Nd are",
                            &pattern[start..(i + 1).min(b.len())]
                        )));
                    }
                    i += 1;
                    if !digits.is_empty() && !digits.starts_with('0') && digits != "0" {
                        return Err(err(format!("%{digits}d pads with spaces; write %0{digits}d for zeros")));
                    }
                    let w: usize = if digits.is_empty() {
                        0
                    } else {
                        digits.parse().map_err(|_| err("padding too wide".into()))?
                    };
                    Some(w)
                }
            } else {
                i += pattern[i..].chars().next().map_or(1, char::len_utf8);
                None
            };
            if let Some(w) = placeholder {
                if found.is_some() {
                    return Err(err("it has more than one frame-number placeholder".into()));
                }
                if w > 12 {
                    return Err(err(format!("{w} digits of padding is more than the 12 allowed")));
                }
                found = Some((start, i, w));
            }
        }
        let Some((s, e, width)) = found else {
            return Err(err("it has no frame-number placeholder".into()));
        };
        let unescape = |t: &str| t.replace("%%", "%");
        let fp = FramePattern { prefix: unescape(&pattern[..s]), suffix: unescape(&pattern[e..]), width };
        if fp.suffix.contains('/') || fp.suffix.contains('\\') {
            return Err(err("the placeholder must be in the file name, not in a folder".into()));
        }
        Ok(fp)
    }

    /// The part of the file name before the number.
    fn name_prefix(&self) -> &str {
        self.prefix.rsplit(['/', '\\']).next().unwrap_or("")
    }

    /// The path of frame `frame`.
    pub fn path(&self, frame: u64) -> PathBuf {
        PathBuf::from(format!("{}{:0w$}{}", self.prefix, frame, self.suffix, w = self.width))
    }

    /// The folder the frames go into (`.` when the pattern has none).
    pub fn dir(&self) -> PathBuf {
        match self.path(0).parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        }
    }

    /// Lower-case extension of the frame files (`png`, `exr`, …), if any.
    pub fn extension(&self) -> Option<String> {
        self.path(0).extension().map(|e| e.to_string_lossy().to_ascii_lowercase())
    }

    /// A frame is complete iff its final file exists (writes are atomic renames).
    pub fn is_complete(&self, frame: u64) -> bool {
        complete_frame(&self.path(frame))
    }

    /// The frames of `frames` still to render, in order.
    pub fn missing(&self, frames: std::ops::Range<u64>) -> Vec<u64> {
        frames.filter(|&f| !self.is_complete(f)).collect()
    }

    /// Remove temporary files that interrupted atomic writes of this sequence left behind
    /// (`.NAME.PID.tmp` beside each frame); returns how many were removed. A temporary of a
    /// process still running (another render into the same folder, on Linux `/proc/PID`) is
    /// kept: removing it made that render fail renaming its frame into place.
    pub fn remove_stale_temps(&self) -> Result<usize> {
        let dir = self.dir();
        let Ok(entries) = std::fs::read_dir(&dir) else { return Ok(0) };
        let pre = format!(".{}", self.name_prefix());
        let suf = &self.suffix;
        let mut n = 0;
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let Some(rest) = name.strip_prefix(&pre).and_then(|r| r.strip_suffix(".tmp")) else { continue };
            // rest = DIGITS SUFFIX . PID
            let Some((body, pid)) = rest.rsplit_once('.') else { continue };
            let Some(num) = body.strip_suffix(suf.as_str()) else { continue };
            if num.is_empty()
                || !num.bytes().all(|c| c.is_ascii_digit())
                || !pid.bytes().all(|c| c.is_ascii_digit())
            {
                continue;
            }
            if process_alive(pid) {
                continue;
            }
            let p = e.path();
            std::fs::remove_file(&p).map_err(|err| Error::io("remove stale temporary file", &p, err))?;
            n += 1;
        }
        Ok(n)
    }
}

/// Whether `p` holds a finished frame for `--resume`: a regular file that starts with its
/// format's signature (PNG or OpenEXR, by extension) and is longer than it. Frames are written
/// atomically, so this only catches files damaged or emptied by something else — they are
/// rendered again instead of being counted as done.
pub fn complete_frame(p: &std::path::Path) -> bool {
    use std::io::Read;
    const PNG: &[u8] = b"\x89PNG\r\n\x1a\n";
    const EXR: &[u8] = &[0x76, 0x2f, 0x31, 0x01];
    let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let magic = match ext.as_str() {
        "png" => PNG,
        "exr" => EXR,
        _ => return p.is_file(),
    };
    // The length before opening: a named pipe in a frame's place would block the open.
    let long_enough =
        nimbus_core::fsio::regular_file_len(p, "read").is_ok_and(|len| len > magic.len() as u64);
    let mut head = [0u8; 8];
    long_enough
        && std::fs::File::open(p).is_ok_and(|mut f| f.read_exact(&mut head[..magic.len()]).is_ok())
        && &head[..magic.len()] == magic
}

/// Whether process `pid` is running (Linux: its `/proc` entry; elsewhere unknown, so `false`:
/// the temporaries are removed as before).
fn process_alive(pid: &str) -> bool {
    cfg!(target_os = "linux") && std::path::Path::new("/proc").join(pid).exists()
}

impl std::fmt::Display for FramePattern {
    /// Printf style, which re-parses to the same pattern even when the name holds `#`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (p, s) = (self.prefix.replace('%', "%%"), self.suffix.replace('%', "%%"));
        if self.width == 0 {
            write!(f, "{p}%d{s}")
        } else {
            write!(f, "{p}%0{}d{s}", self.width)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nimbus_core::fsio;

    #[test]
    fn parses_hashes_and_printf() {
        let p = FramePattern::parse("out/frame_####.png").unwrap();
        assert_eq!(p.path(7), PathBuf::from("out/frame_0007.png"));
        assert_eq!(p.path(12345), PathBuf::from("out/frame_12345.png"));
        assert_eq!(p.dir(), PathBuf::from("out"));
        assert_eq!(p.extension().as_deref(), Some("png"));
        let q = FramePattern::parse("f%04d.EXR").unwrap();
        assert_eq!(q.path(3), PathBuf::from("f0003.EXR"));
        assert_eq!(q.dir(), PathBuf::from("."));
        assert_eq!(q.extension().as_deref(), Some("exr"));
        assert_eq!(FramePattern::parse("a%d.png").unwrap().path(42), PathBuf::from("a42.png"));
        assert_eq!(FramePattern::parse("#.png").unwrap().path(5), PathBuf::from("5.png"));
        assert_eq!(FramePattern::parse("100%%_##.png").unwrap().path(5), PathBuf::from("100%_05.png"));
        assert_eq!(FramePattern::parse("ü_##.png").unwrap().path(5), PathBuf::from("ü_05.png"));
        // With printf style, # is literal.
        assert_eq!(FramePattern::parse("run#1/f_%02d.png").unwrap().path(5), PathBuf::from("run#1/f_05.png"));
        // Display re-parses to the same pattern.
        for s in ["out/frame_####.png", "a%d.png", "100%%_##.png", "run#1/f_%02d.png"] {
            let p = FramePattern::parse(s).unwrap();
            assert_eq!(FramePattern::parse(&p.to_string()).unwrap(), p);
        }
    }

    #[test]
    fn rejects_bad_patterns() {
        for bad in [
            "",
            "frame.png",
            "a##_##.png",
            "a%d_%02d.png",
            "%s.png",
            "%4d.png",
            "%04x.png",
            "frame_%",
            "dir_##/frame.png",
            "a#############.png",
        ] {
            let e = FramePattern::parse(bad).unwrap_err();
            assert!(e.message.contains("pattern") && e.help.is_some(), "{bad}: {e}");
        }
    }

    #[test]
    fn completeness_and_stale_temps() {
        let d = std::env::temp_dir().join(format!("nimbus-output-frames-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let p = FramePattern::parse(&format!("{}/f_###.png", d.display())).unwrap();
        // (A complete frame starts with its format's signature: see `complete_frame`.)
        let frame = b"\x89PNG\r\n\x1a\n-a-frame";
        fsio::write_atomic(&p.path(0), frame).unwrap();
        fsio::write_atomic(&p.path(2), frame).unwrap();
        assert!(p.is_complete(0) && !p.is_complete(1) && p.is_complete(2));
        assert_eq!(p.missing(0..5), vec![1, 3, 4]);
        // An interrupted write leaves only a temporary: the frame is not complete.
        // (PID 4199999 is above Linux's largest, so never running.)
        std::fs::write(d.join(".f_001.png.4199999.tmp"), b"half").unwrap();
        std::fs::write(d.join(".other.png.4199999.tmp"), b"keep").unwrap();
        // A running process's temporary (this one's) is another render's write in progress.
        let live = format!(".f_003.png.{}.tmp", std::process::id());
        std::fs::write(d.join(&live), b"in progress").unwrap();
        assert!(!p.is_complete(1));
        let removed = p.remove_stale_temps().unwrap();
        assert!(d.join(".other.png.4199999.tmp").exists());
        assert!(!d.join(".f_001.png.4199999.tmp").exists());
        if cfg!(target_os = "linux") {
            assert_eq!(removed, 1);
            assert!(d.join(&live).exists(), "a live process's temporary was removed");
        }
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn only_whole_frames_count_as_complete() {
        let dir = std::env::temp_dir().join(format!("nimbus-output-complete-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let png = dir.join("f.png");
        std::fs::write(&png, b"\x89PNG\r\n\x1a\n-the-rest-of-a-png").unwrap();
        assert!(complete_frame(&png));
        for (name, bytes) in
            [("empty.png", &b""[..]), ("short.png", b"\x89PNG"), ("text.png", b"not an image at all")]
        {
            let p = dir.join(name);
            std::fs::write(&p, bytes).unwrap();
            assert!(!complete_frame(&p), "{name}");
        }
        let exr = dir.join("f.exr");
        std::fs::write(&exr, [0x76, 0x2f, 0x31, 0x01, 2, 0, 0, 0, 0]).unwrap();
        assert!(complete_frame(&exr));
        std::fs::write(&exr, b"").unwrap();
        assert!(!complete_frame(&exr));
        std::fs::create_dir_all(dir.join("dir.png")).unwrap();
        assert!(!complete_frame(&dir.join("dir.png")));
        assert!(!complete_frame(&dir.join("missing.png")));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
