//! Semi-global aggregation, winner-take-all, sub-pixel refinement and the per-row
//! left-right / uniqueness checks.
//!
//! Layout: costs of one image row are `i16`, `[x][d]` with `d` contiguous, so every path update
//! is a straight loop over `d` that LLVM turns into 16 (AVX2) or 32 (AVX-512) lanes. Path
//! buffers carry one sentinel slot on each side of the `d` range (`stride = nd + 2`) so that
//! the `d ± 1` neighbours need no branch. Rows are processed in bands: each band owns its
//! scratch buffers (allocated once per band, never per pixel) and runs on its own rayon task.

use crate::{Paths, Subpixel};
use rayon::prelude::*;

/// Value of the sentinel slots: larger than any path cost, small enough that `BIG + P1`
/// cannot overflow `i16`.
const BIG: i16 = 16_000;

/// The inputs every band reads.
pub(crate) struct Problem<'a> {
    pub w: usize,
    pub h: usize,
    pub nd: usize,
    pub left: &'a [u8],
    pub census_l: &'a [u64],
    pub census_r: &'a [u64],
    pub p1: i16,
    /// P2 as a function of the grey-level step along the path.
    pub p2_lut: [i16; 256],
    /// Largest Hamming distance of one census pair.
    pub census_max: i16,
    /// Radius of the box the census costs are summed over (0: a single pixel).
    pub box_radius: usize,
    pub uniqueness_pct: i32,
    pub lr_max_diff: i32,
    pub subpixel: Subpixel,
}

/// Which paths one sweep over the rows carries. `vert` holds the column offset of each
/// vertical/diagonal predecessor in the previous row (−1: from the upper left, when going down).
struct Pass {
    lr: bool,
    rl: bool,
    vert: &'static [isize],
}

const VERT3: &[isize] = &[-1, 0, 1];
const VERT1: &[isize] = &[0];

/// (first pass, second pass). A single-pass plan does winner-take-all in its only pass.
fn plan(paths: Paths) -> (Pass, Option<Pass>) {
    let p = |lr, rl, vert| Pass { lr, rl, vert };
    match paths {
        Paths::Three => (p(true, true, VERT1), None),
        Paths::Five => (p(true, true, VERT3), None),
        Paths::Four => (p(true, false, VERT1), Some(p(false, true, VERT1))),
        Paths::Eight => (p(true, false, VERT3), Some(p(false, true, VERT3))),
    }
}

struct Scratch {
    cost: Vec<i16>,
    sum: Vec<i16>,
    h_prev: Vec<i16>,
    h_cur: Vec<i16>,
    v_prev: Vec<Vec<i16>>,
    v_cur: Vec<Vec<i16>>,
    vmin_prev: Vec<Vec<i16>>,
    vmin_cur: Vec<Vec<i16>>,
    rev_right: Vec<u64>,
    cache: CostCache,
    disp2: Vec<i16>,
    disp2_cost: Vec<i16>,
}

impl Scratch {
    fn new(p: &Problem, n_vert: usize) -> Self {
        let (w, nd) = (p.w, p.nd);
        let dp = nd + 2;
        Self {
            cost: vec![0; w * nd],
            sum: vec![0; w * nd],
            h_prev: vec![BIG; dp],
            h_cur: vec![BIG; dp],
            v_prev: (0..n_vert).map(|_| vec![BIG; w * dp]).collect(),
            v_cur: (0..n_vert).map(|_| vec![BIG; w * dp]).collect(),
            vmin_prev: (0..n_vert).map(|_| vec![0; w]).collect(),
            vmin_cur: (0..n_vert).map(|_| vec![0; w]).collect(),
            rev_right: vec![0; w],
            cache: CostCache::new(p),
            disp2: vec![-1; w],
            disp2_cost: vec![i16::MAX; w],
        }
    }
}

/// Output rows of one band: sub-pixel disparity (NaN = invalid) and cost curvature.
struct RowOut<'a> {
    disp: &'a mut [f32],
    curvature: &'a mut [f32],
}

