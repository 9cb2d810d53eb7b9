//! Reading `.npy` files (NumPy format 1.0–3.0, little-endian `f4`/`f8`, C order).

use std::path::Path;

/// A 2-D `f32` array read from a `.npy` file.
#[derive(Debug, Clone, PartialEq)]
pub struct Npy2 {
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// Row-major data.
    pub data: Vec<f32>,
}

/// Reads a 2-D float array; any other layout is an error that says what was found.
pub fn read_f32_2d(path: &Path) -> Result<Npy2, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
    parse(&bytes).map_err(|e| format!("{}: {e}", path.display()))
}

fn parse(bytes: &[u8]) -> Result<Npy2, String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not a .npy file".into());
    }
    let major = bytes[6];
    let (hlen, start) = if major == 1 {
        (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10)
    } else {
        if bytes.len() < 12 {
            return Err("truncated header".into());
        }
        (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
    };
    let header = std::str::from_utf8(bytes.get(start..start + hlen).ok_or("truncated header")?)
        .map_err(|_| "header is not text")?;
    let field = |key: &str| -> Option<&str> {
        let i = header.find(&format!("'{key}'"))?;
        let rest = &header[i + key.len() + 2..];
        let rest = rest.trim_start().strip_prefix(':')?.trim_start();
        Some(rest)
    };
    let descr = field("descr").ok_or("no descr")?;
    let elem = if descr.starts_with("'<f4'") {
        4
    } else if descr.starts_with("'<f8'") {
        8
    } else {
        return Err(format!(
            "dtype {} unsupported (need little-endian float32 or float64)",
            &descr[..descr.find(',').unwrap_or(descr.len())]
        ));
    };
    if field("fortran_order").is_some_and(|v| v.starts_with("True")) {
        return Err("Fortran order unsupported; save with np.ascontiguousarray".into());
    }
    let shape = field("shape").ok_or("no shape")?;
    let inner = shape.strip_prefix('(').and_then(|s| s.split(')').next()).ok_or("bad shape")?;
    let dims: Vec<usize> = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().map_err(|_| format!("bad dimension {s}")))
        .collect::<Result<_, _>>()?;
    if dims.len() != 2 {
        return Err(format!("expected a 2-D array [classes, dim], got shape {dims:?}"));
    }
    let body = &bytes[start + hlen..];
    let n = dims[0] * dims[1];
    if body.len() < n * elem {
        return Err(format!("truncated data: {} bytes for {n} values", body.len()));
    }
    let data = if elem == 4 {
        body.chunks_exact(4).take(n).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
    } else {
        body.chunks_exact(8)
            .take(n)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32)
            .collect()
    };
    Ok(Npy2 { rows: dims[0], cols: dims[1], data })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(descr: &str, shape: &str, payload: &[u8]) -> Vec<u8> {
        let mut h = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
        while (10 + h.len() + 1) % 64 != 0 {
            h.push(' ');
        }
        h.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend((h.len() as u16).to_le_bytes());
        out.extend(h.as_bytes());
        out.extend(payload);
        out
    }

    #[test]
    fn reads_float32_and_float64_matrices() {
        let payload: Vec<u8> =
            [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let a = parse(&npy("<f4", "(2, 3)", &payload)).unwrap();
        assert_eq!((a.rows, a.cols), (2, 3));
        assert_eq!(a.data[5], 6.0);
        let payload: Vec<u8> = [1.5f64, 2.5].iter().flat_map(|v| v.to_le_bytes()).collect();
        let b = parse(&npy("<f8", "(1, 2)", &payload)).unwrap();
        assert_eq!(b.data, vec![1.5, 2.5]);
    }

    #[test]
    fn refuses_other_layouts_with_a_reason() {
        assert!(parse(b"hello").unwrap_err().contains("not a .npy"));
        let e = parse(&npy("<f4", "(6,)", &[0; 24])).unwrap_err();
        assert!(e.contains("2-D"), "{e}");
        let e = parse(&npy("<i8", "(1, 1)", &[0; 8])).unwrap_err();
        assert!(e.contains("unsupported"), "{e}");
    }
}
