//! Machine probes for the floors the peers benchmark reports: the read
//! bandwidth of a buffer that stays in L2, and the peak multiply-add rates
//! of f32 FMA and int8 dot-product (VNNI) instructions on one core; and the
//! core's clock, which on a shared VM moves with the host's load and is
//! what makes absolute times of different runs incomparable. Each probe
//! runs on the calling thread (pin it first) and reports the best of
//! several repetitions, the rate the core reaches when nothing disturbs it.

use std::hint::black_box;
use std::time::Instant;

/// What a probe measured.
#[derive(Clone, Debug)]
pub struct Probe {
    /// Rate in units per second (bytes/s for bandwidth, MAC/s for peaks).
    pub rate: f64,
    /// The instructions the probe used.
    pub how: &'static str,
}

/// Best-of-`reps` rate of `run`, which returns the units of work it did.
fn best(reps: usize, mut run: impl FnMut() -> f64) -> f64 {
    run(); // warm-up: caches, page faults, frequency
    (0..reps)
        .map(|_| {
            let t0 = Instant::now();
            let work = run();
            work / t0.elapsed().as_secs_f64()
        })
        .fold(0.0, f64::max)
}

/// One cache line of floats: the probe's buffer is 64-byte aligned like
/// the packed weights, so no load splits a line.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct Line([f32; 16]);

/// Read bandwidth of a `kib`-KiB buffer read again and again (pick a size
/// well inside L2 and above L1), in bytes per second. The buffer is 64-byte
/// aligned (an unaligned one splits every AVX-512 load across two lines and
/// measured about 30% less here).
pub fn read_bandwidth(kib: usize) -> Probe {
    let lines = vec![Line([1.0; 16]); kib * 1024 / 64];
    // SAFETY: `Line` is 16 f32 with no padding (repr(C), size 64).
    let buf: &[f32] =
        unsafe { std::slice::from_raw_parts(lines.as_ptr().cast(), lines.len() * 16) };
    let passes = (256 * 1024 * 1024 / (kib * 1024)).max(1);
    let (sum, how) = widest_sum();
    let rate = best(5, || {
        for _ in 0..passes {
            // SAFETY: `widest_sum` picked a function this CPU supports.
            black_box(unsafe { sum(black_box(buf)) });
        }
        (passes * buf.len() * 4) as f64
    });
    Probe { rate, how }
}

/// The widest summing loop this CPU runs (its target features detected).
fn widest_sum() -> (unsafe fn(&[f32]) -> f32, &'static str) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return (
                x86::sum_avx512,
                "AVX-512 loads (vaddps zmm, 8 accumulators)",
            );
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            return (x86::sum_avx2, "AVX2 loads (vaddps ymm, 8 accumulators)");
        }
    }
    (sum_portable, "portable loop (compiler-vectorized)")
}

fn sum_portable(buf: &[f32]) -> f32 {
    let mut acc = [0f32; 16];
    for c in buf.chunks_exact(16) {
        for (a, v) in acc.iter_mut().zip(c) {
            *a += v;
        }
    }
    acc.iter().sum()
}

/// Peak f32 multiply-adds per second (FMA on the widest vectors this CPU
/// has), or `None` without FMA.
pub fn fma_peak() -> Option<Probe> {
    const ITERS: usize = 4_000_000;
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: avx512f was detected above.
            let rate = best(5, || unsafe { x86::fma_avx512(ITERS) });
            return Some(Probe {
                rate,
                how: "vfmadd231ps zmm, 12 independent chains",
            });
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: avx2 and fma were detected above.
            let rate = best(5, || unsafe { x86::fma_avx2(ITERS) });
            return Some(Probe {
                rate,
                how: "vfmadd231ps ymm, 12 independent chains",
            });
        }
    }
    let _ = ITERS;
    None
}

/// Peak int8 multiply-adds per second of the int8 kernels, each an int8
/// weight times a 15-bit activation code: `vpdpbusd` (AVX-512 VNNI), which
/// multiplies bytes, so the kernels run it twice per multiply-add (the
/// code's high and low bytes) and the rate is half its byte products'; else
/// `vpmaddwd` + `vpaddd` on ymm (the exact 15-bit-code multiply of the
/// AVX2 pair kernel); `None` on a CPU with neither.
pub fn vnni_peak() -> Option<Probe> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512vnni")
            && std::arch::is_x86_feature_detected!("avx512bw")
        {
            // SAFETY: avx512vnni and avx512bw were detected above.
            let rate = best(5, || unsafe { x86::vnni_avx512(4_000_000) }) / 2.0;
            return Some(Probe {
                rate,
                how: "vpdpbusd zmm, 12 independent chains; two per multiply-add of a 15-bit code",
            });
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: avx2 was detected above.
            let rate = best(5, || unsafe { x86::maddwd_avx2(4_000_000) });
            return Some(Probe {
                rate,
                how: "vpmaddwd + vpaddd ymm, 12 independent chains",
            });
        }
    }
    None
}

