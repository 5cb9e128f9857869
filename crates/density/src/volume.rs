//! Volume files (conventions.md, Files): Mitsuba `.vol` grids and NumPy `.npy` float32
//! (nz, ny, nx) arrays. An imported volume is a [`DensityGrid`] like a simulated one.
//!
//! `.vol` layout, little-endian: `VOL`, version byte 3, int32 encoding 1 (float32), int32 xres,
//! yres, zres, int32 channels (1), six float32 bounding box (xmin, ymin, zmin, xmax, ymax,
//! zmax), then float32 data, x fastest. `.npy` carries no box: the caller gives one (default:
//! one world unit per cell, `[0, n]` per axis).

use crate::DensityGrid;
use glam::Vec3;
use nimbus_core::fsio::write_atomic_with;
use nimbus_core::geom::check_memory;
use nimbus_core::{npy, Bbox, Dims, Error, Result};
use std::io::{Read, Write};
use std::path::Path;

/// Bytes before the data of a `.vol` file.
pub const VOL_HEADER: usize = 48;

/// Volume file formats, chosen by file extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Vol,
    Npy,
}

impl Format {
    pub fn from_path(path: &Path) -> Result<Format> {
        let ext = path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase());
        match ext.as_deref() {
            Some("vol") => Ok(Format::Vol),
            Some("npy") => Ok(Format::Npy),
            _ => Err(Error::new(format!("'{}' has no volume extension", path.display()))
                .in_file(path)
                .with_help("name the file .vol (Mitsuba grid) or .npy (NumPy float32, shape (nz, ny, nx))")),
        }
    }
}

fn vol_header(g: &DensityGrid) -> [u8; VOL_HEADER] {
    let mut h = [0u8; VOL_HEADER];
    h[..4].copy_from_slice(b"VOL\x03");
    let ints = [1i32, g.dims.nx as i32, g.dims.ny as i32, g.dims.nz as i32, 1];
    for (n, v) in ints.iter().enumerate() {
        h[4 + 4 * n..8 + 4 * n].copy_from_slice(&v.to_le_bytes());
    }
    let b = [g.bbox.min.x, g.bbox.min.y, g.bbox.min.z, g.bbox.max.x, g.bbox.max.y, g.bbox.max.z];
    for (n, v) in b.iter().enumerate() {
        h[24 + 4 * n..28 + 4 * n].copy_from_slice(&v.to_le_bytes());
    }
    h
}

fn write_vol_to(w: &mut impl Write, g: &DensityGrid) -> std::io::Result<()> {
    w.write_all(&vol_header(g))?;
    let mut buf = Vec::with_capacity(1 << 16);
    for chunk in g.data.chunks(1 << 14) {
        buf.clear();
        buf.extend(chunk.iter().flat_map(|v| v.to_le_bytes()));
        w.write_all(&buf)?;
    }
    Ok(())
}

/// The bytes of a `.vol` file holding `g`.
pub fn encode_vol(g: &DensityGrid) -> Vec<u8> {
    let mut out = Vec::with_capacity(VOL_HEADER + 4 * g.data.len());
    write_vol_to(&mut out, g).expect("writing to memory cannot fail");
    out
}

/// Header of a `.vol` file: grid size and box, checked.
fn parse_vol_header(h: &[u8]) -> Result<(Dims, Bbox)> {
    let bad = |m: String| {
        Error::new(format!("not a valid Mitsuba .vol file: {m}"))
            .with_help("write a one-channel float32 grid: 'VOL', version 3, encoding 1, xres yres zres, channels 1, bbox, data")
    };
    if h.len() < VOL_HEADER {
        return Err(bad(format!("it has {} bytes, fewer than the {VOL_HEADER}-byte header", h.len())));
    }
    if &h[..3] != b"VOL" {
        return Err(bad("it does not start with 'VOL'".into()));
    }
    if h[3] != 3 {
        return Err(bad(format!("version {} (only version 3 exists)", h[3])));
    }
    let int = |n: usize| i32::from_le_bytes(h[4 + 4 * n..8 + 4 * n].try_into().expect("4 bytes"));
    let encoding = int(0);
    if encoding != 1 {
        return Err(bad(format!("encoding {encoding}; nimbus reads encoding 1 (float32)")));
    }
    let (nx, ny, nz, ch) = (int(1), int(2), int(3), int(4));
    if ch != 1 {
        return Err(bad(format!("{ch} channels; a density grid has 1")));
    }
    let size = |v: i32| usize::try_from(v).unwrap_or(0);
    let dims = Dims::new(size(nx), size(ny), size(nz), 4.0).map_err(|e| {
        if nx <= 0 || ny <= 0 || nz <= 0 {
            bad(format!("resolution {nx}x{ny}x{nz}"))
        } else {
            e
        }
    })?;
    let f = |n: usize| f32::from_le_bytes(h[24 + 4 * n..28 + 4 * n].try_into().expect("4 bytes"));
    let bbox = Bbox::new(Vec3::new(f(0), f(1), f(2)), Vec3::new(f(3), f(4), f(5)))
        .map_err(|e| e.context("the .vol header's bounding box"))?;
    Ok((dims, bbox))
}

