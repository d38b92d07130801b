//! Weights repacked at load for batch-1 GEMV: rows across SIMD lanes, the
//! input broadcast, no horizontal sums and no column tails.
//!
//! The weight file keeps its row-major bytes; [`Packed::pack`] copies a
//! layer into caller-provided memory (an [`Arena`]: a `&mut [u8]` the std
//! side allocates once at load, sized by the core) in the layout of one
//! kernel path:
//!
//! - **f32 / f16** (`lanes` = 16 on AVX-512, 8 on AVX2; on NEON 4 for f32
//!   and 8 for f16, so one 16-byte load of f16 widens to two f32 vectors
//!   with `fcvtl`/`fcvtl2`): rows in blocks of
//!   `lanes`; block `b` holds, column after column, the `lanes` weights of
//!   rows `b * lanes ..`: element `(j, i)` is at `b * cols * lanes + i *
//!   lanes + (j % lanes)`, `b = j / lanes`. A kernel multiplies one vector
//!   load by the broadcast `x[i]`; every column is a full vector, so odd
//!   column counts (600, 161, 140) need no tail. Rows past the last are
//!   zero (their results are never stored).
//! - **f16 on x86, partly widened** (`F16Mixed`): the first
//!   [`f16_wide_blocks`] row blocks widened to f32 at load (exact; half of
//!   them on AVX-512, a quarter on AVX-512 on AMD
//!   ([`F16Blocks::MixedHalves`]), three quarters on AVX2), the rest kept
//!   f16, both in the block layout above. The kernel runs wide and f16
//!   blocks together in each pass over the columns ([`f16_mix`]: two and
//!   two on AVX-512, one and three on AMD, three and one on AVX2): the
//!   f16 blocks are bound by the conversion (`vcvtph2ps`), the f32 blocks
//!   by the cache's bandwidth, and interleaved the two limits overlap.
//!   Every row's sum is the same sequence of FMAs on the same values as
//!   the f16 layout, so results are bit-identical to it (tested); the
//!   layer takes 1.5 (AVX-512), 1.25 (AVX-512 on AMD) or 1.75 (AVX2)
//!   times its f16 bytes.
//! - **f16 on AVX2, wholly widened** (`F16Blocks::Wide`, stored as
//!   `PackedData::F32`): on a CPU whose conversion is slow next to its FMAs
//!   (AMD Zen and Zen+: `x86::Features::slow_f16c`) every block is widened
//!   at load and the f32 kernel runs the layer; its FMAs are those of the
//!   f16 kernel, so results are bit-identical again (tested), and the layer
//!   takes twice its f16 bytes. [`F16Blocks::of`] picks the f16 blocks of
//!   a path on the CPU at hand; every choice is built and tested on every
//!   CPU ([`Packed::pack_with`]).
//! - **int8 for `vpdpbusd`** (AVX-512 VNNI, `lanes` = 16; the same layout
//!   on NEON for `sdot`, where the CPU has it): columns in
//!   groups of 4 (the last zero-padded); block `b`, group `g` is 64 bytes,
//!   lane `r` holding `W[b*16 + r][4g .. 4g + 4]`. Each row's weight sum is
//!   stored beside it for the offset trick of [`split_codes`].
//! - **int8 for AMX tiles** (`KernelPath::AmxInt8`): the same groups, their
//!   count per block padded to a multiple of 16 (64 columns, zero
//!   weights), so that 16 groups of a block are one 1 KiB tile
//!   (`kernels::amx`).
//! - **int8 pairs for `vpmaddwd`** (AVX2, and plain AVX-512, which runs the
//!   AVX2 kernel; `lanes` = 8; `I8Pairs`): columns in pairs (the last
//!   zero-padded), the weights widened to i16 at load (exact); block `b`,
//!   pair `g` is 32 bytes, lane `r` holding `W[b*8 + r][2g .. 2g + 2]`.
//!   The kernel multiplies them by the two 15-bit codes of the pair
//!   broadcast as one word: exact i32 sums, no offset, no horizontal sums.
//!   On CPUs whose only int8 multiplies are `vpmaddwd` and `vpmaddubsw`
//!   this is the exact choice: `vpmaddubsw` saturates its i16 pair sums
//!   for 15-bit codes; and widening at load rather than in the kernel
//!   (`vpmovsxbw`) was measured faster (see `docs/inference-core.md`), for
//!   twice the bytes.
//!
//! The plain twins of the packed kernels are the reference kernels on the
//! unpacked view (the property suite compares them); the safe loops here
//! ([`dense_float_packed`], [`dense_i8_packed`]) run any packed layout on
//! any path, so a packed layer never needs the path it was packed for.

