//! Imports Aria data into an egovox recording without the CLI (the same code `egovox import`
//! runs), then prints the import summary and the recording's inspect table.
//!
//! ```text
//! cargo run -p egovox-recording --example import_aria -- KIND SRC OUT.mcap \
//!     [--vrs FILE] [--resize-rgb N] [--resize-slam WxH] [--no-images] [--strict]
//! ```
//!
//! `recordings/adt-test-clip.mcap` was made with
//! `cargo run --release -p egovox-recording --example import_aria -- adt
//! testdata/aria/adt_test_sequence recordings/adt-test-clip.mcap`.

use std::path::PathBuf;
use std::process::ExitCode;

use egovox_import::{ImportKind, ImportOptions, import};

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), String> {
    let mut args = std::env::args().skip(1);
    let mut positional = Vec::new();
    let mut options = ImportOptions::default();
    while let Some(a) = args.next() {
        let mut value = |flag: &str| args.next().ok_or(format!("{flag} needs a value"));
        match a.as_str() {
            "--vrs" => options.vrs = Some(PathBuf::from(value("--vrs")?)),
            "--resize-rgb" => {
                options.resize_rgb = Some(
                    value("--resize-rgb")?
                        .parse()
                        .map_err(|_| "bad --resize-rgb")?,
                )
            }
            "--resize-slam" => {
                let v = value("--resize-slam")?;
                let (w, h) = v.split_once('x').ok_or("--resize-slam takes WxH")?;
                let n = |s: &str| {
                    s.parse::<u32>()
                        .map_err(|_| "bad --resize-slam".to_string())
                };
                options.resize_slam = Some((n(w)?, n(h)?));
            }
            "--no-images" => options.no_images = true,
            "--strict" => options.strict = true,
            f if f.starts_with("--") => return Err(format!("unknown flag {f}")),
            _ => positional.push(a),
        }
    }
    let [kind, src, out] = positional.as_slice() else {
        return Err("usage: import_aria KIND SRC OUT.mcap [--vrs FILE] [--resize-rgb N] [--resize-slam WxH] [--no-images] [--strict]".into());
    };
    let kind: ImportKind = kind.parse()?;
    let report = import(kind, src.as_ref(), out.as_ref(), &options).map_err(|e| e.to_string())?;
    print!("{}", report.to_text());
    let inspect = egovox_recording::inspect(out).map_err(|e| e.to_string())?;
    print!("{}", inspect.to_table());
    Ok(())
}