fn floats(bytes: &[u8]) -> Vec<f32> {
    bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

/// Decode the bytes of a `.vol` file.
pub fn decode_vol(bytes: &[u8]) -> Result<DensityGrid> {
    let (dims, bbox) = parse_vol_header(bytes)?;
    let want = dims.cells() as u64 * 4;
    let have = (bytes.len() - VOL_HEADER) as u64;
    if have != want {
        return Err(Error::new(format!(
            "not a valid Mitsuba .vol file: a {dims} grid needs {want} data bytes but there are {have}"
        ))
        .with_help(if have < want {
            "the file is truncated; write it again"
        } else {
            "the file has trailing bytes; check its resolution"
        }));
    }
    DensityGrid::from_data(dims, bbox, floats(&bytes[VOL_HEADER..]))
}

/// Read a `.vol` file, checking the header (size and memory) before reading the data.
pub fn read_vol(path: &Path) -> Result<DensityGrid> {
    let (mut f, mut bytes, dims, _) = open_vol(path)?;
    let want = VOL_HEADER as u64 + dims.cells() as u64 * 4;
    check_memory(2 * want, &format!("reading a {dims} volume"))?;
    f.read_to_end(&mut bytes).map_err(|e| Error::io("read", path, e))?;
    decode_vol(&bytes).map_err(|e| e.in_file(path))
}

/// The grid size and box of a `.vol` file, from its header, with the header and the file's
/// length checked as [`read_vol`] checks them (so `nimbus check` refuses what a render would),
/// without reading the data.
pub fn vol_info(path: &Path) -> Result<(Dims, Bbox)> {
    open_vol(path).map(|(_, _, d, b)| (d, b))
}

/// The open file positioned after its checked header, the header's bytes, size and box.
fn open_vol(path: &Path) -> Result<(std::fs::File, Vec<u8>, Dims, Bbox)> {
    let io = |e| Error::io("read", path, e);
    // A regular file, checked before opening it (a named pipe would block the open).
    let len = nimbus_core::fsio::regular_file_len(path, "read")?;
    let mut f = std::fs::File::open(path).map_err(io)?;
    let mut h = vec![0u8; VOL_HEADER.min(len as usize)];
    f.read_exact(&mut h).map_err(io)?;
    let (dims, bbox) = parse_vol_header(&h).map_err(|e| e.in_file(path))?;
    let want = VOL_HEADER as u64 + dims.cells() as u64 * 4;
    if len != want {
        return Err(Error::new(format!("a {dims} .vol grid is {want} bytes but the file has {len}"))
            .in_file(path)
            .with_help(if len < want {
                "the file is truncated; write it again"
            } else {
                "the file has trailing bytes; check its resolution"
            }));
    }
    Ok((f, h, dims, bbox))
}

/// Write `g` as a `.vol` file (atomically).
pub fn write_vol(path: &Path, g: &DensityGrid) -> Result<()> {
    write_atomic_with(path, |w| write_vol_to(w, g))
}

/// Read a float32 (or float64) `.npy` array of shape (nz, ny, nx) spanning `bbox`.
pub fn read_npy(path: &Path, bbox: Option<Bbox>) -> Result<DensityGrid> {
    let len = std::fs::metadata(path).map_err(|e| Error::io("read", path, e))?.len();
    check_memory(len.saturating_mul(3), &format!("reading '{}'", path.display()))?;
    let (shape, data) = npy::read_f32_3d(path, None)?;
    let dims = Dims::new(shape[2], shape[1], shape[0], 4.0).map_err(|e| e.in_file(path))?;
    let bbox = bbox.unwrap_or_else(|| Bbox::unit_cells(dims));
    DensityGrid::from_data(dims, bbox, data).map_err(|e| e.in_file(path))
}

/// Write `g` as a float32 `.npy` array of shape (nz, ny, nx).
pub fn write_npy(path: &Path, g: &DensityGrid) -> Result<()> {
    npy::write_f32(path, &[g.dims.nz, g.dims.ny, g.dims.nx], &g.data)
}

/// Read a volume by extension. For `.vol`, `bbox` (if given) replaces the header's box; for
/// `.npy` it is the box the grid spans (default `[0, n]` per axis).
pub fn read_volume(path: &Path, bbox: Option<Bbox>) -> Result<DensityGrid> {
    match Format::from_path(path)? {
        Format::Vol => {
            let mut g = read_vol(path)?;
            if let Some(b) = bbox {
                g.bbox = b;
            }
            Ok(g)
        }
        Format::Npy => read_npy(path, bbox),
    }
}

/// Write a volume in the format its extension names.
pub fn write_volume(path: &Path, g: &DensityGrid) -> Result<()> {
    match Format::from_path(path)? {
        Format::Vol => write_vol(path, g),
        Format::Npy => write_npy(path, g),
    }
}