use super::matrix::MatRef;
use super::numeric::{requantize, widen_f16};
use super::{KernelPath, Weights};
use half::f16;

/// Alignment of every arena chunk (a cache line, one AVX-512 vector).
pub const ALIGN: usize = 64;
/// Columns per `vpdpbusd` / `sdot` / AMX group.
pub const I8_GROUP: usize = 4;
/// Columns per group of the `vpmaddwd` pair layout (8 lanes).
pub const I8_PAIR: usize = 2;
/// Offset that makes the 15-bit activation codes non-negative:
/// `u = xq + 16384` lies in `1..=32767`.
pub const CODE_OFFSET: i32 = 16384;

/// Bytes one arena chunk of `n` values of `T` takes (rounded up to
/// [`ALIGN`], so chunks after the first stay aligned).
pub const fn chunk_bytes<T>(n: usize) -> usize {
    (n * core::mem::size_of::<T>()).div_ceil(ALIGN) * ALIGN
}

/// Bump allocator over caller-provided bytes: hands out disjoint, 64-byte
/// aligned, zeroed slices that live as long as the buffer. Never grows; a
/// request that does not fit returns `None`.
pub struct Arena<'a> {
    rest: &'a mut [u8],
}

impl<'a> Arena<'a> {
    /// An arena over `buf` (any alignment; the first chunk skips to a
    /// 64-byte boundary, which [`Arena::SLACK`] bytes cover).
    pub fn new(buf: &'a mut [u8]) -> Self {
        Self { rest: buf }
    }

    /// Extra bytes a buffer needs beyond the sum of [`chunk_bytes`]: the
    /// skip to the first aligned address.
    pub const SLACK: usize = ALIGN;

    /// Bytes still available.
    pub fn remaining(&self) -> usize {
        self.rest.len()
    }

    /// `n` zeroed values of `T`, 64-byte aligned.
    pub fn take<T: bytemuck::Pod>(&mut self, n: usize) -> Option<&'a mut [T]> {
        let buf = core::mem::take(&mut self.rest);
        let off = buf.as_ptr().align_offset(ALIGN);
        let bytes = chunk_bytes::<T>(n);
        if off.checked_add(bytes).is_none_or(|end| end > buf.len()) {
            self.rest = buf;
            return None;
        }
        let (chunk, rest) = buf[off..].split_at_mut(bytes);
        self.rest = rest;
        let chunk = &mut chunk[..n * core::mem::size_of::<T>()];
        chunk.fill(0);
        bytemuck::try_cast_slice_mut(chunk).ok()
    }
}

/// Register lanes of the packed layout of `w` on `path`, or `None` when
/// that path runs `w` from the file's row-major layout. On aarch64, int8
/// layers are packed for NEON only where `sdot` runs (detected once, here,
/// at load: `kernels::neon::dotprod`); other CPUs always build that layout.
pub fn lanes_for(path: KernelPath, w: &Weights<'_>) -> Option<usize> {
    match (path, w) {
        (p, Weights::F32(_) | Weights::F16(_)) if p.has_avx512() => Some(16),
        (KernelPath::Avx2, Weights::F32(_) | Weights::F16(_)) => Some(8),
        (p, Weights::I8 { .. }) if p.has_vnni() => Some(16),
        (KernelPath::Avx2 | KernelPath::Avx512, Weights::I8 { .. }) => Some(8),
        (KernelPath::Neon, Weights::F32(_)) => Some(4),
        (KernelPath::Neon, Weights::F16(_)) => Some(8),
        (KernelPath::Neon, Weights::I8 { .. }) if neon_sdot() => Some(16),
        _ => None,
    }
}

