//! The height-map datagram format, version 1 (`docs/height-map-feed.md`):
//! an elevation map in grid_map layout (named layers, column-major data,
//! circular-buffer start index, resolution, position, frame; NaN unknown),
//! cut into UDP datagrams of at most [`MAX_DATAGRAM`] bytes (one Ethernet
//! MTU). Every datagram repeats the map's geometry, so any one of them
//! says what it belongs to. Little-endian:
//!
//! | offset | type | field |
//! |---:|---|---|
//! | 0 | `[u8; 4]` | magic `DFHM` |
//! | 4 | `u8` | version ([`VERSION`]) |
//! | 5 | `u8` | layer count (1..=[`MAX_LAYERS`]) |
//! | 6 | `u8` | this chunk's layer index |
//! | 7 | `u8` | reserved, 0 |
//! | 8 | `u32` | map sequence number (+1 per map) |
//! | 12 | `u64` | map timestamp (ns, the mapper's clock) |
//! | 20 | `f32` | resolution (m per cell) |
//! | 24 | `u16` x 2 | size: cells along the map frame's x and y |
//! | 28 | `f32` x 2 | position: the map centre in the map frame (m) |
//! | 36 | `u16` x 2 | circular-buffer start index |
//! | 40 | `[u8; 16]` | frame id, NUL padded |
//! | 56 | `[u8; 16]` | layer name, NUL padded |
//! | 72 | `u32` | first cell: column-major buffer index `i + j * size_x` |
//! | 76 | `u16` | cells in this chunk `n` (1..=[`MAX_CHUNK_CELLS`]) |
//! | 78 | `u16` | chunk index (over all layers of the map) |
//! | 80 | `u16` | chunk count |
//! | 82 | `u16` | reserved, 0 |
//! | 84 | `f32` x n | heights (m), NaN unknown |
//! | 84 + 4n | `u32` | CRC-32 of every byte before it |

use byteorder::{ByteOrder, LittleEndian as LE};
use dreamflow_core::weight_file::crc32::crc32;

/// Magic bytes.
pub const MAGIC: [u8; 4] = *b"DFHM";
/// Format version.
pub const VERSION: u8 = 1;
/// Header length.
pub const HEADER_LEN: usize = 84;
/// Cells per datagram at most (a 1,368-byte datagram; 1,472 fit one
/// Ethernet frame).
pub const MAX_CHUNK_CELLS: usize = 320;
/// Largest datagram.
pub const MAX_DATAGRAM: usize = HEADER_LEN + 4 * MAX_CHUNK_CELLS + 4;
/// Layers per map at most.
pub const MAX_LAYERS: usize = 8;
/// Cells per layer at most (256 x 256).
pub const MAX_CELLS: usize = 65_536;
/// Length of the frame id and layer name fields.
pub const NAME_LEN: usize = 16;

/// Why a datagram does not decode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DatagramError {
    /// Too short for the header, or its length is not the header's.
    Length {
        /// Bytes the header implies.
        need: usize,
        /// Bytes present.
        got: usize,
    },
    /// Not `DFHM`.
    Magic,
    /// Another version.
    Version(u8),
    /// The CRC does not match.
    Crc,
    /// A field out of range (named).
    Field(&'static str),
}

impl core::fmt::Display for DatagramError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Length { need, got } => write!(f, "datagram of {got} bytes, expected {need}"),
            Self::Magic => write!(f, "not a DFHM datagram"),
            Self::Version(v) => write!(f, "datagram version {v}, expected {VERSION}"),
            Self::Crc => write!(f, "datagram CRC mismatch"),
            Self::Field(k) => write!(f, "datagram field `{k}` out of range"),
        }
    }
}

/// A map's geometry, as every datagram of it repeats.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapMeta {
    /// Map sequence number.
    pub seq: u32,
    /// Mapper timestamp (ns).
    pub stamp_ns: u64,
    /// Cell size (m).
    pub resolution: f32,
    /// Cells along x and y.
    pub size: [u16; 2],
    /// Centre (m, map frame).
    pub position: [f32; 2],
    /// Circular-buffer start index.
    pub start_index: [u16; 2],
    /// Frame id, NUL padded.
    pub frame_id: [u8; NAME_LEN],
    /// Layers in the map.
    pub layer_count: u8,
}

