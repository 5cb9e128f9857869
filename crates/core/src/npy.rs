//! NumPy `.npy` files (format versions 1–3), the interchange format for automaton variables
//! (uint8) and density grids (float32), C order, shape (nz, ny, nx).

use crate::fsio::write_atomic;
use crate::{Error, Result};
use std::path::Path;

const MAGIC: &[u8] = b"\x93NUMPY";

/// Element types nimbus reads and writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    U8,
    Bool,
    F32,
    F64,
}

impl Dtype {
    fn descr(self) -> &'static str {
        match self {
            Dtype::U8 => "|u1",
            Dtype::Bool => "|b1",
            Dtype::F32 => "<f4",
            Dtype::F64 => "<f8",
        }
    }
    fn size(self) -> usize {
        match self {
            Dtype::U8 | Dtype::Bool => 1,
            Dtype::F32 => 4,
            Dtype::F64 => 8,
        }
    }
    fn parse(s: &str) -> Option<Dtype> {
        Some(match s {
            "|u1" | "<u1" | "=u1" | "u1" => Dtype::U8,
            "|b1" | "b1" | "<b1" => Dtype::Bool,
            "<f4" | "=f4" | "f4" => Dtype::F32,
            "<f8" | "=f8" | "f8" => Dtype::F64,
            _ => return None,
        })
    }
}

/// A decoded array: its shape and raw little-endian element bytes.
#[derive(Debug, Clone)]
pub struct NpyArray {
    pub shape: Vec<usize>,
    pub dtype: Dtype,
    pub data: Vec<u8>,
}

/// Encode the header and data of an array in format version 1.0 (2.0 if the header needs it).
pub fn encode(shape: &[usize], dtype: Dtype, data: &[u8]) -> Vec<u8> {
    let shape_s = match shape {
        [n] => format!("({n},)"),
        _ => format!("({})", shape.iter().map(|n| n.to_string()).collect::<Vec<_>>().join(", ")),
    };
    let dict = format!("{{'descr': '{}', 'fortran_order': False, 'shape': {shape_s}, }}", dtype.descr());
    // Total header (magic + version + len + dict + padding + '\n') is a multiple of 64.
    let (version, len_bytes) = if dict.len() + 11 < 65535 { (1u8, 2) } else { (2u8, 4) };
    let pre = MAGIC.len() + 2 + len_bytes;
    let total = (pre + dict.len() + 1).div_ceil(64) * 64;
    let hlen = total - pre;
    let mut out = Vec::with_capacity(total + data.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[version, 0]);
    if len_bytes == 2 {
        out.extend_from_slice(&(hlen as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&(hlen as u32).to_le_bytes());
    }
    out.extend_from_slice(dict.as_bytes());
    out.resize(total - 1, b' ');
    out.push(b'\n');
    out.extend_from_slice(data);
    out
}

fn bad(msg: impl Into<String>) -> Error {
    Error::new(format!("not a valid .npy file: {}", msg.into()))
        .with_help("write it with numpy.save, as a C-order array")
}

/// Decode a `.npy` file's bytes.
pub fn decode(bytes: &[u8]) -> Result<NpyArray> {
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err(bad("it does not start with the \\x93NUMPY magic"));
    }
    let major = bytes[6];
    let (hlen, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10usize),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(bad("truncated header"));
            }
            (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
        }
        v => return Err(bad(format!("unsupported format version {v}"))),
    };
    let end = start.checked_add(hlen).filter(|&e| e <= bytes.len()).ok_or_else(|| bad("truncated header"))?;
    let header = std::str::from_utf8(&bytes[start..end]).map_err(|_| bad("header is not text"))?;
    let field = |key: &str| -> Result<&str> {
        let pat = format!("'{key}':");
        let at = header.find(&pat).ok_or_else(|| bad(format!("header has no '{key}'")))?;
        Ok(header[at + pat.len()..].trim_start())
    };
    let descr_s = field("descr")?;
    let descr = descr_s
        .strip_prefix('\'')
        .and_then(|s| s.split('\'').next())
        .ok_or_else(|| bad("malformed 'descr'"))?;
    let dtype = Dtype::parse(descr).ok_or_else(|| {
        bad(format!("element type '{descr}' is not supported (uint8, bool, float32 or float64)"))
    })?;
    if field("fortran_order")?.starts_with("True") {
        return Err(bad("the array is in Fortran order")
            .with_help("save a C-order array: numpy.save(f, numpy.ascontiguousarray(a))"));
    }
    let shape_s = field("shape")?;
    let close = shape_s.find(')').ok_or_else(|| bad("malformed 'shape'"))?;
    let shape: Vec<usize> = shape_s[1..close]
        .split(',')
        .map(|t| t.trim())
        .filter(|t| !t.is_empty())
        .map(|t| t.parse::<usize>().map_err(|_| bad(format!("shape entry '{t}' is not a size"))))
        .collect::<Result<_>>()?;
    let n = shape
        .iter()
        .try_fold(1usize, |a, &b| a.checked_mul(b))
        .and_then(|n| n.checked_mul(dtype.size()))
        .ok_or_else(|| bad("shape overflows"))?;
    let data = &bytes[end..];
    if data.len() != n {
        return Err(bad(format!(
            "shape {shape:?} of {descr} needs {n} data bytes but the file has {}",
            data.len()
        )));
    }
    Ok(NpyArray { shape, dtype, data: data.to_vec() })
}