/// f16 to f32 conversion rate with an FMA on each converted vector (the
/// inner step of the f16 kernels), in values per second, from an
/// L1-resident buffer: `(16 lanes, 8 lanes)`, i.e. `vcvtph2ps zmm` and
/// `vcvtph2ps ymm` (`None` without AVX-512; the 8-lane one alone on AVX2
/// is not probed). Zen 4 converts more values a cycle on ymm
/// (`kernels::packed::F16Blocks::MixedHalves`).
pub fn f16_conversion() -> Option<(Probe, Probe)> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("f16c")
            && std::arch::is_x86_feature_detected!("fma")
        {
            let buf: Vec<u16> = (0..256u16).map(|i| 0x3C00 + i).collect();
            // SAFETY: avx512f, avx2, f16c and fma were detected above; `buf`
            // holds the 128 values each round reads.
            let zmm = best(5, || unsafe { x86::cvt_fma_avx512(&buf, 400_000) });
            // SAFETY: as above.
            let ymm = best(5, || unsafe { x86::cvt_fma_avx2(&buf, 400_000) });
            return Some((
                Probe {
                    rate: zmm,
                    how: "vcvtph2ps zmm + vfmadd231ps zmm, 8 independent chains",
                },
                Probe {
                    rate: ymm,
                    how: "vcvtph2ps ymm + vfmadd231ps ymm, 8 independent chains",
                },
            ));
        }
    }
    None
}