impl MapMeta {
    /// Cells per layer.
    pub fn cells(&self) -> usize {
        self.size[0] as usize * self.size[1] as usize
    }

    /// Chunks of the whole map, each layer cut into [`MAX_CHUNK_CELLS`].
    pub fn chunk_count(&self) -> usize {
        self.layer_count as usize * self.cells().div_ceil(MAX_CHUNK_CELLS)
    }

    /// Same geometry (everything but the sequence number and stamp).
    pub fn same_map(&self, o: &MapMeta) -> bool {
        self.seq == o.seq
            && self.stamp_ns == o.stamp_ns
            && self.resolution.to_bits() == o.resolution.to_bits()
            && self.size == o.size
            && self.position.map(f32::to_bits) == o.position.map(f32::to_bits)
            && self.start_index == o.start_index
            && self.frame_id == o.frame_id
            && self.layer_count == o.layer_count
    }
}

/// One decoded datagram (its cells borrowed from the bytes).
#[derive(Clone, Copy, Debug)]
pub struct Chunk<'a> {
    /// The map's geometry.
    pub meta: MapMeta,
    /// This chunk's layer.
    pub layer: u8,
    /// The layer's name, NUL padded.
    pub layer_name: [u8; NAME_LEN],
    /// First cell (column-major buffer index).
    pub first: u32,
    /// Chunk index.
    pub index: u16,
    /// Chunk count.
    pub count: u16,
    cells: &'a [u8],
}

impl Chunk<'_> {
    /// Cells in the chunk.
    pub fn len(&self) -> usize {
        self.cells.len() / 4
    }

    /// True when it holds no cell (never, for a decoded chunk).
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// Cell `k` of the chunk.
    pub fn cell(&self, k: usize) -> f32 {
        LE::read_f32(&self.cells[4 * k..])
    }

    /// Copies the chunk's cells into `out` (the chunk's length).
    pub fn copy_to(&self, out: &mut [f32]) {
        for (k, o) in out.iter_mut().enumerate().take(self.len()) {
            *o = self.cell(k);
        }
    }
}

/// The name bytes without the NUL padding.
pub fn name(field: &[u8; NAME_LEN]) -> &[u8] {
    let n = field.iter().position(|&b| b == 0).unwrap_or(NAME_LEN);
    &field[..n]
}

/// A NUL-padded name field (`None`: longer than [`NAME_LEN`] or with NUL).
pub fn name_field(s: &str) -> Option<[u8; NAME_LEN]> {
    let b = s.as_bytes();
    if b.len() > NAME_LEN || b.contains(&0) {
        return None;
    }
    let mut f = [0u8; NAME_LEN];
    f[..b.len()].copy_from_slice(b);
    Some(f)
}

/// Decodes one datagram.
pub fn decode(b: &[u8]) -> Result<Chunk<'_>, DatagramError> {
    if b.len() < HEADER_LEN + 4 {
        return Err(DatagramError::Length {
            need: HEADER_LEN + 4,
            got: b.len(),
        });
    }
    if b[..4] != MAGIC {
        return Err(DatagramError::Magic);
    }
    if b[4] != VERSION {
        return Err(DatagramError::Version(b[4]));
    }
    let n = LE::read_u16(&b[76..]) as usize;
    let need = HEADER_LEN + 4 * n + 4;
    if b.len() != need {
        return Err(DatagramError::Length { need, got: b.len() });
    }
    if LE::read_u32(&b[need - 4..]) != crc32(&b[..need - 4]) {
        return Err(DatagramError::Crc);
    }
    let mut frame_id = [0u8; NAME_LEN];
    frame_id.copy_from_slice(&b[40..56]);
    let mut layer_name = [0u8; NAME_LEN];
    layer_name.copy_from_slice(&b[56..72]);
    let meta = MapMeta {
        seq: LE::read_u32(&b[8..]),
        stamp_ns: LE::read_u64(&b[12..]),
        resolution: LE::read_f32(&b[20..]),
        size: [LE::read_u16(&b[24..]), LE::read_u16(&b[26..])],
        position: [LE::read_f32(&b[28..]), LE::read_f32(&b[32..])],
        start_index: [LE::read_u16(&b[36..]), LE::read_u16(&b[38..])],
        frame_id,
        layer_count: b[5],
    };
    let c = Chunk {
        meta,
        layer: b[6],
        layer_name,
        first: LE::read_u32(&b[72..]),
        index: LE::read_u16(&b[78..]),
        count: LE::read_u16(&b[80..]),
        cells: &b[HEADER_LEN..need - 4],
    };
    check(&c)?;
    Ok(c)
}

