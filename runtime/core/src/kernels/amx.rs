//! The int8 layers on AMX tiles (x86-64 AMX-TILE + AMX-INT8, Sapphire
//! Rapids and later): `tdpbusd` computes the same exact integer sums as
//! the `vpdpbusd` kernel, 1,024 weights (16 rows x 64 columns) to an
//! instruction, at the rate the weights arrive from L2.
//!
//! - **Layout:** the `vpdpbusd` groups of [`super::packed`] with the column
//!   groups padded to a multiple of 16 (64 columns, zero weights), so block
//!   `b`, chunk `t` is one 1 KiB `B` tile (16 rows of 64 bytes: group
//!   `16 t + k` in row `k`, lane `r` holding `W[16 b + r][4 g .. 4 g + 4]`).
//! - **Activations:** the offset 15-bit codes split into high and low
//!   bytes ([`super::packed::split_codes`]) are a 2 x 64-byte `A` tile per
//!   chunk (row 0 the high bytes, row 1 the low bytes), so one `tdpbusd`
//!   gives both sums of the exact `256 hi + lo - 16384 sum(w)` trick. The
//!   accumulation wraps like `vpdpbusd` (no saturation): bit-identical to
//!   the reference (tested per layer and per tick).
//! - **Tiles:** palette 1, two pairs of 2 x 16 i32 accumulators
//!   (`tmm0`/`tmm3`, `tmm5`/`tmm6`) for two row blocks each, alternating so
//!   that the next pair's tile work runs while the current pair's epilogue
//!   does; `tmm1` the `A` tile, `tmm2`/`tmm4` the `B` tiles. A kernel call
//!   loads the configuration (`ldtilecfg`) only when the thread's current
//!   one (`sttilecfg`) differs, so a tick loads it once, and
//!   [`TileScope`] releases the tiles at the end of a tick or stage.
//! - **Permission:** Linux hands out tile state per process on request
//!   (`arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`, kernel 5.16 or
//!   later). [`permitted`] asks once, at detection (model load), never on
//!   the tick. The first tile instruction of each thread then takes one
//!   fault in which the kernel enlarges that thread's register save area
//!   (about 8 KiB): `Policy::pack` touches the tiles ([`touch_tiles`]) so
//!   the loading thread takes it at load; a tick on another thread takes
//!   it on its first tick. Elsewhere than Linux the path is not offered.
//!
//! Stable Rust has no AMX intrinsics; the tile instructions are inline
//! assembly on the named tile registers, which the compiler never uses.

#![allow(unsafe_op_in_unsafe_fn)]

use super::x86::finish_block_i8_512;
use crate::weight_file::layout::Activation;
use core::arch::asm;
use core::arch::x86_64::*;
use core::sync::atomic::{AtomicU8, Ordering};

/// Rows of one `B` tile's worth of groups: column groups per chunk.
pub const GROUPS_PER_CHUNK: usize = 16;

/// A 64-byte tile configuration (the `ldtilecfg` memory operand).
#[repr(C, align(64))]
struct TileConfig([u8; 64]);

/// Palette 1; `colsb` (u16 at 16 + 2 i) and `rows` (u8 at 48 + i) of
/// `tmm0..tmm6`: accumulators (`tmm0`, `tmm3`, `tmm5`, `tmm6`) 2 x 64 B,
/// `A` (`tmm1`) 2 x 64 B, `B` (`tmm2`, `tmm4`) 16 x 64 B.
const CONFIG: TileConfig = {
    let mut c = [0u8; 64];
    c[0] = 1;
    let rows = [2u8, 2, 16, 2, 16, 2, 2];
    let mut i = 0;
    while i < rows.len() {
        c[16 + 2 * i] = 64;
        c[48 + i] = rows[i];
        i += 1;
    }
    TileConfig(c)
};

/// 0: not asked yet, 1: granted, 2: refused or unavailable.
static PERMISSION: AtomicU8 = AtomicU8::new(0);

