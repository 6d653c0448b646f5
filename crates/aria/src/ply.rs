//! A reader of triangle meshes in PLY (ascii, binary little- and big-endian): vertex `x y z`,
//! optional `nx ny nz` and `red green blue`, faces as vertex index lists (polygons are fanned
//! into triangles).

use std::path::Path;

use egovox_proto::v1;

use crate::error::{FormatError, Location};

#[derive(Clone, Copy, PartialEq)]
enum Format {
    Ascii,
    Little,
    Big,
}

#[derive(Clone, Copy, Debug)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
}

enum Property {
    Scalar(String, Scalar),
    List(String, Scalar, Scalar),
}

struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

/// Reads values one at a time from the body in the file's format.
struct Body<'a> {
    data: &'a [u8],
    pos: usize,
    format: Format,
    tokens: std::str::SplitAsciiWhitespace<'a>,
}

impl Body<'_> {
    fn value(&mut self, s: Scalar) -> Result<f64, String> {
        if self.format == Format::Ascii {
            let t = self.tokens.next().ok_or("the file ends early")?;
            return t
                .parse::<f64>()
                .map_err(|_| format!("`{t}` is not a number"));
        }
        let n = s.size();
        let b = self
            .data
            .get(self.pos..self.pos + n)
            .ok_or("the file ends early")?;
        self.pos += n;
        let mut a = [0u8; 8];
        a[..n].copy_from_slice(b);
        if self.format == Format::Big {
            a[..n].reverse();
        }
        Ok(match s {
            Scalar::I8 => f64::from(a[0] as i8),
            Scalar::U8 => f64::from(a[0]),
            Scalar::I16 => f64::from(i16::from_le_bytes([a[0], a[1]])),
            Scalar::U16 => f64::from(u16::from_le_bytes([a[0], a[1]])),
            Scalar::I32 => f64::from(i32::from_le_bytes([a[0], a[1], a[2], a[3]])),
            Scalar::U32 => f64::from(u32::from_le_bytes([a[0], a[1], a[2], a[3]])),
            Scalar::F32 => f64::from(f32::from_le_bytes([a[0], a[1], a[2], a[3]])),
            Scalar::F64 => f64::from_le_bytes(a),
        })
    }
}

/// `v` as a whole number in `0..=max`, if it is one.
fn whole(v: f64, max: usize) -> Option<usize> {
    (v.fract() == 0.0 && v >= 0.0 && v <= max as f64).then_some(v as usize)
}

/// Reads a PLY mesh into a `Mesh` message (without header; `source` = "gt").
pub fn read_ply(path: &Path) -> Result<v1::Mesh, FormatError> {
    let data = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    parse_ply(&data).map_err(|(line, detail)| {
        FormatError::parse(
            match line {
                Some(l) => Location::line(path, l),
                None => Location::file(path),
            },
            detail,
        )
    })
}

