//! Minimal reader and writer of NumPy `.npy` files holding little-endian float32 arrays
//! (the golden traces' occupancy grids).

use std::io::{Read, Write};

/// A float32 array with its shape.
#[derive(Clone, Debug, PartialEq)]
pub struct NpyF32 {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// Why an `.npy` file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum NpyError {
    #[error("not an .npy file (bad magic)")]
    Magic,
    #[error("unsupported .npy header: {0}")]
    Header(String),
    #[error("data too short: expected {expected} bytes, found {found}")]
    Truncated { expected: usize, found: usize },
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

fn header_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let k = format!("'{key}':");
    let start = header.find(&k)? + k.len();
    Some(header[start..].trim_start())
}

/// Parses `.npy` bytes (format 1.0–3.0, dtype `<f4`, C order).
pub fn parse(bytes: &[u8]) -> Result<NpyF32, NpyError> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(NpyError::Magic);
    }
    let major = bytes[6];
    let (hlen, off) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(NpyError::Magic);
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => return Err(NpyError::Header(format!("format version {v}"))),
    };
    let header = bytes
        .get(off..off + hlen)
        .ok_or_else(|| NpyError::Header("header runs past the end of the file".into()))?;
    let header =
        std::str::from_utf8(header).map_err(|_| NpyError::Header("header is not text".into()))?;
    let descr = header_value(header, "descr").ok_or_else(|| NpyError::Header("no descr".into()))?;
    if !descr.starts_with("'<f4'") {
        // (by characters: the header is text, and a byte cut could split one)
        return Err(NpyError::Header(format!(
            "dtype {} (expected '<f4')",
            descr.chars().take(8).collect::<String>()
        )));
    }
    let fortran = header_value(header, "fortran_order")
        .ok_or_else(|| NpyError::Header("no fortran_order".into()))?;
    if !fortran.starts_with("False") {
        return Err(NpyError::Header("Fortran order is not supported".into()));
    }
    let shape_txt =
        header_value(header, "shape").ok_or_else(|| NpyError::Header("no shape".into()))?;
    let inner = shape_txt
        .strip_prefix('(')
        .ok_or_else(|| NpyError::Header("bad shape: expected a tuple".into()))?;
    let close = inner
        .find(')')
        .ok_or_else(|| NpyError::Header("bad shape".into()))?;
    let shape = inner[..close]
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| NpyError::Header(format!("bad shape entry {s:?}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    // a forged shape must not overflow the size it implies
    let bytes_needed = shape
        .iter()
        .try_fold(4usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| NpyError::Header(format!("shape {shape:?} is too large")))?;
    let body = &bytes[off + hlen..];
    if body.len() < bytes_needed {
        return Err(NpyError::Truncated {
            expected: bytes_needed,
            found: body.len(),
        });
    }
    let data = body[..bytes_needed]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    Ok(NpyF32 { shape, data })
}

/// Reads an `.npy` file.
pub fn read(path: &std::path::Path) -> Result<NpyF32, NpyError> {
    let mut bytes = Vec::new();
    uwdt_store::open_regular(path)?.read_to_end(&mut bytes)?;
    parse(&bytes)
}

/// The `.npy` (version 1.0) header of an array of dtype `descr` (e.g. `<f4`) and `shape`,
/// padded so the data starts on a 64-byte boundary.
pub fn header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_txt = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut text =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_txt}, }}");
    let total = 10 + text.len() + 1;
    text.push_str(&" ".repeat((64 - total % 64) % 64));
    text.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(text.len() as u16).to_le_bytes());
    out.extend_from_slice(text.as_bytes());
    out
}

/// Writes a float32 array as `.npy` (version 1.0).
pub fn write<W: Write>(mut w: W, shape: &[usize], data: &[f32]) -> std::io::Result<()> {
    w.write_all(&header("<f4", shape))?;
    for x in data {
        w.write_all(&x.to_le_bytes())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn round_trip() {
        let mut buf = Vec::new();
        super::write(&mut buf, &[2, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, -6.5]).unwrap();
        assert_eq!((buf.len() - 6 * 4) % 64, 0, "header padded to 64 bytes");
        let a = super::parse(&buf).unwrap();
        assert_eq!(a.shape, vec![2, 3]);
        assert_eq!(a.data[5], -6.5);
        assert!(super::parse(&buf[..buf.len() - 1]).is_err());
    }
}
