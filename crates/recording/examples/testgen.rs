//! Writes a synthetic Aria recording: `cargo run -p egovox-recording --example testgen -- OUT.mcap [SECONDS]`.

use egovox_recording::testgen::{TestRecordingSpec, write_test_recording};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = args.next().ok_or("usage: testgen OUT.mcap [SECONDS]")?;
    let seconds = match args.next() {
        Some(s) => s.parse::<f64>()?,
        None => 3.0,
    };
    let spec = TestRecordingSpec {
        seconds,
        ..Default::default()
    };
    let summary = write_test_recording(&out, &spec)?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    print!("{}", egovox_recording::inspect(&out)?.to_table());
    Ok(())
}
