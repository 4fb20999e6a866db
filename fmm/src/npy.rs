//! Minimal reader/writer for NumPy `.npy` files of little-endian `float64` arrays
//! (format versions 1.0-3.0, C or Fortran order).

use std::io::{Read, Write};
use std::path::Path;

/// A 1-D or 2-D float64 array, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Array {
    /// Shape (1 or 2 entries).
    pub shape: Vec<usize>,
    /// Row-major data.
    pub data: Vec<f64>,
}

fn header_value<'a>(h: &'a str, key: &str) -> Option<&'a str> {
    let i = h.find(&format!("'{key}'"))?;
    let rest = &h[i + key.len() + 2..];
    let rest = rest.trim_start().strip_prefix(':')?.trim_start();
    Some(rest)
}

/// Read a float64 `.npy` file; errors name the file and the problem.
pub fn read(path: &Path) -> Result<Array, String> {
    let name = path.display();
    let mut f = std::fs::File::open(path).map_err(|e| format!("{name}: cannot open: {e}"))?;
    let mut bytes = Vec::new();
    f.read_to_end(&mut bytes)
        .map_err(|e| format!("{name}: cannot read: {e}"))?;
    parse(&bytes).map_err(|e| format!("{name}: {e}"))
}

/// Parse the bytes of a `.npy` file.
pub fn parse(bytes: &[u8]) -> Result<Array, String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not a .npy file (bad magic)".into());
    }
    let major = bytes[6];
    let (hlen, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err("truncated header".into());
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => return Err(format!("unsupported .npy version {v}")),
    };
    if bytes.len() < start + hlen {
        return Err("truncated header".into());
    }
    let h = std::str::from_utf8(&bytes[start..start + hlen]).map_err(|_| "header is not text")?;
    let descr = header_value(h, "descr").ok_or("header has no 'descr'")?;
    if !(descr.starts_with("'<f8'") || descr.starts_with("'=f8'") || descr.starts_with("'f8'")) {
        let d: String = descr.chars().take_while(|&c| c != ',').collect();
        return Err(format!(
            "dtype {d} is not little-endian float64 ('<f8'); convert with arr.astype(np.float64)"
        ));
    }
    let fortran = header_value(h, "fortran_order")
        .ok_or("header has no 'fortran_order'")?
        .starts_with("True");
    let shape_s = header_value(h, "shape").ok_or("header has no 'shape'")?;
    let inner = shape_s
        .strip_prefix('(')
        .and_then(|s| s.split(')').next())
        .ok_or("malformed shape")?;
    let shape: Vec<usize> = inner
        .split(',')
        .map(|s| s.trim())
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| format!("malformed shape entry '{s}'"))
        })
        .collect::<Result<_, _>>()?;
    if shape.is_empty() || shape.len() > 2 {
        return Err(format!("expected a 1-D or 2-D array, got shape {shape:?}"));
    }
    let count: usize = shape.iter().product();
    let data_b = &bytes[start + hlen..];
    if data_b.len() < 8 * count {
        return Err(format!(
            "data truncated: shape {shape:?} needs {} bytes, file has {}",
            8 * count,
            data_b.len()
        ));
    }
    let raw: Vec<f64> = data_b[..8 * count]
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let data = if fortran && shape.len() == 2 {
        let (r, c) = (shape[0], shape[1]);
        let mut d = vec![0.0; count];
        for i in 0..r {
            for j in 0..c {
                d[i * c + j] = raw[j * r + i];
            }
        }
        d
    } else {
        raw
    };
    Ok(Array { shape, data })
}

/// Serialise a row-major float64 array as `.npy` (version 1.0).
pub fn to_bytes(shape: &[usize], data: &[f64]) -> Vec<u8> {
    let shape_s = match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut h = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape_s}, }}");
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(' ');
    }
    h.push('\n');
    let mut out = Vec::with_capacity(10 + h.len() + 8 * data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    out.extend_from_slice(h.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// Write a row-major float64 array as `.npy`.
pub fn write(path: &Path, shape: &[usize], data: &[f64]) -> Result<(), String> {
    let mut f = std::fs::File::create(path)
        .map_err(|e| format!("{}: cannot create: {e}", path.display()))?;
    f.write_all(&to_bytes(shape, data))
        .map_err(|e| format!("{}: cannot write: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn roundtrip_and_errors() {
        let d = [1.0, -2.5, 3.0, 4.0, 5.0, 6.0];
        let a = parse(&to_bytes(&[2, 3], &d)).unwrap();
        assert_eq!(a.shape, vec![2, 3]);
        assert_eq!(a.data, d.to_vec());
        let b = parse(&to_bytes(&[6], &d)).unwrap();
        assert_eq!(b.shape, vec![6]);
        assert!(parse(b"hello world").is_err());
        let mut bad = to_bytes(&[2, 3], &d);
        bad.truncate(bad.len() - 8);
        assert!(parse(&bad).unwrap_err().contains("truncated"));
        let mut f4 = to_bytes(&[2], &[0.0, 0.0]);
        let pos = f4.windows(3).position(|w| w == b"<f8").unwrap();
        f4[pos + 2] = b'4';
        assert!(parse(&f4).unwrap_err().contains("float64"));
    }
}
