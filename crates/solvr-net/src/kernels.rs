//! Register-blocked f32 kernels of the sparse convolution for x86-64 with AVX2 + FMA.
//!
//! The generic loops in `conv.rs` are axpy rows: every multiply-add loads and stores its
//! accumulator, so they run at a fraction of the FMA units' rate. Here a tile of M pairs that
//! share one kernel offset k is multiplied by W[k] with the M × (16 or 8) accumulators held in
//! registers, W[k]'s row loaded once per M pairs: the inner loop is FMA-bound, like a GEMM
//! micro-kernel, and needs no gathered copy of the inputs.
//!
//! Both kernels are deterministic and independent of the thread count: every output element
//! is summed in the same order (offsets ascending, then pairs in map order) whatever the split.

use crate::sparse::{BlockedPairs, KernelMap};
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// Whether the fast path can run: AVX2 + FMA, some input channels and a (non-zero) multiple of 8
/// output channels.
pub fn available(cin: usize, cout: usize) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        cin > 0
            && cout > 0
            && cout.is_multiple_of(8)
            && std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (cin, cout);
        false
    }
}

/// out[o, :] = Σ_{(i, k) → o} x[i, :] · W[k] (W is K × cin × cout). Caller checks [`available`].
pub fn conv_f32(x: &[f32], w: &[f32], cin: usize, cout: usize, map: &KernelMap, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        use rayon::prelude::*;
        let blocked = map.blocked();
        let rows = blocked.block_rows;
        out.par_chunks_mut(rows * cout)
            .enumerate()
            .for_each(|(b, out_block)| {
                // SAFETY: `available` checked AVX2 + FMA and cout % 8 == 0; every index is a row
                // of the map (< n_in for x, inside this block for out) by construction.
                unsafe { conv_block(x, w, cin, cout, blocked, b, out_block) }
            });
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (x, w, cin, cout, map, out);
        unreachable!("kernels::available is false off x86-64");
    }
}

