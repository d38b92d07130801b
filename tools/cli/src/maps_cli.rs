//! `dreamflow maps decode FILE`: decodes a file of height-map datagrams
//! (`docs/height-map-feed.md`; what `io.map_file` reads, what
//! `dreamflow stub maps --file` and `tools/ros2_bridge/gridmap_bridge.py
//! --file` write) with the runtime's own decoder and assembler, and prints
//! the last complete map of every layer as JSON (NaN as `null`). The
//! bridge's round-trip test reads it.

use clap::Subcommand;
use dreamflow_io::maps::{split_datagrams, Assembler};
use dreamflow_link::heightmap::{self, decode};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// `dreamflow maps ...`.
#[derive(Subcommand)]
pub enum MapsCommand {
    /// Decode a file of height-map datagrams and print its maps as JSON.
    Decode {
        /// The file (datagrams back to back).
        file: PathBuf,
    },
}

/// Runs a `maps` command.
pub fn run(cmd: MapsCommand) -> Result<(), String> {
    match cmd {
        MapsCommand::Decode { file } => decode_file(&file),
    }
}

fn text(field: &[u8; heightmap::NAME_LEN]) -> String {
    String::from_utf8_lossy(heightmap::name(field)).into_owned()
}

fn decode_file(path: &Path) -> Result<(), String> {
    let bytes =
        crate::files::read_capped(path, crate::files::MAX_DATAGRAM_FILE_BYTES, "datagram file")?;
    // The layers and frame present (first pass), then the runtime's
    // assembler once per layer.
    let mut layers: Vec<String> = Vec::new();
    let mut frame = None;
    let (mut datagrams, mut undecodable) = (0u64, 0u64);
    for d in split_datagrams(&bytes) {
        datagrams += 1;
        match decode(d) {
            Ok(c) => {
                let name = text(&c.layer_name);
                if !layers.contains(&name) {
                    layers.push(name);
                }
                frame.get_or_insert_with(|| text(&c.meta.frame_id));
            }
            Err(_) => undecodable += 1,
        }
    }
    let Some(frame) = frame else {
        return Err(format!(
            "{}: no decodable datagram ({datagrams} datagrams)",
            path.display()
        ));
    };
    let mut out = serde_json::Map::new();
    let mut meta_json = Value::Null;
    for name in &layers {
        let mut asm = Assembler::new(name, &frame);
        for d in split_datagrams(&bytes) {
            asm.push(d);
        }
        let c = asm.counters;
        let counters = json!({
            "datagrams": c.datagrams, "crc_errors": c.crc_errors, "bad": c.bad,
            "maps": c.maps, "incomplete": c.incomplete, "stale": c.stale,
            "wrong_frame": c.wrong_frame,
        });
        let Some(g) = &asm.complete else {
            out.insert(
                name.clone(),
                json!({ "complete": false, "counters": counters }),
            );
            continue;
        };
        let m = g.meta;
        meta_json = json!({
            "seq": m.seq,
            "stamp_ns": m.stamp_ns,
            "resolution": m.resolution,
            "size": m.size,
            "position": m.position,
            "start_index": m.start_index,
            "frame_id": text(&m.frame_id),
            "layer_count": m.layer_count,
        });
        let data: Vec<Value> = g
            .data
            .iter()
            .map(|v| if v.is_finite() { json!(v) } else { Value::Null })
            .collect();
        out.insert(
            name.clone(),
            json!({ "complete": true, "counters": counters, "data": data }),
        );
    }
    let doc = json!({
        "file": path.display().to_string(),
        "datagrams": datagrams,
        "undecodable": undecodable,
        "map": meta_json,
        "layers": Value::Object(out),
    });
    crate::say(format_args!("{doc}"));
    Ok(())
}
