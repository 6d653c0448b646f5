//! Indexed triangle meshes: area, enclosed volume, edge topology, and PLY files (write binary or
//! ASCII; read the subset egovox writes: float xyz [+ float normals], triangle faces).

use std::collections::HashMap;
use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::path::Path;

use crate::error::SceneError;

/// An indexed triangle mesh in world coordinates (m); triangles wind counter-clockwise seen from
/// outside, i.e. their normals point out of the occupied (or behind-surface) side.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<[f32; 3]>,
    /// Vertex indices of each triangle.
    pub triangles: Vec<[u32; 3]>,
    /// Unit vertex normals, one per vertex, when computed.
    pub normals: Option<Vec<[f32; 3]>>,
}

/// PLY encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyFormat {
    /// binary_little_endian 1.0.
    Binary,
    /// ascii 1.0.
    Ascii,
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f64; 3] {
    [
        f64::from(a[0]) - f64::from(b[0]),
        f64::from(a[1]) - f64::from(b[1]),
        f64::from(a[2]) - f64::from(b[2]),
    ]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

impl Mesh {
    /// Number of triangles.
    pub fn num_triangles(&self) -> usize {
        self.triangles.len()
    }

    fn corners(&self, t: &[u32; 3]) -> [[f32; 3]; 3] {
        t.map(|i| self.vertices[i as usize])
    }

    /// Total surface area (m^2).
    pub fn area(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = self.corners(t);
                0.5 * norm(cross(sub(b, a), sub(c, a)))
            })
            .sum()
    }

    /// Signed enclosed volume (m^3) by the divergence theorem: positive for a closed mesh with
    /// outward normals. Computed about the vertex centroid, which keeps rounding small far from
    /// the world origin.
    pub fn volume(&self) -> f64 {
        if self.vertices.is_empty() {
            return 0.0;
        }
        let n = self.vertices.len() as f64;
        let mut c = [0.0f64; 3];
        for v in &self.vertices {
            for a in 0..3 {
                c[a] += f64::from(v[a]) / n;
            }
        }
        let rel = |v: [f32; 3]| {
            [
                f64::from(v[0]) - c[0],
                f64::from(v[1]) - c[1],
                f64::from(v[2]) - c[2],
            ]
        };
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, cc] = self.corners(t).map(rel);
                let x = cross(b, cc);
                (a[0] * x[0] + a[1] * x[1] + a[2] * x[2]) / 6.0
            })
            .sum()
    }

    /// Area-weighted unit vertex normals (stored in `normals`).
    pub fn compute_normals(&mut self) {
        let mut acc = vec![[0.0f64; 3]; self.vertices.len()];
        for t in &self.triangles {
            let [a, b, c] = self.corners(t);
            let n = cross(sub(b, a), sub(c, a));
            for &i in t {
                for k in 0..3 {
                    acc[i as usize][k] += n[k];
                }
            }
        }
        self.normals = Some(
            acc.into_iter()
                .map(|n| {
                    let l = norm(n);
                    if l > 0.0 {
                        [(n[0] / l) as f32, (n[1] / l) as f32, (n[2] / l) as f32]
                    } else {
                        [0.0; 3]
                    }
                })
                .collect(),
        );
    }

    /// How many triangles use each undirected edge, sorted by edge.
    pub fn edge_use_counts(&self) -> Vec<((u32, u32), u32)> {
        let mut m: HashMap<(u32, u32), u32> = HashMap::with_capacity(self.triangles.len() * 2);
        for t in &self.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                *m.entry((a.min(b), a.max(b))).or_insert(0) += 1;
            }
        }
        let mut v: Vec<_> = m.into_iter().collect();
        v.sort_unstable();
        v
    }

    /// Whether every edge is shared by exactly two triangles, with opposite directions (closed
    /// and consistently oriented).
    pub fn is_watertight(&self) -> bool {
        let mut m: HashMap<(u32, u32), i32> = HashMap::with_capacity(self.triangles.len() * 2);
        for t in &self.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                // +1 for a->b with a < b, -1 for the reverse: a consistent pair sums to 0.
                let (key, s) = if a < b { ((a, b), 1) } else { ((b, a), -1) };
                let e = m.entry(key).or_insert(0);
                *e += s * 1000 + 1;
            }
        }
        !m.is_empty() && m.values().all(|&v| v == 2)
    }

    /// Writes the mesh as PLY (vertices as float x y z [nx ny nz], faces as uchar-counted int lists).
    pub fn write_ply(&self, path: &Path, format: PlyFormat) -> Result<(), SceneError> {
        let io = |source| SceneError::Io {
            action: "write PLY",
            source,
            path: path.to_owned(),
        };
        let file = std::fs::File::create(path).map_err(io)?;
        let mut w = BufWriter::new(file);
        self.write_ply_to(&mut w, format).map_err(io)?;
        w.flush().map_err(io)
    }

    /// Writes the mesh as PLY to any writer.
    pub fn write_ply_to<W: Write>(&self, w: &mut W, format: PlyFormat) -> std::io::Result<()> {
        let normals = self
            .normals
            .as_ref()
            .filter(|n| n.len() == self.vertices.len());
        let fmt = match format {
            PlyFormat::Binary => "binary_little_endian",
            PlyFormat::Ascii => "ascii",
        };
        writeln!(w, "ply\nformat {fmt} 1.0\ncomment egovox-scene mesh")?;
        writeln!(w, "element vertex {}", self.vertices.len())?;
        writeln!(w, "property float x\nproperty float y\nproperty float z")?;
        if normals.is_some() {
            writeln!(w, "property float nx\nproperty float ny\nproperty float nz")?;
        }
        writeln!(w, "element face {}", self.triangles.len())?;
        writeln!(w, "property list uchar int vertex_indices\nend_header")?;
        for (i, v) in self.vertices.iter().enumerate() {
            let n = normals.map(|n| n[i]);
            match format {
                PlyFormat::Binary => {
                    for x in v.iter().chain(n.iter().flatten()) {
                        w.write_all(&x.to_le_bytes())?;
                    }
                }
                PlyFormat::Ascii => {
                    write!(w, "{} {} {}", v[0], v[1], v[2])?;
                    if let Some(n) = n {
                        write!(w, " {} {} {}", n[0], n[1], n[2])?;
                    }
                    writeln!(w)?;
                }
            }
        }
        for t in &self.triangles {
            match format {
                PlyFormat::Binary => {
                    w.write_all(&[3u8])?;
                    for &i in t {
                        w.write_all(&(i as i32).to_le_bytes())?;
                    }
                }
                PlyFormat::Ascii => writeln!(w, "3 {} {} {}", t[0], t[1], t[2])?,
            }
        }
        Ok(())
    }

    /// Reads a PLY file: ascii or binary little endian, float vertex x y z (optional nx ny nz,
    /// other float vertex properties skipped), faces as a list of 3 int/uint indices.
    pub fn read_ply(path: &Path) -> Result<Mesh, SceneError> {
        let file = std::fs::File::open(path).map_err(|source| SceneError::Io {
            action: "open PLY",
            source,
            path: path.to_owned(),
        })?;
        read_ply_from(BufReader::new(file)).map_err(|reason| SceneError::Ply {
            reason,
            path: path.to_owned(),
        })
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Scalar {
    U8,
    I32,
    U32,
    F32,
}

impl Scalar {
    fn parse(s: &str) -> Result<Self, String> {
        match s {
            "uchar" | "uint8" => Ok(Scalar::U8),
            "int" | "int32" => Ok(Scalar::I32),
            "uint" | "uint32" => Ok(Scalar::U32),
            "float" | "float32" => Ok(Scalar::F32),
            _ => Err(format!("unsupported property type '{s}'")),
        }
    }

    fn size(self) -> usize {
        match self {
            Scalar::U8 => 1,
            _ => 4,
        }
    }
}

fn read_scalar<R: Read>(r: &mut R, t: Scalar) -> Result<f64, String> {
    let mut b = [0u8; 4];
    r.read_exact(&mut b[..t.size()])
        .map_err(|e| format!("truncated binary body: {e}"))?;
    Ok(match t {
        Scalar::U8 => f64::from(b[0]),
        Scalar::I32 => f64::from(i32::from_le_bytes(b)),
        Scalar::U32 => f64::from(u32::from_le_bytes(b)),
        Scalar::F32 => f64::from(f32::from_le_bytes(b)),
    })
}

fn read_ply_from<R: BufRead>(mut r: R) -> Result<Mesh, String> {
    let mut line = String::new();
    let next_line = |r: &mut R, line: &mut String| -> Result<(), String> {
        line.clear();
        let n = r
            .read_line(line)
            .map_err(|e| format!("unreadable header: {e}"))?;
        if n == 0 {
            return Err("header ends before end_header".into());
        }
        Ok(())
    };
    next_line(&mut r, &mut line)?;
    if line.trim() != "ply" {
        return Err("missing 'ply' magic".into());
    }
    let mut binary = None;
    let (mut nv, mut nf) = (None, None);
    let mut vprops: Vec<(String, Scalar)> = Vec::new();
    let mut flist: Option<(Scalar, Scalar)> = None;
    let mut current = "";
    loop {
        next_line(&mut r, &mut line)?;
        let toks: Vec<&str> = line.split_whitespace().collect();
        match toks.as_slice() {
            ["end_header"] => break,
            ["format", "ascii", _] => binary = Some(false),
            ["format", "binary_little_endian", _] => binary = Some(true),
            ["format", f, _] => return Err(format!("unsupported format '{f}'")),
            ["comment", ..] | ["obj_info", ..] | [] => {}
            ["element", name, count] => {
                let c: usize = count
                    .parse()
                    .map_err(|_| format!("bad element count '{count}'"))?;
                match *name {
                    "vertex" => {
                        nv = Some(c);
                        current = "vertex";
                    }
                    "face" => {
                        nf = Some(c);
                        current = "face";
                    }
                    other => return Err(format!("unsupported element '{other}'")),
                }
            }
            ["property", "list", ct, it, _] if current == "face" => {
                flist = Some((Scalar::parse(ct)?, Scalar::parse(it)?));
            }
            ["property", t, name] if current == "vertex" => {
                vprops.push(((*name).to_owned(), Scalar::parse(t)?));
            }
            _ => return Err(format!("unsupported header line '{}'", line.trim())),
        }
    }
    let binary = binary.ok_or("no format line")?;
    let nv = nv.ok_or("no vertex element")?;
    let nf = nf.unwrap_or(0);
    let pos = |n: &str| vprops.iter().position(|(p, _)| p == n);
    let (ix, iy, iz) = match (pos("x"), pos("y"), pos("z")) {
        (Some(x), Some(y), Some(z)) => (x, y, z),
        _ => return Err("vertex element lacks x, y or z".into()),
    };
    let normal_idx = match (pos("nx"), pos("ny"), pos("nz")) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let (count_t, index_t) = if nf > 0 {
        flist.ok_or("face element without a vertex index list")?
    } else {
        (Scalar::U8, Scalar::I32)
    };
    let mut mesh = Mesh {
        vertices: Vec::with_capacity(nv),
        triangles: Vec::with_capacity(nf),
        normals: normal_idx.map(|_| Vec::with_capacity(nv)),
    };
    let mut vals = vec![0.0f64; vprops.len()];
    let mut tokens: Box<dyn Iterator<Item = String>> = if binary {
        Box::new(std::iter::empty())
    } else {
        let mut body = String::new();
        r.read_to_string(&mut body)
            .map_err(|e| format!("unreadable body: {e}"))?;
        Box::new(
            body.split_whitespace()
                .map(str::to_owned)
                .collect::<Vec<_>>()
                .into_iter(),
        )
    };
    let mut next_num = |r: &mut R, t: Scalar| -> Result<f64, String> {
        if binary {
            read_scalar(r, t)
        } else {
            let tok = tokens.next().ok_or("body ends early")?;
            tok.parse::<f64>()
                .map_err(|_| format!("bad number '{tok}' in body"))
        }
    };
    for _ in 0..nv {
        for (k, (_, t)) in vprops.iter().enumerate() {
            vals[k] = next_num(&mut r, *t)?;
        }
        mesh.vertices
            .push([vals[ix] as f32, vals[iy] as f32, vals[iz] as f32]);
        if let (Some(ns), Some(idx)) = (mesh.normals.as_mut(), normal_idx) {
            ns.push(idx.map(|i| vals[i] as f32));
        }
    }
    for f in 0..nf {
        let n = next_num(&mut r, count_t)?;
        if n != 3.0 {
            return Err(format!(
                "face {f} has {n} vertices (only triangles are read)"
            ));
        }
        let mut t = [0u32; 3];
        for slot in &mut t {
            let i = next_num(&mut r, index_t)?;
            if !(i >= 0.0 && (i as usize) < nv) {
                return Err(format!("face {f} index {i} outside 0..{nv}"));
            }
            *slot = i as u32;
        }
        mesh.triangles.push(t);
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetra() -> Mesh {
        Mesh {
            vertices: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
            normals: None,
        }
    }

    #[test]
    fn tetra_area_volume_topology() {
        let m = tetra();
        assert!((m.volume() - 1.0 / 6.0).abs() < 1e-12);
        let area = 1.5 + 3f64.sqrt() / 2.0;
        assert!((m.area() - area).abs() < 1e-6);
        assert!(m.is_watertight());
        assert!(m.edge_use_counts().iter().all(|(_, c)| *c == 2));
        let mut flipped = m.clone();
        flipped.triangles[0] = [0, 1, 2];
        assert!(
            !flipped.is_watertight(),
            "one flipped face breaks orientation"
        );
        let mut open = m.clone();
        open.triangles.pop();
        assert!(!open.is_watertight());
    }

    #[test]
    fn ply_round_trips_binary_and_ascii() {
        let mut m = tetra();
        m.compute_normals();
        let dir = tempfile::tempdir().unwrap();
        for (name, fmt) in [("b.ply", PlyFormat::Binary), ("a.ply", PlyFormat::Ascii)] {
            let p = dir.path().join(name);
            m.write_ply(&p, fmt).unwrap();
            let back = Mesh::read_ply(&p).unwrap();
            assert_eq!(back, m, "{name}");
        }
        let p = dir.path().join("bad.ply");
        std::fs::write(
            &p,
            "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n",
        )
        .unwrap();
        let e = Mesh::read_ply(&p).unwrap_err().to_string();
        assert!(
            e.contains("lacks x, y or z") && e.ends_with("bad.ply"),
            "{e}"
        );
        std::fs::write(&p, "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n3 0 1 2\n").unwrap();
        let e = Mesh::read_ply(&p).unwrap_err().to_string();
        assert!(e.contains("face 0 index 1"), "{e}");
    }
}