/// dW[k] = Σ_{(i, o) under k} x[i, :]ᵀ g[o, :]. Caller checks [`available`].
pub fn weight_grad_f32(
    x: &[f32],
    g: &[f32],
    cin: usize,
    cout: usize,
    map: &KernelMap,
    dw: &mut [f32],
) {
    #[cfg(target_arch = "x86_64")]
    {
        use rayon::prelude::*;
        dw.par_chunks_mut(cin * cout)
            .enumerate()
            .for_each(|(k, dw_k)| {
                let pairs: Vec<(u32, u32)> =
                    map.by_k.row(k).iter().map(|&p| map.k_pair(p)).collect();
                // SAFETY: as in `conv_f32`; pairs index rows of x (n_in) and g (n_out).
                unsafe { weight_grad_offset(x, g, cin, cout, &pairs, dw_k) }
            });
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (x, g, cin, cout, map, dw);
        unreachable!("kernels::available is false off x86-64");
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn conv_block(
    x: &[f32],
    w: &[f32],
    cin: usize,
    cout: usize,
    blocked: &BlockedPairs,
    b: usize,
    out_block: &mut [f32],
) {
    let o0 = b * blocked.block_rows;
    let xp = x.as_ptr();
    let outp = out_block.as_mut_ptr();
    for k in 0..blocked.volume {
        let pairs = blocked.pairs(b, k);
        let wk = w[k * cin * cout..][..cin * cout].as_ptr();
        // SAFETY (whole loop): pairs (i, o) have i < n_in and o in this block; within one offset
        // the outputs are distinct, so the M accumulator rows of a tile never alias.
        unsafe {
            if cout.is_multiple_of(16) {
                let mut tiles = pairs.chunks_exact(6);
                for t in &mut tiles {
                    conv_tile::<6, 2>(xp, cin, wk, cout, t, o0, outp);
                }
                for t in tiles.remainder().chunks(1) {
                    conv_tile::<1, 2>(xp, cin, wk, cout, t, o0, outp);
                }
            } else {
                let mut tiles = pairs.chunks_exact(8);
                for t in &mut tiles {
                    conv_tile::<8, 1>(xp, cin, wk, cout, t, o0, outp);
                }
                for t in tiles.remainder().chunks(1) {
                    conv_tile::<1, 1>(xp, cin, wk, cout, t, o0, outp);
                }
            }
        }
    }
}

/// out[o_r, :] += x[i_r, :] · W_k for the M pairs (i_r, o_r) of `tile`, 8·NC columns at a time.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn conv_tile<const M: usize, const NC: usize>(
    x: *const f32,
    cin: usize,
    wk: *const f32,
    cout: usize,
    tile: &[(u32, u32)],
    o0: usize,
    out: *mut f32,
) {
    let mut xr = [x; M];
    let mut orow = [out; M];
    for r in 0..M {
        let (i, o) = tile[r];
        // SAFETY: see `conv_block`.
        unsafe {
            xr[r] = x.add(i as usize * cin);
            orow[r] = out.add((o as usize - o0) * cout);
        }
    }
    let mut col = 0;
    while col < cout {
        // SAFETY: col + 8·NC ≤ cout (cout is a multiple of 8·NC); rows are in bounds.
        unsafe {
            let mut acc = [[_mm256_setzero_ps(); NC]; M];
            for r in 0..M {
                for j in 0..NC {
                    acc[r][j] = _mm256_loadu_ps(orow[r].add(col + 8 * j));
                }
            }
            for ci in 0..cin {
                let wrow = wk.add(ci * cout + col);
                let mut wv = [_mm256_setzero_ps(); NC];
                for j in 0..NC {
                    wv[j] = _mm256_loadu_ps(wrow.add(8 * j));
                }
                for r in 0..M {
                    let a = _mm256_set1_ps(*xr[r].add(ci));
                    for j in 0..NC {
                        acc[r][j] = _mm256_fmadd_ps(a, wv[j], acc[r][j]);
                    }
                }
            }
            for r in 0..M {
                for j in 0..NC {
                    _mm256_storeu_ps(orow[r].add(col + 8 * j), acc[r][j]);
                }
            }
        }
        col += 8 * NC;
    }
}

/// The pairs of one offset are walked in chunks small enough that their rows of x and g stay
/// in L1 while every (input channel, output column) tile of dW[k] passes over them.
#[cfg(target_arch = "x86_64")]
const WGRAD_CHUNK: usize = 64;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn weight_grad_offset(
    x: &[f32],
    g: &[f32],
    cin: usize,
    cout: usize,
    pairs: &[(u32, u32)],
    dw_k: &mut [f32],
) {
    let (xp, gp, dwp) = (x.as_ptr(), g.as_ptr(), dw_k.as_mut_ptr());
    for chunk in pairs.chunks(WGRAD_CHUNK) {
        // SAFETY: see `weight_grad_f32`; ci0 + MC ≤ cin and col + 8·NC ≤ cout below.
        unsafe {
            if cout.is_multiple_of(16) {
                wgrad_rows::<4, 2>(xp, gp, cin, cout, chunk, dwp);
            } else {
                wgrad_rows::<8, 1>(xp, gp, cin, cout, chunk, dwp);
            }
        }
    }
}

/// All input-channel rows of dW[k] for one chunk: MC rows at a time, then one by one.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn wgrad_rows<const MC: usize, const NC: usize>(
    x: *const f32,
    g: *const f32,
    cin: usize,
    cout: usize,
    chunk: &[(u32, u32)],
    dw: *mut f32,
) {
    let mut ci0 = 0;
    // SAFETY: ci0 + MC ≤ cin, ci0 + 1 ≤ cin in the two loops.
    unsafe {
        while ci0 + MC <= cin {
            wgrad_tile::<MC, NC>(x, g, cin, cout, chunk, ci0, dw);
            ci0 += MC;
        }
        while ci0 < cin {
            wgrad_tile::<1, NC>(x, g, cin, cout, chunk, ci0, dw);
            ci0 += 1;
        }
    }
}

/// dW[ci0 + r, :] += Σ_{(i, o) ∈ chunk} x[i, ci0 + r] · g[o, :] for r < MC.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn wgrad_tile<const MC: usize, const NC: usize>(
    x: *const f32,
    g: *const f32,
    cin: usize,
    cout: usize,
    chunk: &[(u32, u32)],
    ci0: usize,
    dw: *mut f32,
) {
    let mut col = 0;
    while col < cout {
        // SAFETY: see `wgrad_rows` and `weight_grad_f32`.
        unsafe {
            let mut acc = [[_mm256_setzero_ps(); NC]; MC];
            for r in 0..MC {
                for j in 0..NC {
                    acc[r][j] = _mm256_loadu_ps(dw.add((ci0 + r) * cout + col + 8 * j));
                }
            }
            for &(i, o) in chunk {
                let grow = g.add(o as usize * cout + col);
                let xrow = x.add(i as usize * cin + ci0);
                let mut gv = [_mm256_setzero_ps(); NC];
                for j in 0..NC {
                    gv[j] = _mm256_loadu_ps(grow.add(8 * j));
                }
                for r in 0..MC {
                    let a = _mm256_set1_ps(*xrow.add(r));
                    for j in 0..NC {
                        acc[r][j] = _mm256_fmadd_ps(a, gv[j], acc[r][j]);
                    }
                }
            }
            for r in 0..MC {
                for j in 0..NC {
                    _mm256_storeu_ps(dw.add((ci0 + r) * cout + col + 8 * j), acc[r][j]);
                }
            }
        }
        col += 8 * NC;
    }
}
