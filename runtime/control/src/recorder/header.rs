//! The log header (first in the file, with its own CRC-32) and the end
//! record (last in the file: record count, last sequence, ring overruns
//! and a CRC-32 digest of every byte before it). Layouts in
//! `docs/control-loop.md`.

use super::codec::{record_len, DecodeError};
use dreamflow_core::capacity::MAX_MAP_CELLS;
use dreamflow_core::weight_file::crc32::crc32;

/// Log file magic.
pub const LOG_MAGIC: [u8; 8] = *b"DFRLOG01";
/// Log format version (2: header CRC and end record).
pub const LOG_VERSION: u16 = 2;
/// Longest kernel path name in a header (bytes).
pub const MAX_KERNELS_LEN: usize = 64;
/// Longest configuration text in a header (bytes): the configuration
/// file's own size cap.
pub const MAX_CONFIG_LEN: usize = 64 * 1024;
/// End record magic.
pub const END_MAGIC: [u8; 8] = *b"DFREND01";
/// Bytes of the end record.
pub const END_LEN: usize = 8 + 8 + 8 + 8 + 4 + 4;

/// What the log header holds.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LogHeader {
    /// Cells per map.
    pub map_cells: u32,
    /// Bytes per record.
    pub record_len: u32,
    /// CRC-32 of the weight file that ran.
    pub weights_crc32: u32,
    /// Kernel path name.
    pub kernels: String,
    /// The loop configuration (TOML) that ran.
    pub config_toml: String,
}

impl LogHeader {
    /// Serializes the header, its CRC-32 last.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::new();
        b.extend_from_slice(&LOG_MAGIC);
        b.extend_from_slice(&LOG_VERSION.to_le_bytes());
        b.extend_from_slice(&self.map_cells.to_le_bytes());
        b.extend_from_slice(&self.record_len.to_le_bytes());
        b.extend_from_slice(&self.weights_crc32.to_le_bytes());
        for s in [&self.kernels, &self.config_toml] {
            b.extend_from_slice(&(s.len() as u32).to_le_bytes());
            b.extend_from_slice(s.as_bytes());
        }
        let crc = crc32(&b);
        b.extend_from_slice(&crc.to_le_bytes());
        b
    }

    /// Parses and checks a header (magic, version, CRC-32, sizes within
    /// their caps, record length matching the map size); returns it and
    /// its length.
    pub fn parse(b: &[u8]) -> Result<(Self, usize), DecodeError> {
        if b.len() < 10 || b[..8] != LOG_MAGIC {
            return Err(DecodeError::Field("log magic"));
        }
        if u16::from_le_bytes([b[8], b[9]]) != LOG_VERSION {
            return Err(DecodeError::Field("log version"));
        }
        let u32_at = |at: usize| -> Result<u32, DecodeError> {
            b.get(at..at + 4)
                .map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
                .ok_or(DecodeError::Truncated)
        };
        let map_cells = u32_at(10)?;
        let record_len_field = u32_at(14)?;
        let weights_crc32 = u32_at(18)?;
        let mut at = 22;
        let mut strings: [String; 2] = Default::default();
        for (i, cap) in [MAX_KERNELS_LEN, MAX_CONFIG_LEN].into_iter().enumerate() {
            let n = u32_at(at)? as usize;
            if n > cap {
                return Err(DecodeError::Field("header string length"));
            }
            let s = b.get(at + 4..at + 4 + n).ok_or(DecodeError::Truncated)?;
            strings[i] = std::str::from_utf8(s)
                .map_err(|_| DecodeError::Field("header string"))?
                .to_string();
            at += 4 + n;
        }
        let stored = u32_at(at)?;
        if crc32(&b[..at]) != stored {
            return Err(DecodeError::Checksum);
        }
        at += 4;
        if map_cells as usize > MAX_MAP_CELLS {
            return Err(DecodeError::Field("map cells"));
        }
        if record_len_field as usize != record_len(map_cells as usize) {
            return Err(DecodeError::Field("record length"));
        }
        let [kernels, config_toml] = strings;
        Ok((
            Self {
                map_cells,
                record_len: record_len_field,
                weights_crc32,
                kernels,
                config_toml,
            },
            at,
        ))
    }
}