/// The core's clock in Hz, from a chain of dependent register-register
/// integer adds (one a cycle: each add waits for the one before), best of
/// 5; `None` on other architectures. The addend is a register, not an
/// immediate: Intel cores from Golden Cove on fold small immediate adds at
/// register rename, which would read several adds a cycle.
pub fn clock() -> Option<Probe> {
    // Iterations of 100 chained adds each: 2 M adds, about 1 ms, a call.
    const ITERS: u64 = 20_000;
    /// `iters` times 100 chained adds; returns the adds done.
    #[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
    fn chain(iters: u64) -> f64 {
        let (mut x, mut n) = (0u64, iters);
        // SAFETY: register arithmetic only; no memory, no stack.
        #[cfg(target_arch = "x86_64")]
        unsafe {
            std::arch::asm!(
                "2:", ".rept 100", "add {x}, {one}", ".endr", "dec {n}", "jnz 2b",
                x = inout(reg) x, n = inout(reg) n, one = in(reg) 1u64,
                options(nomem, nostack),
            );
        }
        // SAFETY: as above.
        #[cfg(target_arch = "aarch64")]
        unsafe {
            std::arch::asm!(
                "2:", ".rept 100", "add {x}, {x}, {one}", ".endr", "subs {n}, {n}, #1", "b.ne 2b",
                x = inout(reg) x, n = inout(reg) n, one = in(reg) 1u64,
                options(nomem, nostack),
            );
        }
        black_box((x, n));
        (iters * 100) as f64
    }
    #[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
    {
        Some(Probe {
            rate: best(5, || chain(ITERS)),
            how: "a chain of dependent register adds, one a cycle",
        })
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    {
        let _ = ITERS;
        None
    }
}

/// The lowest and highest clock of several [`clock`] probes taken through
/// a run (before its rounds and after each), in Hz.
#[derive(Clone, Copy, Debug, Default)]
pub struct ClockRange {
    /// Lowest probe, Hz (0 before the first).
    pub low: f64,
    /// Highest probe, Hz.
    pub high: f64,
    /// Probes taken.
    pub probes: usize,
}

impl ClockRange {
    /// Takes one more [`clock`] probe (none where it is `None`).
    pub fn probe(&mut self) {
        if let Some(p) = clock() {
            self.low = if self.probes == 0 {
                p.rate
            } else {
                self.low.min(p.rate)
            };
            self.high = self.high.max(p.rate);
            self.probes += 1;
        }
    }

    /// `low to high GHz`, or `not probed` without a probe.
    pub fn range(&self) -> String {
        if self.probes == 0 {
            "not probed".to_string()
        } else {
            format!("{:.2} to {:.2} GHz", self.low / 1e9, self.high / 1e9)
        }
    }

    /// One sentence for a benchmark's header.
    pub fn describe(&self) -> String {
        if self.probes == 0 {
            return "Clock: not probed on this architecture.".to_string();
        }
        format!(
            "Clock (a chain of dependent register adds, one a cycle; {} probes through the run, from before the first round to its end, each the best of 5): \
             {}. On a shared VM it moves with the host's load: compare runs by ratios, \
             or by times scaled by the clock.",
            self.probes,
            self.range()
        )
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// Sum of `buf` (length a multiple of 128) with 8 zmm accumulators.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn sum_avx512(buf: &[f32]) -> f32 {
        let mut acc = [_mm512_setzero_ps(); 8];
        for c in buf.chunks_exact(128) {
            for (k, a) in acc.iter_mut().enumerate() {
                // SAFETY: 16 floats at offset 16k lie inside the 128-float chunk.
                *a = _mm512_add_ps(*a, unsafe { _mm512_loadu_ps(c.as_ptr().add(16 * k)) });
            }
        }
        let mut s = _mm512_setzero_ps();
        for a in acc {
            s = _mm512_add_ps(s, a);
        }
        _mm512_reduce_add_ps(s)
    }

    /// Sum of `buf` (length a multiple of 64) with 8 ymm accumulators.
    #[target_feature(enable = "avx2")]
    pub unsafe fn sum_avx2(buf: &[f32]) -> f32 {
        let mut acc = [_mm256_setzero_ps(); 8];
        for c in buf.chunks_exact(64) {
            for (k, a) in acc.iter_mut().enumerate() {
                // SAFETY: 8 floats at offset 8k lie inside the 64-float chunk.
                *a = _mm256_add_ps(*a, unsafe { _mm256_loadu_ps(c.as_ptr().add(8 * k)) });
            }
        }
        let mut out = [0f32; 8];
        for a in acc {
            let mut v = [0f32; 8];
            // SAFETY: `v` holds 8 floats.
            unsafe { _mm256_storeu_ps(v.as_mut_ptr(), a) };
            for (o, x) in out.iter_mut().zip(v) {
                *o += x;
            }
        }
        out.iter().sum()
    }

    /// Sums the accumulators into `black_box`, so the probe loops that
    /// fill them are not optimized away.
    #[target_feature(enable = "avx512f")]
    fn keep_ps512(acc: &[__m512]) {
        let s = acc
            .iter()
            .fold(_mm512_setzero_ps(), |s, &x| _mm512_add_ps(s, x));
        core::hint::black_box(_mm512_reduce_add_ps(s));
    }

    /// [`keep_ps512`] for ymm accumulators.
    #[target_feature(enable = "avx")]
    fn keep_ps256(acc: &[__m256]) {
        let s = acc
            .iter()
            .fold(_mm256_setzero_ps(), |s, &x| _mm256_add_ps(s, x));
        let mut v = [0f32; 8];
        // SAFETY: `v` holds 8 floats.
        unsafe { _mm256_storeu_ps(v.as_mut_ptr(), s) };
        core::hint::black_box(v.iter().sum::<f32>());
    }

    /// `iters` rounds of 12 independent zmm FMAs; returns the MACs done.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn fma_avx512(iters: usize) -> f64 {
        let mut acc = [_mm512_set1_ps(0.0); 12];
        let a = _mm512_set1_ps(core::hint::black_box(0.999_999));
        let b = _mm512_set1_ps(core::hint::black_box(1e-7));
        for _ in 0..iters {
            for x in acc.iter_mut() {
                *x = _mm512_fmadd_ps(*x, a, b);
            }
        }
        keep_ps512(&acc);
        (iters * 12 * 16) as f64
    }

    /// `iters` rounds of 8 f16 vectors of 16 lanes (`buf[..128]`) each
    /// converted and multiplied into its own accumulator; returns the
    /// values converted. The pointer passes through `black_box` every
    /// round, so the conversions cannot be hoisted out of the loop.
    #[target_feature(enable = "avx512f,f16c,fma")]
    pub unsafe fn cvt_fma_avx512(buf: &[u16], iters: usize) -> f64 {
        assert!(buf.len() >= 128);
        let mut acc = [_mm512_set1_ps(0.0); 8];
        let x = _mm512_set1_ps(core::hint::black_box(1e-7));
        for _ in 0..iters {
            let p = core::hint::black_box(buf.as_ptr());
            for (k, a) in acc.iter_mut().enumerate() {
                // SAFETY: `buf` holds 128 values (asserted).
                let h = unsafe { _mm256_loadu_si256(p.add(k * 16).cast()) };
                *a = _mm512_fmadd_ps(_mm512_cvtph_ps(h), x, *a);
            }
        }
        keep_ps512(&acc);
        (iters * 8 * 16) as f64
    }

    /// [`cvt_fma_avx512`] in 8 lanes: `iters` rounds of 8 f16 vectors of
    /// 8 lanes (`buf[..64]`); returns the values converted.
    #[target_feature(enable = "avx2,f16c,fma")]
    pub unsafe fn cvt_fma_avx2(buf: &[u16], iters: usize) -> f64 {
        assert!(buf.len() >= 64);
        let mut acc = [_mm256_set1_ps(0.0); 8];
        let x = _mm256_set1_ps(core::hint::black_box(1e-7));
        for _ in 0..iters {
            let p = core::hint::black_box(buf.as_ptr());
            for (k, a) in acc.iter_mut().enumerate() {
                // SAFETY: `buf` holds 64 values (asserted).
                let h = unsafe { _mm_loadu_si128(p.add(k * 8).cast()) };
                *a = _mm256_fmadd_ps(_mm256_cvtph_ps(h), x, *a);
            }
        }
        keep_ps256(&acc);
        (iters * 8 * 8) as f64
    }

    /// `iters` rounds of 12 independent ymm FMAs; returns the MACs done.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn fma_avx2(iters: usize) -> f64 {
        let mut acc = [_mm256_set1_ps(0.0); 12];
        let a = _mm256_set1_ps(core::hint::black_box(0.999_999));
        let b = _mm256_set1_ps(core::hint::black_box(1e-7));
        for _ in 0..iters {
            for x in acc.iter_mut() {
                *x = _mm256_fmadd_ps(*x, a, b);
            }
        }
        keep_ps256(&acc);
        (iters * 12 * 8) as f64
    }

    /// `iters` rounds of 12 independent chains of `vpmaddwd` (16 i16 x i16
    /// products each) and `vpaddd`; returns the MACs done.
    #[target_feature(enable = "avx2")]
    pub unsafe fn maddwd_avx2(iters: usize) -> f64 {
        let mut acc = [_mm256_setzero_si256(); 12];
        let b = _mm256_set1_epi16(core::hint::black_box(-2));
        for _ in 0..iters {
            // The multiply reads the chain's accumulator, so it cannot be
            // hoisted out of the loop.
            for x in acc.iter_mut() {
                *x = _mm256_add_epi32(*x, _mm256_madd_epi16(*x, b));
            }
        }
        let mut s = _mm256_setzero_si256();
        for x in acc {
            s = _mm256_add_epi32(s, x);
        }
        let lanes: [i32; 8] = core::mem::transmute(s);
        core::hint::black_box(lanes);
        (iters * 12 * 16) as f64
    }

    /// `iters` rounds of 12 independent `vpdpbusd` (64 u8 x i8 products
    /// each); returns the MACs done.
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub unsafe fn vnni_avx512(iters: usize) -> f64 {
        let mut acc = [_mm512_setzero_si512(); 12];
        let a = _mm512_set1_epi8(core::hint::black_box(3));
        let b = _mm512_set1_epi8(core::hint::black_box(-2));
        for _ in 0..iters {
            for x in acc.iter_mut() {
                *x = _mm512_dpbusd_epi32(*x, a, b);
            }
        }
        let mut s = _mm512_setzero_si512();
        for x in acc {
            s = _mm512_add_epi32(s, x);
        }
        core::hint::black_box(_mm512_reduce_add_epi32(s));
        (iters * 12 * 64) as f64
    }
}