pub fn parse_ply(data: &[u8]) -> Result<v1::Mesh, (Option<u64>, String)> {
    let end = data
        .windows(10)
        .position(|w| w == b"end_header")
        .ok_or((None, "no `end_header` line".to_string()))?;
    let mut body_start = end + 10;
    while body_start < data.len() && data[body_start] != b'\n' {
        body_start += 1;
    }
    body_start += 1;
    let header =
        std::str::from_utf8(&data[..end]).map_err(|_| (None, "header is not text".to_string()))?;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    for (i, line) in header.lines().enumerate() {
        let ln = Some(i as u64 + 1);
        let w: Vec<&str> = line.split_whitespace().collect();
        match w.as_slice() {
            ["ply"] | [] => {}
            ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, _] => {
                format = Some(match *f {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::Little,
                    "binary_big_endian" => Format::Big,
                    other => return Err((ln, format!("unknown format `{other}`"))),
                })
            }
            ["element", name, count] => {
                // Several vertex elements would leave normals and colours out of step with the
                // vertices they belong to.
                if *name == "vertex" && elements.iter().any(|e| e.name == "vertex") {
                    return Err((ln, "a second `vertex` element".to_string()));
                }
                elements.push(Element {
                    name: name.to_string(),
                    count: count
                        .parse()
                        .map_err(|_| (ln, format!("bad element count `{count}`")))?,
                    props: Vec::new(),
                })
            }
            ["property", "list", c, t, name] => {
                let (Some(c), Some(t)) = (Scalar::parse(c), Scalar::parse(t)) else {
                    return Err((ln, format!("unknown list types in `{line}`")));
                };
                elements
                    .last_mut()
                    .ok_or((ln, "property before any element".to_string()))?
                    .props
                    .push(Property::List(name.to_string(), c, t));
            }
            ["property", t, name] => {
                let t = Scalar::parse(t).ok_or((ln, format!("unknown type in `{line}`")))?;
                elements
                    .last_mut()
                    .ok_or((ln, "property before any element".to_string()))?
                    .props
                    .push(Property::Scalar(name.to_string(), t));
            }
            _ => return Err((ln, format!("unexpected header line `{line}`"))),
        }
    }
    let format = format.ok_or((None, "no `format` line".to_string()))?;
    let text = if format == Format::Ascii {
        std::str::from_utf8(&data[body_start.min(data.len())..])
            .map_err(|_| (None, "ascii body is not text".to_string()))?
    } else {
        ""
    };
    let mut body = Body {
        data,
        pos: body_start,
        format,
        tokens: text.split_ascii_whitespace(),
    };
    let mut mesh = v1::Mesh {
        source: "gt".into(),
        ..Default::default()
    };
    let mut colors: Vec<u8> = Vec::new();
    for el in &elements {
        let is_vertex = el.name == "vertex";
        let is_face = el.name == "face";
        let find = |n: &str| {
            el.props
                .iter()
                .position(|p| matches!(p, Property::Scalar(name, _) if name == n))
        };
        let xyz = [find("x"), find("y"), find("z")];
        let nrm = [find("nx"), find("ny"), find("nz")];
        let rgb = [find("red"), find("green"), find("blue")];
        if is_vertex && xyz.iter().any(Option::is_none) {
            return Err((None, "vertex element without x, y, z".into()));
        }
        if el.props.is_empty() {
            // Nothing to read, however many the header claims.
            continue;
        }
        // Every item takes at least one byte (binary) or one token (ascii) of the body, so a
        // count beyond the file's size is a damaged header, not a reason to loop or allocate.
        if el.count > data.len() {
            return Err((
                None,
                format!(
                    "element `{}` claims {} items but the file has {} bytes",
                    el.name,
                    el.count,
                    data.len()
                ),
            ));
        }
        let mut vals = vec![0f64; el.props.len()];
        for _ in 0..el.count {
            for (k, p) in el.props.iter().enumerate() {
                match p {
                    Property::Scalar(_, t) => vals[k] = body.value(*t).map_err(|e| (None, e))?,
                    Property::List(name, ct, it) => {
                        let n = body.value(*ct).map_err(|e| (None, e))?;
                        let n = whole(n, data.len()).ok_or_else(|| {
                            (None, format!("list `{name}` claims {n} items (a whole number up to the file size)"))
                        })?;
                        // Bounded by the file size above; the list still has to be there.
                        let mut idx = Vec::with_capacity(n);
                        for _ in 0..n {
                            let v = body.value(*it).map_err(|e| (None, e))?;
                            let i = whole(v, u32::MAX as usize).ok_or_else(|| {
                                (None, format!("list `{name}` holds {v}, not a vertex index"))
                            })?;
                            idx.push(i as u32);
                        }
                        if is_face && (name == "vertex_indices" || name == "vertex_index") {
                            for j in 1..n.saturating_sub(1) {
                                mesh.indices
                                    .extend_from_slice(&[idx[0], idx[j], idx[j + 1]]);
                            }
                        }
                    }
                }
            }
            if is_vertex {
                for c in xyz.iter().flatten() {
                    mesh.vertices.push(vals[*c] as f32);
                }
                if nrm.iter().all(Option::is_some) {
                    for c in nrm.iter().flatten() {
                        mesh.normals.push(vals[*c] as f32);
                    }
                }
                if rgb.iter().all(Option::is_some) {
                    for c in rgb.iter().flatten() {
                        colors.push(vals[*c].clamp(0.0, 255.0) as u8);
                    }
                }
            }
        }
    }
    mesh.colors_rgb = colors;
    let n_vertices = (mesh.vertices.len() / 3) as u32;
    if let Some(bad) = mesh.indices.iter().find(|&&i| i >= n_vertices) {
        return Err((
            None,
            format!("face index {bad} is out of range ({n_vertices} vertices)"),
        ));
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ascii_and_binary_quads_become_triangles() {
        let ascii = b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n";
        let m = parse_ply(ascii).unwrap();
        assert_eq!(m.vertices.len(), 12);
        assert_eq!(m.indices, vec![0, 1, 2, 0, 2, 3]);
        let mut bin = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty double x\nproperty double y\nproperty double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nelement face 1\nproperty list uchar uint vertex_indices\nend_header\n".to_vec();
        for v in [[0.0f64, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 2.5]] {
            for c in v {
                bin.extend_from_slice(&c.to_le_bytes());
            }
            bin.extend_from_slice(&[10, 20, 30]);
        }
        bin.push(3);
        for i in [0u32, 1, 2] {
            bin.extend_from_slice(&i.to_le_bytes());
        }
        let m = parse_ply(&bin).unwrap();
        assert_eq!(m.vertices[8], 2.5);
        assert_eq!(m.colors_rgb.len(), 9);
        assert_eq!(m.indices, vec![0, 1, 2]);
    }
}