/// Runs the whole aggregation and writes `disp` / `curvature` (both `w * h`).
pub(crate) fn aggregate(
    p: &Problem,
    paths: Paths,
    bands: usize,
    warmup: usize,
    disp: &mut [f32],
    curvature: &mut [f32],
) {
    let bands = if bands == 0 {
        rayon::current_num_threads()
    } else {
        bands
    };
    let n_bands = bands.clamp(1, (p.h / 16).max(1));
    let rows_per = p.h.div_ceil(n_bands);
    let n_bands = p.h.div_ceil(rows_per);
    disp.par_chunks_mut(rows_per * p.w)
        .zip(curvature.par_chunks_mut(rows_per * p.w))
        .enumerate()
        .for_each(|(b, (d, c))| {
            let r0 = b * rows_per;
            let r1 = (r0 + rows_per).min(p.h);
            let out = RowOut {
                disp: d,
                curvature: c,
            };
            run_band(p, paths, r0, r1, b, n_bands, warmup, out);
        });
}

fn run_band(
    p: &Problem,
    paths: Paths,
    r0: usize,
    r1: usize,
    band: usize,
    n_bands: usize,
    warmup: usize,
    out: RowOut,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vpopcntdq")
        {
            // SAFETY: the features were detected at run time.
            unsafe { band_avx512(p, paths, r0, r1, band, n_bands, warmup, out) };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the feature was detected at run time.
            unsafe { band_avx2(p, paths, r0, r1, band, n_bands, warmup, out) };
            return;
        }
    }
    band_impl(p, paths, r0, r1, band, n_bands, warmup, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt,bmi1,bmi2,lzcnt")]
unsafe fn band_avx2(
    p: &Problem,
    paths: Paths,
    r0: usize,
    r1: usize,
    band: usize,
    n_bands: usize,
    warmup: usize,
    out: RowOut,
) {
    band_impl(p, paths, r0, r1, band, n_bands, warmup, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx2,popcnt,bmi1,bmi2,lzcnt")]
unsafe fn band_avx512(
    p: &Problem,
    paths: Paths,
    r0: usize,
    r1: usize,
    band: usize,
    n_bands: usize,
    warmup: usize,
    out: RowOut,
) {
    band_impl(p, paths, r0, r1, band, n_bands, warmup, out)
}

#[inline(always)]
fn band_impl(
    p: &Problem,
    paths: Paths,
    r0: usize,
    r1: usize,
    band: usize,
    n_bands: usize,
    warmup: usize,
    mut out: RowOut,
) {
    let (first, second) = plan(paths);
    let n_vert = first
        .vert
        .len()
        .max(second.as_ref().map_or(0, |s| s.vert.len()));
    let mut s = Scratch::new(p, n_vert);
    let row_len = p.w * p.nd;
    match second {
        None => {
            // Bands after the first start `warmup` rows early so that their vertical paths
            // arrive with support from above, as in one pass over the whole image.
            let _ = (band, n_bands);
            let rows: Vec<usize> = (r0.saturating_sub(warmup)..r1).collect();
            let mut sum = std::mem::take(&mut s.sum);
            let mut prev = None;
            for &y in &rows {
                let wta = (y >= r0).then_some(y - r0);
                sweep_row(p, &first, &mut s, y, prev, &mut sum, true, wta, &mut out);
                prev = Some(y);
            }
        }
        Some(second) => {
            let mut volume = vec![0i16; (r1 - r0) * row_len];
            let mut dummy = std::mem::take(&mut s.sum);
            let mut prev = None;
            for y in r0.saturating_sub(warmup)..r1 {
                let sum = if y >= r0 {
                    &mut volume[(y - r0) * row_len..(y - r0 + 1) * row_len]
                } else {
                    &mut dummy[..]
                };
                sweep_row(p, &first, &mut s, y, prev, sum, true, None, &mut out);
                prev = Some(y);
            }
            let mut prev = None;
            for y in (r0..(r1 + warmup).min(p.h)).rev() {
                let (sum, wta) = if y < r1 {
                    let row = &mut volume[(y - r0) * row_len..(y - r0 + 1) * row_len];
                    (row, Some(y - r0))
                } else {
                    (&mut dummy[..], None)
                };
                let fresh = wta.is_none();
                sweep_row(p, &second, &mut s, y, prev, sum, fresh, wta, &mut out);
                prev = Some(y);
            }
        }
    }
}

/// Matching cost of row `y` for all `x` and `d`; `d > x` (no pixel in the right image) gets
/// the largest cost so that paths carry nothing through it.
/// Box-summed census costs of the rows a band visits in order: each row's Hamming costs are
/// computed once (u8) and the vertical box sum is updated incrementally when consecutive rows
/// are asked for, so the box costs little more than a single pixel.
struct CostCache {
    rows: Vec<Vec<u8>>,
    tags: Vec<usize>,
    vsum: Vec<i16>,
    vtag: Option<usize>,
}

impl CostCache {
    fn new(p: &Problem) -> Self {
        let n = if p.box_radius > 0 {
            2 * p.box_radius + 2
        } else {
            0
        };
        Self {
            rows: (0..n).map(|_| vec![0u8; p.w * p.nd]).collect(),
            tags: vec![usize::MAX; n],
            vsum: vec![0; if n > 0 { p.w * p.nd } else { 0 }],
            vtag: None,
        }
    }

    #[inline(always)]
    fn slot(&mut self, p: &Problem, yy: usize, rev_right: &mut [u64]) -> usize {
        let k = yy % self.rows.len();
        if self.tags[k] != yy {
            hamming_row_u8(p, yy, rev_right, &mut self.rows[k]);
            self.tags[k] = yy;
        }
        k
    }
}

#[inline(always)]
fn cost_row(p: &Problem, y: usize, rev_right: &mut [u64], cache: &mut CostCache, cost: &mut [i16]) {
    let r = p.box_radius;
    if r == 0 {
        hamming_row(p, y, rev_right, cost);
        return;
    }
    let (w, nd, h) = (p.w, p.nd, p.h);
    let clamp = |v: isize| v.clamp(0, h as isize - 1) as usize;
    let (yi, ri) = (y as isize, r as isize);
    let step = match cache.vtag {
        Some(t) if t + 1 == y => Some((clamp(yi + ri), clamp(yi - 1 - ri))),
        Some(t) if t == y + 1 => Some((clamp(yi - ri), clamp(yi + 1 + ri))),
        _ => None,
    };
    match step {
        Some((add, sub)) => {
            let ka = cache.slot(p, add, rev_right);
            let ks = cache.slot(p, sub, rev_right);
            let (ra, rs) = (&cache.rows[ka], &cache.rows[ks]);
            for ((v, &a), &b) in cache.vsum.iter_mut().zip(ra.iter()).zip(rs.iter()) {
                *v += a as i16 - b as i16;
            }
        }
        None => {
            cache.vsum.fill(0);
            for dy in -ri..=ri {
                let k = cache.slot(p, clamp(yi + dy), rev_right);
                for (v, &a) in cache.vsum.iter_mut().zip(cache.rows[k].iter()) {
                    *v += a as i16;
                }
            }
        }
    }
    cache.vtag = Some(y);
    // Horizontal box as a running sum over x (columns clamped at the border).
    let vs = &cache.vsum;
    let col = |x: isize| {
        let x = x.clamp(0, w as isize - 1) as usize;
        &vs[x * nd..(x + 1) * nd]
    };
    let (first, rest) = cost.split_at_mut(nd);
    first.fill(0);
    for dx in -ri..=ri {
        for (o, &v) in first.iter_mut().zip(col(dx)) {
            *o += v;
        }
    }
    let mut prev: &[i16] = first;
    for (i, out) in rest.chunks_exact_mut(nd).enumerate() {
        let x = i as isize + 1;
        let (a, b) = (col(x + ri), col(x - 1 - ri));
        for (((o, &pv), &av), &bv) in out.iter_mut().zip(prev).zip(a).zip(b) {
            *o = pv + av - bv;
        }
        prev = out;
    }
}

/// Hamming costs of row `y`; `d > x` (no pixel in the right image) gets the largest cost so
/// that paths carry nothing through it.
#[inline(always)]
fn hamming_row(p: &Problem, y: usize, rev_right: &mut [u64], cost: &mut [i16]) {
    let (w, nd) = (p.w, p.nd);
    let cl = &p.census_l[y * w..(y + 1) * w];
    fill_reversed(p, y, rev_right);
    for x in 0..w {
        let out = &mut cost[x * nd..(x + 1) * nd];
        let valid = nd.min(x + 1);
        let r = &rev_right[w - 1 - x..w - 1 - x + valid];
        let c = cl[x];
        for (o, &v) in out[..valid].iter_mut().zip(r) {
            *o = (c ^ v).count_ones() as i16;
        }
        out[valid..].fill(p.census_max);
    }
}

#[inline(always)]
fn hamming_row_u8(p: &Problem, y: usize, rev_right: &mut [u64], cost: &mut [u8]) {
    let (w, nd) = (p.w, p.nd);
    let cl = &p.census_l[y * w..(y + 1) * w];
    fill_reversed(p, y, rev_right);
    for x in 0..w {
        let out = &mut cost[x * nd..(x + 1) * nd];
        let valid = nd.min(x + 1);
        let r = &rev_right[w - 1 - x..w - 1 - x + valid];
        let c = cl[x];
        for (o, &v) in out[..valid].iter_mut().zip(r) {
            *o = (c ^ v).count_ones() as u8;
        }
        out[valid..].fill(p.census_max as u8);
    }
}

/// The right census row reversed, so that the right pixels x−d for increasing d are contiguous.
#[inline(always)]
fn fill_reversed(p: &Problem, y: usize, rev_right: &mut [u64]) {
    let w = p.w;
    let cr = &p.census_r[y * w..(y + 1) * w];
    for (k, r) in rev_right.iter_mut().enumerate() {
        *r = cr[w - 1 - k];
    }
}

/// One path update at one pixel: L(d) = C(d) + min(L'(d), L'(d±1) + P1, min L' + P2) − min L'.
/// Adds L into `sum`, returns min L.
#[inline(always)]
fn step<const ADD: bool>(
    c: &[i16],
    prev: &[i16],
    prev_min: i16,
    p1: i16,
    p2: i16,
    out: &mut [i16],
    sum: &mut [i16],
) -> i16 {
    let nd = c.len();
    let pm = &prev[0..nd];
    let p0 = &prev[1..nd + 1];
    let pp = &prev[2..nd + 2];
    let out = &mut out[1..nd + 1];
    let sum = &mut sum[..nd];
    let base = prev_min + p2;
    let mut m = i16::MAX;
    for i in 0..nd {
        let v = c[i] + p0[i].min(pm[i].min(pp[i]) + p1).min(base) - prev_min;
        out[i] = v;
        if ADD {
            sum[i] += v;
        } else {
            sum[i] = v;
        }
        m = m.min(v);
    }
    m
}

/// A path's first pixel: L = C.
#[inline(always)]
fn start<const ADD: bool>(c: &[i16], out: &mut [i16], sum: &mut [i16]) -> i16 {
    let nd = c.len();
    let out = &mut out[1..nd + 1];
    let sum = &mut sum[..nd];
    let mut m = i16::MAX;
    for i in 0..nd {
        out[i] = c[i];
        if ADD {
            sum[i] += c[i];
        } else {
            sum[i] = c[i];
        }
        m = m.min(c[i]);
    }
    m
}

/// One row of one pass: its matching cost, then the paths that run left to right and down
/// (they need the row above), then those that run right to left, where winner-take-all reads
/// the finished sums.
#[inline(always)]
fn sweep_row(
    p: &Problem,
    pass: &Pass,
    s: &mut Scratch,
    y: usize,
    prev_row: Option<usize>,
    sum: &mut [i16],
    fresh: bool,
    wta: Option<usize>,
    out: &mut RowOut,
) {
    cost_row(p, y, &mut s.rev_right, &mut s.cache, &mut s.cost);
    forward_paths(p, pass, s, y, prev_row, sum, fresh);
    if pass.rl || wta.is_some() {
        backward_paths(p, pass, s, y, sum, wta, out);
    }
}

/// The left-to-right path and the vertical paths of row `y` into `sum`.
#[inline(always)]
fn forward_paths(
    p: &Problem,
    pass: &Pass,
    s: &mut Scratch,
    y: usize,
    prev_row: Option<usize>,
    sum: &mut [i16],
    fresh: bool,
) {
    let (w, nd) = (p.w, p.nd);
    let dp = nd + 2;
    let grey = &p.left[y * w..(y + 1) * w];
    let grey_prev = prev_row.map(|yp| &p.left[yp * w..(yp + 1) * w]);
    let mut h_min = 0i16;
    for x in 0..w {
        let c = &s.cost[x * nd..(x + 1) * nd];
        let sx = &mut sum[x * nd..(x + 1) * nd];
        // The first path of a fresh row writes the sum instead of adding to a zeroed one.
        let mut first = fresh;
        if pass.lr {
            h_min = if x == 0 {
                if first {
                    start::<false>(c, &mut s.h_cur, sx)
                } else {
                    start::<true>(c, &mut s.h_cur, sx)
                }
            } else {
                let p2 = p.p2_lut[grey[x].abs_diff(grey[x - 1]) as usize];
                if first {
                    step::<false>(c, &s.h_prev, h_min, p.p1, p2, &mut s.h_cur, sx)
                } else {
                    step::<true>(c, &s.h_prev, h_min, p.p1, p2, &mut s.h_cur, sx)
                }
            };
            first = false;
            std::mem::swap(&mut s.h_prev, &mut s.h_cur);
        }
        for (k, &dx) in pass.vert.iter().enumerate() {
            let src = x as isize + dx;
            let cur = &mut s.v_cur[k][x * dp..(x + 1) * dp];
            s.vmin_cur[k][x] = match grey_prev {
                Some(gp) if src >= 0 && (src as usize) < w => {
                    let src = src as usize;
                    let p2 = p.p2_lut[grey[x].abs_diff(gp[src]) as usize];
                    let prev = &s.v_prev[k][src * dp..(src + 1) * dp];
                    if first {
                        step::<false>(c, prev, s.vmin_prev[k][src], p.p1, p2, cur, sx)
                    } else {
                        step::<true>(c, prev, s.vmin_prev[k][src], p.p1, p2, cur, sx)
                    }
                }
                _ => {
                    if first {
                        start::<false>(c, cur, sx)
                    } else {
                        start::<true>(c, cur, sx)
                    }
                }
            };
            first = false;
        }
    }
    for k in 0..pass.vert.len() {
        std::mem::swap(&mut s.v_prev[k], &mut s.v_cur[k]);
        std::mem::swap(&mut s.vmin_prev[k], &mut s.vmin_cur[k]);
    }
}

/// The right-to-left path of row `y` into `sum`, and with `wta` the row's disparities from
/// the finished sums (written to output row `wta`).
#[inline(always)]
fn backward_paths(
    p: &Problem,
    pass: &Pass,
    s: &mut Scratch,
    y: usize,
    sum: &mut [i16],
    wta: Option<usize>,
    out: &mut RowOut,
) {
    let (w, nd) = (p.w, p.nd);
    let grey = &p.left[y * w..(y + 1) * w];
    let row_out = wta.map(|r| (r * w, (r + 1) * w));
    if row_out.is_some() {
        s.disp2.fill(-1);
        s.disp2_cost.fill(i16::MAX);
    }
    let mut h_min = 0i16;
    for x in (0..w).rev() {
        let c = &s.cost[x * nd..(x + 1) * nd];
        let sx = &mut sum[x * nd..(x + 1) * nd];
        if pass.rl {
            h_min = if x == w - 1 {
                start::<true>(c, &mut s.h_cur, sx)
            } else {
                let p2 = p.p2_lut[grey[x].abs_diff(grey[x + 1]) as usize];
                step::<true>(c, &s.h_prev, h_min, p.p1, p2, &mut s.h_cur, sx)
            };
            std::mem::swap(&mut s.h_prev, &mut s.h_cur);
        }
        if let Some((a, _)) = row_out {
            let (d, curv) = select(p, sx, x, &mut s.disp2, &mut s.disp2_cost);
            out.disp[a + x] = d;
            out.curvature[a + x] = curv;
        }
    }
    if let Some((a, b)) = row_out {
        lr_check(p, &mut out.disp[a..b], &s.disp2);
    }
}

/// Winner-take-all over the valid disparities of pixel `x`, the uniqueness test and the
/// sub-pixel fit. Returns (disparity or NaN, curvature of the cost at the minimum).
#[inline(always)]
fn select(
    p: &Problem,
    sx: &[i16],
    x: usize,
    disp2: &mut [i16],
    disp2_cost: &mut [i16],
) -> (f32, f32) {
    let valid = p.nd.min(x + 1);
    let sv = &sx[..valid];
    // Cost in the high half, disparity in the low half: one vectorised min gives both, and
    // ties go to the smaller disparity.
    let mut key = u32::MAX;
    for (d, &v) in sv.iter().enumerate() {
        key = key.min(((v as u32) << 16) | d as u32);
    }
    let best = (key & 0xffff) as usize;
    let min_cost = (key >> 16) as i16;
    let xr = x - best;
    if min_cost < disp2_cost[xr] {
        disp2_cost[xr] = min_cost;
        disp2[xr] = best as i16;
    }
    if p.uniqueness_pct > 0 {
        let lo = sv[..best.saturating_sub(1)]
            .iter()
            .copied()
            .fold(i16::MAX, i16::min);
        let hi = sv
            .get(best + 2..)
            .map_or(i16::MAX, |t| t.iter().copied().fold(i16::MAX, i16::min));
        let second = lo.min(hi) as i32;
        if second * (100 - p.uniqueness_pct) < min_cost as i32 * 100 {
            return (f32::NAN, 0.0);
        }
    }
    if best == 0 || best + 1 >= valid {
        return (best as f32, 0.0);
    }
    let a = sv[best - 1] as f32;
    let b = min_cost as f32;
    let c = sv[best + 1] as f32;
    let curvature = a + c - 2.0 * b;
    let offset = match p.subpixel {
        Subpixel::None => 0.0,
        Subpixel::Parabola => {
            if curvature > 0.0 {
                (a - c) / (2.0 * curvature)
            } else {
                0.0
            }
        }
        Subpixel::Equiangular => {
            let slope = (a - b).max(c - b);
            if slope > 0.0 {
                (a - c) / (2.0 * slope)
            } else {
                0.0
            }
        }
    };
    (best as f32 + offset, curvature)
}

/// OpenCV's disp12MaxDiff test against the right-view winners collected during the row: a left
/// pixel whose right partner prefers another disparity (occlusion, mismatch) is dropped.
#[inline(always)]
fn lr_check(p: &Problem, disp: &mut [f32], disp2: &[i16]) {
    if p.lr_max_diff < 0 {
        return;
    }
    let w = disp.len() as isize;
    for x in 0..disp.len() {
        let d = disp[x];
        if !d.is_finite() {
            continue;
        }
        let fails = |di: isize| {
            let xr = x as isize - di;
            xr >= 0 && xr < w && {
                let d2 = disp2[xr as usize] as isize;
                d2 >= 0 && (d2 - di).abs() > p.lr_max_diff as isize
            }
        };
        if fails(d.floor() as isize) && fails(d.ceil() as isize) {
            disp[x] = f32::NAN;
        }
    }
}