/// Whether int8 layers get the `sdot` layout on NEON (see [`lanes_for`]).
fn neon_sdot() -> bool {
    #[cfg(target_arch = "aarch64")]
    return super::neon::dotprod();
    #[cfg(not(target_arch = "aarch64"))]
    true
}

/// How a packed layout holds f16 layers (module doc).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum F16Blocks {
    /// f16 blocks, widened in the kernel ([`PackedData::F16`]): NEON.
    Narrow,
    /// Partly widened at load ([`PackedData::F16Mixed`]): the x86 SIMD
    /// paths (AVX2 and the AVX-512 ones), whose kernels interleave the
    /// widened and the f16 blocks.
    Mixed,
    /// Partly widened at load like [`Self::Mixed`], a quarter of the
    /// blocks instead of half in 16 lanes, the f16 blocks converted in
    /// 8-lane halves: the AVX-512 paths on an AMD CPU
    /// (`x86::Features::f16_halves`, detected here, at load). In 8 lanes
    /// it is [`Self::Mixed`].
    MixedHalves,
    /// Widened to f32 at load ([`PackedData::F32`], run by the f32
    /// kernel): AVX2 on a CPU whose F16C conversion is slow
    /// (`x86::Features::slow_f16c`, detected here, at load).
    Wide,
}

impl F16Blocks {
    /// The f16 blocks of `path`'s layout on this CPU.
    pub fn of(path: KernelPath) -> Self {
        match path {
            KernelPath::Avx2 if slow_f16c() => Self::Wide,
            p if p.has_avx512() && f16_halves() => Self::MixedHalves,
            p if p == KernelPath::Avx2 || p.has_avx512() => Self::Mixed,
            _ => Self::Narrow,
        }
    }

    /// Whether f16 layers are partly widened ([`PackedData::F16Mixed`]).
    pub const fn is_mixed(self) -> bool {
        matches!(self, Self::Mixed | Self::MixedHalves)
    }
}