fn check(c: &Chunk<'_>) -> Result<(), DatagramError> {
    let m = &c.meta;
    let f = DatagramError::Field;
    if m.layer_count == 0 || m.layer_count as usize > MAX_LAYERS {
        return Err(f("layer_count"));
    }
    if c.layer >= m.layer_count {
        return Err(f("layer"));
    }
    if !(m.resolution.is_finite() && m.resolution > 0.0) {
        return Err(f("resolution"));
    }
    if m.size[0] == 0 || m.size[1] == 0 || m.cells() > MAX_CELLS {
        return Err(f("size"));
    }
    if !m.position.iter().all(|v| v.is_finite()) {
        return Err(f("position"));
    }
    if m.start_index[0] >= m.size[0] || m.start_index[1] >= m.size[1] {
        return Err(f("start_index"));
    }
    if c.is_empty() || c.len() > MAX_CHUNK_CELLS {
        return Err(f("cell_count"));
    }
    if c.first as usize + c.len() > m.cells() {
        return Err(f("first"));
    }
    if c.count == 0 || c.index >= c.count || c.count as usize != m.chunk_count() {
        return Err(f("chunk"));
    }
    Ok(())
}

/// Encodes one datagram: the chunk of layer `layer` (named `layer_name`)
/// holding `cells` from buffer index `first`, chunk `index` of `count`.
/// Returns the length, or `None` when a field is out of range or `out` is
/// shorter than [`MAX_DATAGRAM`].
#[allow(clippy::too_many_arguments)]
pub fn encode(
    meta: &MapMeta,
    layer: u8,
    layer_name: &[u8; NAME_LEN],
    first: u32,
    cells: &[f32],
    index: u16,
    count: u16,
    out: &mut [u8],
) -> Option<usize> {
    let need = HEADER_LEN + 4 * cells.len() + 4;
    if out.len() < need || cells.len() > MAX_CHUNK_CELLS {
        return None;
    }
    let b = &mut out[..need];
    b.fill(0);
    b[..4].copy_from_slice(&MAGIC);
    b[4] = VERSION;
    b[5] = meta.layer_count;
    b[6] = layer;
    LE::write_u32(&mut b[8..], meta.seq);
    LE::write_u64(&mut b[12..], meta.stamp_ns);
    LE::write_f32(&mut b[20..], meta.resolution);
    LE::write_u16(&mut b[24..], meta.size[0]);
    LE::write_u16(&mut b[26..], meta.size[1]);
    LE::write_f32(&mut b[28..], meta.position[0]);
    LE::write_f32(&mut b[32..], meta.position[1]);
    LE::write_u16(&mut b[36..], meta.start_index[0]);
    LE::write_u16(&mut b[38..], meta.start_index[1]);
    b[40..56].copy_from_slice(&meta.frame_id);
    b[56..72].copy_from_slice(layer_name);
    LE::write_u32(&mut b[72..], first);
    LE::write_u16(&mut b[76..], cells.len() as u16);
    LE::write_u16(&mut b[78..], index);
    LE::write_u16(&mut b[80..], count);
    for (k, v) in cells.iter().enumerate() {
        LE::write_f32(&mut b[HEADER_LEN + 4 * k..], *v);
    }
    let c = crc32(&b[..need - 4]);
    LE::write_u32(&mut b[need - 4..], c);
    // What it wrote must decode (fields in range).
    decode(b).ok()?;
    Some(need)
}