/// The last record of a log that was closed properly.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EndRecord {
    /// Records written.
    pub records: u64,
    /// Tick of the last record (`u64::MAX` when none).
    pub last_tick: u64,
    /// Records the ring dropped (overruns) during the run.
    pub dropped: u64,
    /// CRC-32 of every byte of the file before the end record.
    pub digest: u32,
}

impl EndRecord {
    /// Serializes it ([`END_LEN`] bytes, its own CRC-32 last).
    pub fn to_bytes(&self) -> [u8; END_LEN] {
        let mut b = [0u8; END_LEN];
        b[..8].copy_from_slice(&END_MAGIC);
        b[8..16].copy_from_slice(&self.records.to_le_bytes());
        b[16..24].copy_from_slice(&self.last_tick.to_le_bytes());
        b[24..32].copy_from_slice(&self.dropped.to_le_bytes());
        b[32..36].copy_from_slice(&self.digest.to_le_bytes());
        let crc = crc32(&b[..36]);
        b[36..].copy_from_slice(&crc.to_le_bytes());
        b
    }

    /// True when `b` starts like an end record (its magic).
    pub fn looks_like(b: &[u8]) -> bool {
        b.len() >= 8 && b[..8] == END_MAGIC
    }

    /// Parses exactly [`END_LEN`] bytes.
    pub fn parse(b: &[u8]) -> Result<Self, DecodeError> {
        if b.len() < END_LEN {
            return Err(DecodeError::Truncated);
        }
        if b.len() > END_LEN {
            return Err(DecodeError::Field("bytes after the end record"));
        }
        if !Self::looks_like(b) {
            return Err(DecodeError::Field("end record magic"));
        }
        let u64_at = |at: usize| {
            let mut a = [0u8; 8];
            a.copy_from_slice(&b[at..at + 8]);
            u64::from_le_bytes(a)
        };
        let stored = u32::from_le_bytes([b[36], b[37], b[38], b[39]]);
        if crc32(&b[..36]) != stored {
            return Err(DecodeError::Checksum);
        }
        Ok(Self {
            records: u64_at(8),
            last_tick: u64_at(16),
            dropped: u64_at(24),
            digest: u32::from_le_bytes([b[32], b[33], b[34], b[35]]),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> LogHeader {
        LogHeader {
            map_cells: 24,
            record_len: record_len(24) as u32,
            weights_crc32: 7,
            kernels: "portable".into(),
            config_toml: "[rates]\nloop_hz = 50.0\n".into(),
        }
    }

    #[test]
    fn header_round_trips_and_every_damage_is_refused() {
        let h = header();
        let b = h.to_bytes();
        assert_eq!(LogHeader::parse(&b).unwrap(), (h.clone(), b.len()));
        for i in 0..b.len() {
            let mut d = b.clone();
            d[i] ^= 0x01;
            assert!(LogHeader::parse(&d).is_err(), "byte {i} flipped");
        }
        for n in 0..b.len() {
            assert!(LogHeader::parse(&b[..n]).is_err(), "cut at {n}");
        }
        let mut bad = h.clone();
        bad.record_len += 1;
        assert_eq!(
            LogHeader::parse(&bad.to_bytes()),
            Err(DecodeError::Field("record length"))
        );
    }

    #[test]
    fn end_record_round_trips() {
        let e = EndRecord {
            records: 3,
            last_tick: 2,
            dropped: 0,
            digest: 0xdead_beef,
        };
        let b = e.to_bytes();
        assert_eq!(EndRecord::parse(&b), Ok(e));
        let mut d = b;
        d[10] ^= 1;
        assert_eq!(EndRecord::parse(&d), Err(DecodeError::Checksum));
        assert_eq!(EndRecord::parse(&b[..20]), Err(DecodeError::Truncated));
    }
}
