//! Machine-readable output: commands that report figures take `--json` and then print one
//! JSON object as their **last** stdout line.

use serde::Serialize;

/// Prints `value` as one compact JSON line on stdout.
pub fn print_json_line<T: Serialize>(value: &T) -> anyhow::Result<()> {
    println!("{}", serde_json::to_string(value)?);
    Ok(())
}