/// Whether this process may use AMX tiles: on Linux asks the kernel once
/// (`arch_prctl`, at model load) and remembers the answer. Call only when
/// CPUID and XCR0 report AMX-TILE and AMX-INT8.
pub fn permitted() -> bool {
    match PERMISSION.load(Ordering::Acquire) {
        1 => true,
        2 => false,
        _ => {
            let ok = request_permission();
            PERMISSION.store(if ok { 1 } else { 2 }, Ordering::Release);
            ok
        }
    }
}

#[cfg(target_os = "linux")]
fn request_permission() -> bool {
    const SYS_ARCH_PRCTL: isize = 158;
    const ARCH_REQ_XCOMP_PERM: isize = 0x1023;
    const XFEATURE_XTILEDATA: isize = 18;
    let ret: isize;
    // SAFETY: `arch_prctl(ARCH_REQ_XCOMP_PERM, 18)` only changes which
    // register state the process may use; it reads and writes no memory of
    // ours. `syscall` clobbers rcx and r11.
    unsafe {
        asm!(
            "syscall",
            inlateout("rax") SYS_ARCH_PRCTL => ret,
            in("rdi") ARCH_REQ_XCOMP_PERM,
            in("rsi") XFEATURE_XTILEDATA,
            lateout("rcx") _,
            lateout("r11") _,
            options(nostack)
        );
    }
    ret == 0
}

#[cfg(not(target_os = "linux"))]
fn request_permission() -> bool {
    false
}

/// The thread's current tile configuration (all zero when none is loaded).
///
/// # Safety
/// AMX is [`permitted`].
#[inline]
unsafe fn current_config() -> TileConfig {
    let mut cur = TileConfig([0; 64]);
    asm!("sttilecfg [{}]", in(reg) cur.0.as_mut_ptr(), options(nostack));
    cur
}

/// Loads [`CONFIG`] unless it is the thread's current configuration.
///
/// # Safety
/// AMX is [`permitted`].
#[inline]
unsafe fn ensure_config() {
    if current_config().0 != CONFIG.0 {
        asm!("ldtilecfg [{}]", in(reg) CONFIG.0.as_ptr(), options(nostack, readonly));
    }
}

/// Releases the tiles at the end of a tick or stage when the scope found
/// none configured (the outermost scope releases; nested stages do not).
/// Released tiles cost nothing on a context switch.
pub struct TileScope {
    release: bool,
}

impl TileScope {
    /// Enters a scope; `amx` says whether the kernel path uses tiles (and
    /// therefore that AMX is [`permitted`]).
    #[inline]
    pub fn enter(amx: bool) -> Self {
        // SAFETY: `amx` is true only on the AMX path, which `Kernels`
        // proved supported (permission granted).
        let release = amx && unsafe { current_config().0[0] == 0 };
        Self { release }
    }
}

/// Configures and releases the tiles once on the calling thread, so that
/// thread takes the first-use fault (the kernel enlarging its register save
/// area) here, at load, and not in its first tick.
///
/// # Safety
/// AMX is [`permitted`].
pub unsafe fn touch_tiles() {
    ensure_config();
    asm!("tilerelease", options(nostack, nomem));
}

impl Drop for TileScope {
    #[inline]
    fn drop(&mut self) {
        if self.release {
            // SAFETY: set only on the AMX path; `tilerelease` resets the
            // tile state and touches no memory.
            unsafe { asm!("tilerelease", options(nostack, nomem)) };
        }
    }
}

/// Issues the tile work of the row blocks `b` and (when `pair`) `b + 1`
/// into the accumulators `$c0`, `$c1`: per chunk one `A` load shared by
/// two `tdpbusd`.
macro_rules! issue_pair {
    ($c0:literal, $c1:literal, $w0:expr, $bs:expr, $ap:expr, $stride:expr, $chunks:expr, $pair:expr) => {{
        asm!(
            concat!("tilezero ", $c0),
            concat!("tilezero ", $c1),
            options(nostack, nomem)
        );
        for t in 0..$chunks {
            asm!(
                "tileloadd tmm1, [{a} + {s}*1]",
                "tileloadd tmm2, [{w} + {l}*1]",
                concat!("tdpbusd ", $c0, ", tmm1, tmm2"),
                a = in(reg) $ap.add(t * 64),
                s = in(reg) $stride,
                w = in(reg) $w0.add(t * 1024),
                l = in(reg) 64usize,
                options(nostack, readonly)
            );
            if $pair {
                asm!(
                    "tileloadd tmm4, [{w} + {l}*1]",
                    concat!("tdpbusd ", $c1, ", tmm1, tmm4"),
                    w = in(reg) $w0.add($bs + t * 1024),
                    l = in(reg) 64usize,
                    options(nostack, readonly)
                );
            }
        }
    }};
}