pub fn read(path: &Path) -> Result<NpyArray> {
    let bytes = crate::fsio::read(path)?;
    decode(&bytes).map_err(|e| e.in_file(path))
}

fn check_shape(a: &NpyArray, expect: Option<&[usize]>, path: &Path) -> Result<()> {
    if a.shape.len() != 3 {
        return Err(Error::new(format!(
            "array has shape {:?}; nimbus needs a 3-D (nz, ny, nx) array",
            a.shape
        ))
        .in_file(path));
    }
    if let Some(e) = expect {
        if a.shape != e {
            return Err(Error::new(format!(
                "array has shape {:?} but (nz, ny, nx) = {:?} was expected",
                a.shape, e
            ))
            .in_file(path)
            .with_help("all variables of a state must have the same shape"));
        }
    }
    Ok(())
}

/// Read a 3-D uint8 (or bool) array, shape (nz, ny, nx).
pub fn read_u8_3d(path: &Path, expect: Option<&[usize]>) -> Result<(Vec<usize>, Vec<u8>)> {
    let a = read(path)?;
    check_shape(&a, expect, path)?;
    match a.dtype {
        Dtype::U8 | Dtype::Bool => Ok((a.shape, a.data)),
        d => Err(Error::new(format!("element type {} where uint8 was expected", d.descr())).in_file(path)),
    }
}

/// Read a 3-D float32 (or float64, converted) array, shape (nz, ny, nx).
pub fn read_f32_3d(path: &Path, expect: Option<&[usize]>) -> Result<(Vec<usize>, Vec<f32>)> {
    let a = read(path)?;
    check_shape(&a, expect, path)?;
    let v = match a.dtype {
        Dtype::F32 => a.data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
        Dtype::F64 => a
            .data
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")) as f32)
            .collect(),
        d => {
            return Err(
                Error::new(format!("element type {} where float32 was expected", d.descr())).in_file(path)
            )
        }
    };
    Ok((a.shape, v))
}

pub fn write_u8(path: &Path, shape: &[usize], data: &[u8]) -> Result<()> {
    write_atomic(path, &encode(shape, Dtype::U8, data))
}

pub fn write_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<()> {
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    write_atomic(path, &encode(shape, Dtype::F32, &bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_is_aligned_and_roundtrips() {
        let b = encode(&[2, 3, 4], Dtype::U8, &[1u8; 24]);
        assert_eq!((b.len() - 24) % 64, 0);
        assert_eq!(b[b.len() - 25], b'\n');
        let a = decode(&b).unwrap();
        assert_eq!(a.shape, vec![2, 3, 4]);
        assert_eq!(a.dtype, Dtype::U8);
        assert!(decode(&b[..b.len() - 1]).is_err());
        assert!(decode(b"garbage!!!!!").is_err());
    }

    #[test]
    fn reads_numpy_written_header() {
        // Header exactly as numpy 1.26 writes np.zeros((1,1,2), np.float32).
        let mut b = Vec::new();
        b.extend_from_slice(b"\x93NUMPY\x01\x00");
        let dict = "{'descr': '<f4', 'fortran_order': False, 'shape': (1, 1, 2), }";
        let hl = 128 - 10;
        b.extend_from_slice(&(hl as u16).to_le_bytes());
        b.extend_from_slice(dict.as_bytes());
        b.resize(127, b' ');
        b.push(b'\n');
        b.extend_from_slice(&1.5f32.to_le_bytes());
        b.extend_from_slice(&(-2.0f32).to_le_bytes());
        let a = decode(&b).unwrap();
        assert_eq!(a.shape, vec![1, 1, 2]);
        assert_eq!(a.dtype, Dtype::F32);
    }
}