/// Whether this CPU converts f16 faster in 8-lane halves (see
/// [`F16Blocks::MixedHalves`]).
fn f16_halves() -> bool {
    #[cfg(target_arch = "x86_64")]
    return super::x86::detect().f16_halves;
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Whether this CPU's F16C conversion is slow (see [`F16Blocks::Wide`]).
fn slow_f16c() -> bool {
    #[cfg(target_arch = "x86_64")]
    return super::x86::detect().slow_f16c;
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Wide (f32) and f16 blocks per pass of the partly widened f16 kernel in
/// `lanes` lanes: on AVX-512 (16 lanes) [`F16_MIXED_AVX512`], or
/// [`F16_HALVES_AVX512`] for [`F16Blocks::MixedHalves`]; on AVX2 (8 lanes)
/// [`F16_MIXED_AVX2`].
pub fn f16_mix(lanes: usize, f16: F16Blocks) -> (usize, usize) {
    match (lanes, f16) {
        (8, _) => F16_MIXED_AVX2,
        (_, F16Blocks::MixedHalves) => F16_HALVES_AVX512,
        _ => F16_MIXED_AVX512,
    }
}

/// Wide and f16 blocks per pass of the 16-lane partly widened f16 kernel,
/// the f16 blocks converted 16 lanes at a time (chosen on the Intel Xeon
/// of the earlier benchmarks).
pub const F16_MIXED_AVX512: (usize, usize) = (2, 2);

/// Wide and f16 blocks per pass of the 16-lane kernel whose f16 blocks are
/// converted in 8-lane halves ([`F16Blocks::MixedHalves`];
/// `docs/inference-core.md` says how it was chosen).
pub const F16_HALVES_AVX512: (usize, usize) = (1, 3);

/// Wide and f16 blocks per pass of the 8-lane (AVX2) partly widened f16
/// kernel (`docs/inference-core.md` says how it was chosen).
pub const F16_MIXED_AVX2: (usize, usize) = (3, 1);

/// How many of the `blocks` row blocks of an f16 layer in `lanes` lanes
/// are widened at load: the share [`f16_mix`] gives, rounded down.
pub fn f16_wide_blocks(lanes: usize, f16: F16Blocks, blocks: usize) -> usize {
    let (w, n) = f16_mix(lanes, f16);
    blocks * w / (w + n)
}

/// Columns per group of an int8 layer packed in `lanes` lanes: pairs in
/// the 8-lane `vpmaddwd` layout, else [`I8_GROUP`].
pub fn i8_group(lanes: usize) -> usize {
    if lanes == 8 {
        I8_PAIR
    } else {
        I8_GROUP
    }
}

/// Column groups an int8 layer of `cols` columns stores per block on
/// `path` in `lanes` lanes: `cols / i8_group(lanes)` rounded up, and on
/// AMX up to a multiple of 16.
pub fn i8_groups(path: KernelPath, lanes: usize, cols: usize) -> usize {
    let groups = cols.div_ceil(i8_group(lanes));
    match path {
        KernelPath::AmxInt8 => groups.div_ceil(16) * 16,
        _ => groups,
    }
}

/// Packed storage of one layer (see the module doc). Built only by
/// [`Packed::pack`] and [`Packed::pack_with`], so the lengths the SIMD
/// kernels rely on hold.
#[derive(Clone, Copy, Debug)]
pub struct Packed<'a> {
    rows: usize,
    cols: usize,
    lanes: usize,
    /// int8: column groups stored per block ([`i8_groups`]); floats: 0.
    groups: usize,
    data: PackedData<'a>,
}

/// The packed values, by weight type.
#[derive(Clone, Copy, Debug)]
pub enum PackedData<'a> {
    /// f32 blocks.
    F32(&'a [f32]),
    /// f16 blocks (widened in the kernel).
    F16(&'a [f16]),
    /// f16 weights, the first `wide_blocks` row blocks widened to f32 at
    /// load, the others f16 (module doc).
    F16Mixed {
        /// Blocks `0..wide_blocks`, as f32.
        wide: &'a [f32],
        /// Blocks `wide_blocks..`, as f16.
        narrow: &'a [f16],
        /// Number of widened blocks.
        wide_blocks: usize,
        /// Whether the 16-lane kernel converts the f16 blocks in 8-lane
        /// halves ([`F16Blocks::MixedHalves`]).
        halves: bool,
    },
    /// int8 weights widened to i16 in column pairs (the 8-lane `vpmaddwd`
    /// layout), per-row scales.
    I8Pairs {
        /// Packed weights, as i16.
        q: &'a [i16],
        /// Per-row scales (`rows` values, from the file).
        scales: &'a [f32],
    },
    /// int8 blocks in groups of 4 columns, per-row scales and weight sums
    /// (`blocks * lanes` sums, zero for padding rows).
    I8 {
        /// Packed weights.
        q: &'a [i8],
        /// Per-row scales (`rows` values, from the file).
        scales: &'a [f32],
        /// Per-row weight sums (`blocks * lanes` values).
        row_sums: &'a [i32],
    },
}

impl<'a> Packed<'a> {
    /// Arena bytes [`Self::pack`] takes for `w` on `path` (0 when the path
    /// does not pack it).
    pub fn bytes(path: KernelPath, w: &Weights<'_>) -> usize {
        Self::bytes_with(path, F16Blocks::of(path), w)
    }

    /// [`Self::bytes`] with f16 layers held as `f16` says, whatever the
    /// CPU (tests build every layout on any machine).
    pub fn bytes_with(path: KernelPath, f16: F16Blocks, w: &Weights<'_>) -> usize {
        let Some(lanes) = lanes_for(path, w) else {
            return 0;
        };
        let (rows, cols) = w.shape();
        let blocks = rows.div_ceil(lanes);
        let padded = blocks * lanes;
        match w {
            Weights::F32(_) => chunk_bytes::<f32>(padded * cols),
            Weights::F16(_) => match f16 {
                F16Blocks::Mixed | F16Blocks::MixedHalves => {
                    let wide = f16_wide_blocks(lanes, f16, blocks);
                    chunk_bytes::<f32>(wide * lanes * cols)
                        + chunk_bytes::<f16>((blocks - wide) * lanes * cols)
                }
                F16Blocks::Wide => chunk_bytes::<f32>(padded * cols),
                F16Blocks::Narrow => chunk_bytes::<f16>(padded * cols),
            },
            Weights::I8 { .. } if lanes == 8 => {
                chunk_bytes::<i16>(padded * i8_groups(path, lanes, cols) * I8_PAIR)
            }
            Weights::I8 { .. } => {
                chunk_bytes::<i8>(padded * i8_groups(path, lanes, cols) * I8_GROUP)
                    + chunk_bytes::<i32>(padded)
            }
        }
    }

    /// Packs `w` in the layout of `path` on this CPU ([`F16Blocks::of`]
    /// picks the f16 blocks) into `arena` (packing is plain copying; any
    /// path's layout can be built on any CPU with [`Self::pack_with`], and
    /// [`super::dense_packed`] runs it on any kernels). `Ok(None)`: the
    /// path runs `w` unpacked. `Err(needed)`: the arena is too small
    /// (`needed` bytes).
    pub fn pack(
        path: KernelPath,
        w: &Weights<'a>,
        arena: &mut Arena<'a>,
    ) -> Result<Option<Self>, usize> {
        Self::pack_with(path, F16Blocks::of(path), w, arena)
    }

    /// [`Self::pack`] with f16 layers held as `f16` says, whatever the CPU
    /// (any [`F16Blocks`] runs on any path: the SIMD kernels take the
    /// blocks of their lanes, the safe loop any).
    pub fn pack_with(
        path: KernelPath,
        f16: F16Blocks,
        w: &Weights<'a>,
        arena: &mut Arena<'a>,
    ) -> Result<Option<Self>, usize> {
        let Some(lanes) = lanes_for(path, w) else {
            return Ok(None);
        };
        let needed = Self::bytes_with(path, f16, w);
        let (rows, cols) = w.shape();
        let blocks = rows.div_ceil(lanes);
        let mut groups = 0;
        let data = match *w {
            Weights::F32(m) => PackedData::F32(pack_float(m, lanes, blocks, arena).ok_or(needed)?),
            Weights::F16(m) if f16 == F16Blocks::Wide => {
                PackedData::F32(pack_float_as(m, lanes, blocks, arena, widen_f16).ok_or(needed)?)
            }
            Weights::F16(m) if f16.is_mixed() => {
                let wide_blocks = f16_wide_blocks(lanes, f16, blocks);
                let split = (wide_blocks * lanes).min(rows);
                let wide = arena
                    .take::<f32>(wide_blocks * lanes * cols)
                    .ok_or(needed)?;
                for j in 0..split {
                    let (b, r) = (j / lanes, j % lanes);
                    for (i, &v) in m.row(j).iter().enumerate() {
                        wide[(b * cols + i) * lanes + r] = widen_f16(v);
                    }
                }
                let rest = m.rows_from(split).ok_or(needed)?;
                let narrow = pack_float(rest, lanes, blocks - wide_blocks, arena).ok_or(needed)?;
                PackedData::F16Mixed {
                    wide,
                    narrow,
                    wide_blocks,
                    halves: lanes == 16 && f16 == F16Blocks::MixedHalves,
                }
            }
            Weights::F16(m) => PackedData::F16(pack_float(m, lanes, blocks, arena).ok_or(needed)?),
            Weights::I8 { q, scales } if lanes == 8 => {
                groups = i8_groups(path, lanes, cols);
                let out = arena
                    .take::<i16>(blocks * lanes * groups * I8_PAIR)
                    .ok_or(needed)?;
                for j in 0..rows {
                    let (b, r) = (j / lanes, j % lanes);
                    for (i, &v) in q.row(j).iter().enumerate() {
                        let (g, t) = (i / I8_PAIR, i % I8_PAIR);
                        out[((b * groups + g) * lanes + r) * I8_PAIR + t] = v as i16;
                    }
                }
                PackedData::I8Pairs { q: out, scales }
            }
            Weights::I8 { q, scales } => {
                groups = i8_groups(path, lanes, cols);
                let out = arena
                    .take::<i8>(blocks * lanes * groups * I8_GROUP)
                    .ok_or(needed)?;
                let sums = arena.take::<i32>(blocks * lanes).ok_or(needed)?;
                for (j, sum) in sums.iter_mut().enumerate().take(rows) {
                    let (b, r) = (j / lanes, j % lanes);
                    let row = q.row(j);
                    for (i, &v) in row.iter().enumerate() {
                        let (g, t) = (i / I8_GROUP, i % I8_GROUP);
                        out[((b * groups + g) * lanes + r) * I8_GROUP + t] = v;
                    }
                    *sum = row.iter().map(|&v| v as i32).sum();
                }
                PackedData::I8 {
                    q: out,
                    scales,
                    row_sums: sums,
                }
            }
        };
        Ok(Some(Self {
            rows,
            cols,
            lanes,
            groups,
            data,
        }))
    }

    /// `(rows, cols)` of the layer.
    pub fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }

    /// Rows per block (SIMD lanes).
    pub fn lanes(&self) -> usize {
        self.lanes
    }

    /// int8: column groups stored per block (of [`Self::group_cols`]
    /// columns; [`Self::code_words`] says how many code words the kernel
    /// reads). Floats: 0.
    pub fn groups(&self) -> usize {
        self.groups
    }

    /// int8: columns per group ([`I8_PAIR`] in the 8-lane `vpmaddwd`
    /// layout, else [`I8_GROUP`]).
    pub fn group_cols(&self) -> usize {
        i8_group(self.lanes)
    }

    /// Length of the code-word scratch an int8 layer needs: in groups of 4,
    /// high then low words (`2 * groups`); in pairs, one word of two codes
    /// per pair (`groups`). 0 for floats.
    pub fn code_words(&self) -> usize {
        if self.group_cols() == I8_PAIR {
            self.groups
        } else {
            2 * self.groups
        }
    }

    /// Number of row blocks.
    pub fn blocks(&self) -> usize {
        self.rows.div_ceil(self.lanes)
    }

    /// The packed values.
    pub fn data(&self) -> PackedData<'a> {
        self.data
    }
}

