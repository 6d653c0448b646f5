//! efm3d's oriented-box CSV (`snippet_obbs.csv`, `tracked_scene_obbs.csv`, `gt_scene_obbs.csv`):
//! writing boxes in that format and reading them back (`egovox_import::export_obbs` writes a
//! recording's `Boxes` channel with it).
//!
//! One row per box per message; `time_ns` is the message's header stamp, the pose is
//! `T_world_object` (quaternion w, x, y, z), `scale_*` are full side lengths, `name` the class
//! name, `instance` the instance id, `sem_id` the class id and `prob` the probability. Floats are
//! written in Rust's shortest round-trip form, so reading a written file gives the same values.

use std::collections::BTreeMap;

use std::io::Write;
use std::path::Path;

use egovox_proto::v1;

use crate::csv::{CsvReader, quote};
use crate::diagnostics::Diagnostics;
use crate::error::FormatError;

/// Header of the efm3d OBB CSV.
pub const OBB_CSV_HEADER: &str = "time_ns,tx_world_object,ty_world_object,tz_world_object,qw_world_object,qx_world_object,qy_world_object,qz_world_object,scale_x,scale_y,scale_z,name,instance,sem_id,prob";

/// One row: a box at a time.
#[derive(Debug, Clone, PartialEq)]
pub struct ObbRow {
    /// `time_ns`.
    pub time_ns: i64,
    /// 1-based line of the row in its file (for error messages of later checks).
    pub line: u64,
    /// `prob`; None for efm3d's -1, which marks a box without a probability (ground truth,
    /// mapper output). The box's `probability` is then 1.
    pub prob: Option<f32>,
    /// The box.
    pub obb: v1::OrientedBox,
}

/// Writes one CSV row per box.
pub fn write_obb_rows<'a, W: Write>(
    mut w: W,
    rows: impl IntoIterator<Item = (i64, &'a v1::OrientedBox)>,
) -> std::io::Result<u64> {
    writeln!(w, "{OBB_CSV_HEADER}")?;
    let mut n = 0;
    for (t, b) in rows {
        let p = b.t_world_object.unwrap_or_default();
        let s = b.size.unwrap_or_default();
        writeln!(
            w,
            "{t},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            p.tx,
            p.ty,
            p.tz,
            p.qw,
            p.qx,
            p.qy,
            p.qz,
            s.x,
            s.y,
            s.z,
            quote(&b.class_name),
            b.instance_id,
            b.class_id,
            b.probability
        )?;
        n += 1;
    }
    w.flush()?;
    Ok(n)
}

/// Reads an efm3d OBB CSV; any bad row is an error naming file, line and column.
pub fn read_obb_csv(path: &Path) -> Result<Vec<ObbRow>, FormatError> {
    read_obb_csv_with(path, &mut Diagnostics::new(true))
}

/// Reads an efm3d OBB CSV, skipping rows with non-finite values or invalid poses or sizes (a
/// warning each, or an error when `diag` is strict).
pub fn read_obb_csv_with(path: &Path, diag: &mut Diagnostics) -> Result<Vec<ObbRow>, FormatError> {
    let mut r = CsvReader::open(path)?;
    let names: Vec<&str> = OBB_CSV_HEADER.split(',').collect();
    let cols: Vec<usize> = names
        .iter()
        .map(|n| r.column(n))
        .collect::<Result<_, _>>()?;
    let mut out = Vec::new();
    let mut rows = 0;
    'rows: while r.next_row()? {
        rows += 1;
        let time_ns = r.i64(cols[0])?;
        let line = r.line();
        let mut v = [0f64; 10];
        for k in 0..10 {
            v[k] = r.f64(cols[k + 1])?;
            if !v[k].is_finite() {
                diag.skip_row(
                    r.at(cols[k + 1]),
                    "non-finite value",
                    format!("`{}` is not finite; box skipped", r.str(cols[k + 1])),
                )?;
                continue 'rows;
            }
        }
        let prob = r.f64(cols[14])? as f32;
        // efm3d writes -1 for a box without a probability.
        let (prob, stored) = if prob == -1.0 {
            (None, 1.0)
        } else {
            (Some(prob), prob)
        };
        let obb = v1::OrientedBox {
            t_world_object: Some(v1::Pose {
                qw: v[3],
                qx: v[4],
                qy: v[5],
                qz: v[6],
                tx: v[0],
                ty: v[1],
                tz: v[2],
            }),
            size: Some(v1::Vec3 {
                x: v[7],
                y: v[8],
                z: v[9],
            }),
            class_id: i32::try_from(r.i64(cols[13])?)
                .map_err(|_| FormatError::parse(r.at(cols[13]), "sem_id does not fit in i32"))?,
            class_name: r.str(cols[11]).to_string(),
            instance_id: r.i64(cols[12])?,
            probability: stored,
            class_probs: Vec::new(),
        };
        if let Err(e) = obb.to_obb() {
            diag.skip_row(r.here(), "invalid box", format!("{e}; box skipped"))?;
            continue;
        }
        out.push(ObbRow {
            time_ns,
            line,
            prob,
            obb,
        });
    }
    let input = diag.input(path);
    input.rows += rows;
    input.used += out.len() as u64;
    Ok(out)
}

/// Groups rows by `time_ns` (ascending), keeping the file order of boxes within a time.
pub fn group_by_time(rows: Vec<ObbRow>) -> Vec<(i64, Vec<v1::OrientedBox>)> {
    let mut map: BTreeMap<i64, Vec<v1::OrientedBox>> = BTreeMap::new();
    for r in rows {
        map.entry(r.time_ns).or_default().push(r.obb);
    }
    map.into_iter().collect()
}