/// All the probes but the clock, kept at their best over repeated measurements (a
/// shared machine's neighbours lower single measurements).
#[derive(Clone, Debug)]
pub struct Peaks {
    /// L2-resident read bandwidth, bytes/s.
    pub read: Probe,
    /// f32 FMA peak, MAC/s.
    pub fma: Option<Probe>,
    /// int8 peak ([`vnni_peak`]: VNNI, else AVX2 `vpmaddwd`), in
    /// multiply-adds of an int8 weight by a 15-bit code a second.
    pub vnni: Option<Probe>,
    /// f16 conversion with an FMA, 16 and 8 lanes ([`f16_conversion`]),
    /// values/s.
    pub f16: Option<(Probe, Probe)>,
}

impl Peaks {
    /// Runs every probe once (the bandwidth one on a `kib`-KiB buffer).
    pub fn measure(kib: usize) -> Self {
        Self {
            read: read_bandwidth(kib),
            fma: fma_peak(),
            vnni: vnni_peak(),
            f16: f16_conversion(),
        }
    }

    /// Keeps the higher rate of each probe.
    pub fn keep_best(&mut self, other: Self) {
        fn pick(a: &mut Probe, b: Probe) {
            if b.rate > a.rate {
                *a = b;
            }
        }
        pick(&mut self.read, other.read);
        for (a, b) in [(&mut self.fma, other.fma), (&mut self.vnni, other.vnni)] {
            match (a.as_mut(), b) {
                (Some(a), Some(b)) => pick(a, b),
                (None, b) => *a = b,
                _ => {}
            }
        }
        match (self.f16.as_mut(), other.f16) {
            (Some((a16, a8)), Some((b16, b8))) => {
                pick(a16, b16);
                pick(a8, b8);
            }
            (None, b) => self.f16 = b,
            _ => {}
        }
    }
}