fn pack_float<'a, T: bytemuck::Pod>(
    m: MatRef<'_, T>,
    lanes: usize,
    blocks: usize,
    arena: &mut Arena<'a>,
) -> Option<&'a [T]> {
    pack_float_as(m, lanes, blocks, arena, |v| v)
}

/// The block layout of `m` with every value converted by `conv` (exact
/// conversions only: the packed layer must compute the file's layer).
fn pack_float_as<'a, T: Copy, U: bytemuck::Pod>(
    m: MatRef<'_, T>,
    lanes: usize,
    blocks: usize,
    arena: &mut Arena<'a>,
    conv: impl Fn(T) -> U,
) -> Option<&'a [U]> {
    let out = arena.take::<U>(blocks * lanes * m.cols)?;
    for j in 0..m.rows {
        let (b, r) = (j / lanes, j % lanes);
        for (i, &v) in m.row(j).iter().enumerate() {
            out[(b * m.cols + i) * lanes + r] = conv(v);
        }
    }
    Some(out)
}

/// Splits 15-bit activation codes for `vpdpbusd`: with `u = xq + 16384`
/// (in `1..=32767`), `hi = u >> 8` (0..127) and `lo = u & 255`, four
/// columns to a word (little-endian, column `4g + t` in byte `t`; columns
/// past `xq.len()` are 0). Then `sum_i w_i xq_i = 256 * sum_i w_i hi_i +
/// sum_i w_i lo_i - 16384 * sum_i w_i`, exactly in wrapping i32 arithmetic
/// (the true sum fits in i32, see `kernels::quantize`), so the packed kernel
/// is bit-identical to the reference. Writes `hi` words into `hi` and `lo`
/// words into `lo` (`xq.len().div_ceil(4)` each).
#[inline(always)]
pub fn split_codes(xq: &[i16], hi: &mut [u32], lo: &mut [u32]) {
    let groups = xq.len().div_ceil(I8_GROUP);
    for g in 0..groups {
        let (mut h, mut l) = (0u32, 0u32);
        for t in 0..I8_GROUP {
            let i = g * I8_GROUP + t;
            let u = match xq.get(i) {
                Some(&c) => (c as i32 + CODE_OFFSET) as u32,
                None => 0,
            };
            h |= (u >> 8) << (8 * t);
            l |= (u & 0xFF) << (8 * t);
        }
        hi[g] = h;
        lo[g] = l;
    }
}