/// Stores the accumulators `$c0`, `$c1` (2 x 16 i32 each) at `$out`.
macro_rules! store_pair {
    ($c0:literal, $c1:literal, $out:expr) => {
        asm!(
            concat!("tilestored [{o} + {l}*1], ", $c0),
            concat!("tilestored [{p} + {l}*1], ", $c1),
            o = in(reg) $out,
            p = in(reg) $out.add(32),
            l = in(reg) 64usize,
            options(nostack)
        )
    };
}

/// int8 dense layer on the AMX layout (module doc), software-pipelined:
/// the tile work of the next pair of row blocks is issued (into the other
/// pair of accumulators) before the current pair is stored and finished
/// with the `vpdpbusd` kernel's epilogue ([`finish_block_i8_512`]), so
/// the activation's arithmetic overlaps the tile
/// unit. `codes` points at the high words, the low words `4 * groups`
/// bytes after them; returns the non-finite count.
///
/// # Safety
/// AMX-INT8 is [`permitted`] and AVX-512 VNNI supported; `groups` is a
/// multiple of [`GROUPS_PER_CHUNK`]; `q` holds `rows.div_ceil(16) * 16 *
/// groups * 4` bytes and `row_sums` `rows.div_ceil(16) * 16` values; the
/// `2 x groups` code words at `codes` (high, then low) are readable;
/// `scales`, `bias` and `y` hold `rows` values.
#[target_feature(enable = "avx512f,avx512bw,avx512vnni,avx2,fma,f16c")]
#[allow(clippy::too_many_arguments)]
pub unsafe fn dense_i8_packed_amx(
    q: &[i8],
    row_sums: &[i32],
    scales: &[f32],
    rows: usize,
    groups: usize,
    codes: *const u32,
    x_scale: f32,
    bias: &[f32],
    y: &mut [f32],
    act: Activation,
) -> u32 {
    ensure_config();
    let blocks = rows.div_ceil(16);
    let pairs = blocks.div_ceil(2);
    let chunks = groups / GROUPS_PER_CHUNK;
    let bs = groups * 64;
    let stride = groups * 4;
    let (wp, sp, cp) = (q.as_ptr(), scales.as_ptr(), row_sums.as_ptr());
    let (ap, bp, yp) = (codes as *const u8, bias.as_ptr(), y.as_mut_ptr());
    let mut acc = Acc([0; 64]);
    let out = acc.0.as_mut_ptr();
    let issue = |i: usize| {
        let b = 2 * i;
        let (w0, pair) = (wp.add(b * bs), b + 1 < blocks);
        if i.is_multiple_of(2) {
            issue_pair!("tmm0", "tmm3", w0, bs, ap, stride, chunks, pair);
        } else {
            issue_pair!("tmm5", "tmm6", w0, bs, ap, stride, chunks, pair);
        }
    };
    let mut nonfinite = 0;
    issue(0);
    for i in 0..pairs {
        if i + 1 < pairs {
            issue(i + 1);
        }
        if i.is_multiple_of(2) {
            store_pair!("tmm0", "tmm3", out);
        } else {
            store_pair!("tmm5", "tmm6", out);
        }
        let b = 2 * i;
        let n = if b + 1 < blocks { 2 } else { 1 };
        for k in 0..n {
            let h = _mm512_loadu_si512(out.add(32 * k) as *const __m512i);
            let l = _mm512_loadu_si512(out.add(32 * k + 16) as *const __m512i);
            nonfinite +=
                finish_block_i8_512(h, l, cp, sp, x_scale, bp, yp, (b + k) * 16, rows, act);
        }
    }
    nonfinite
}

/// The accumulators' landing place, one cache line per block.
#[repr(C, align(64))]
struct Acc([i32; 64]);