/// Calls `emit` with every datagram of a map whose layers are
/// `layers[k] = (name, column-major cells)`, in chunk order; `false` when
/// the map does not fit the format.
pub fn encode_map(meta: &MapMeta, layers: &[(&str, &[f32])], mut emit: impl FnMut(&[u8])) -> bool {
    let mut meta = *meta;
    meta.layer_count = layers.len() as u8;
    if layers.is_empty() || layers.len() > MAX_LAYERS {
        return false;
    }
    let cells = meta.cells();
    let count = meta.chunk_count();
    if count > u16::MAX as usize {
        return false;
    }
    let mut buf = [0u8; MAX_DATAGRAM];
    let mut index = 0u16;
    for (l, (name, data)) in layers.iter().enumerate() {
        let Some(name) = name_field(name) else {
            return false;
        };
        if data.len() != cells {
            return false;
        }
        for (k, part) in data.chunks(MAX_CHUNK_CELLS).enumerate() {
            let first = (k * MAX_CHUNK_CELLS) as u32;
            let Some(n) = encode(
                &meta,
                l as u8,
                &name,
                first,
                part,
                index,
                count as u16,
                &mut buf,
            ) else {
                return false;
            };
            emit(&buf[..n]);
            index += 1;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec::Vec;

    fn meta() -> MapMeta {
        MapMeta {
            seq: 3,
            stamp_ns: 99,
            resolution: 0.1,
            size: [40, 30],
            position: [1.5, -2.0],
            start_index: [5, 7],
            frame_id: name_field("odom").unwrap(),
            layer_count: 0,
        }
    }

    #[test]
    fn a_map_round_trips_through_its_datagrams() {
        let m = meta();
        let elev: Vec<f32> = (0..1200)
            .map(|k| {
                if k % 7 == 0 {
                    f32::NAN
                } else {
                    k as f32 * 0.01
                }
            })
            .collect();
        let var: Vec<f32> = (0..1200).map(|k| k as f32).collect();
        let mut grams = Vec::new();
        assert!(encode_map(
            &m,
            &[("elevation", &elev), ("variance", &var)],
            |d| grams.push(d.to_vec())
        ));
        assert_eq!(grams.len(), 8); // 2 layers x ceil(1200 / 320)
        let mut back = [std::vec![0f32; 1200], std::vec![0f32; 1200]];
        for g in &grams {
            assert!(g.len() <= MAX_DATAGRAM);
            let c = decode(g).unwrap();
            assert_eq!(c.meta.size, [40, 30]);
            assert_eq!(c.meta.layer_count, 2);
            assert_eq!(name(&c.meta.frame_id), b"odom");
            let first = c.first as usize;
            c.copy_to(&mut back[c.layer as usize][first..first + c.len()]);
        }
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back[0]), bits(&elev));
        assert_eq!(bits(&back[1]), bits(&var));
        let c = decode(&grams[4]).unwrap();
        assert_eq!(name(&c.layer_name), b"variance");
    }

    #[test]
    fn bad_datagrams_are_typed_errors() {
        let m = meta();
        let elev = std::vec![0.0f32; 1200];
        let mut g = Vec::new();
        encode_map(&m, &[("elevation", &elev)], |d| {
            if g.is_empty() {
                g = d.to_vec()
            }
        });
        assert!(decode(&g).is_ok());
        let mut b = g.clone();
        b[100] ^= 1;
        assert_eq!(decode(&b).unwrap_err(), DatagramError::Crc);
        assert!(matches!(
            decode(&g[..g.len() - 1]),
            Err(DatagramError::Length { .. })
        ));
        let mut b = g.clone();
        b[0] = b'X';
        assert_eq!(decode(&b).unwrap_err(), DatagramError::Magic);
        // A field out of range with a good CRC.
        let mut b = g.clone();
        LE::write_u16(&mut b[36..], 40); // start index x = size x
        let n = b.len();
        let c = crc32(&b[..n - 4]);
        LE::write_u32(&mut b[n - 4..], c);
        assert_eq!(decode(&b).unwrap_err(), DatagramError::Field("start_index"));
        assert!(!encode_map(&m, &[("a-name-far-too-long", &elev)], |_| {}));
        assert!(!encode_map(&m, &[("elevation", &elev[..10])], |_| {}));
    }

    proptest::proptest! {
        #[test]
        fn decode_never_panics(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..1500)) {
            let _ = decode(&bytes);
        }
    }
}