/// Safe loop over a packed float layout (any lanes): `y = W x + b`. The
/// fallback when the path has no kernel for the layout, and the readable
/// statement of the layout.
pub fn dense_float_packed(p: &Packed<'_>, x: &[f32], bias: &[f32], y: &mut [f32]) {
    let (lanes, cols) = (p.lanes, p.cols);
    for j in 0..p.rows {
        let (b, r) = (j / lanes, j % lanes);
        let base = b * cols * lanes + r;
        let mut acc = 0f32;
        for (i, &xi) in x[..cols].iter().enumerate() {
            let w = match p.data {
                PackedData::F32(d) => d[base + i * lanes],
                PackedData::F16(d) => widen_f16(d[base + i * lanes]),
                PackedData::F16Mixed {
                    wide,
                    narrow,
                    wide_blocks,
                    ..
                } => match b.checked_sub(wide_blocks) {
                    None => wide[base + i * lanes],
                    Some(nb) => widen_f16(narrow[nb * cols * lanes + r + i * lanes]),
                },
                PackedData::I8 { .. } | PackedData::I8Pairs { .. } => 0.0,
            };
            acc += w * xi;
        }
        y[j] = acc + bias[j];
    }
}

/// Safe loop over a packed int8 layout on the 15-bit codes `xq` (the exact
/// i32 sum of the reference, then [`requantize`]).
pub fn dense_i8_packed(p: &Packed<'_>, xq: &[i16], x_scale: f32, bias: &[f32], y: &mut [f32]) {
    match p.data {
        PackedData::I8 { q, scales, .. } => i8_rows(p, q, scales, xq, x_scale, bias, y),
        PackedData::I8Pairs { q, scales } => i8_rows(p, q, scales, xq, x_scale, bias, y),
        _ => {}
    }
}

/// The loop of [`dense_i8_packed`] over packed weights of either storage
/// type (int8, or int8 widened to i16).
fn i8_rows<T: Copy + Into<i32>>(
    p: &Packed<'_>,
    q: &[T],
    scales: &[f32],
    xq: &[i16],
    x_scale: f32,
    bias: &[f32],
    y: &mut [f32],
) {
    let (lanes, groups, group) = (p.lanes, p.groups, p.group_cols());
    for j in 0..p.rows {
        let (b, r) = (j / lanes, j % lanes);
        let mut acc = 0i32;
        for (i, &c) in xq[..p.cols].iter().enumerate() {
            let (g, t) = (i / group, i % group);
            acc += q[((b * groups + g) * lanes + r) * group + t].into() * c as i32;
        }
        y[j] = requantize(acc, scales[j], x_scale, bias[j]);
    }
}
