//! The fused sparse convolution: a candle `CustomOp2` (features N_in×C_in, weights K×C_in×C_out →
//! N_out×C_out) whose forward and backward are plain Rust loops parallel over rows with rayon,
//! plus the stock-op path (`index_select` → `matmul` → `index_add` per offset) kept as the
//! reference the tests compare against.
//!
//! Why fused: candle's CPU `index_add` copies its whole destination on every call, so the stock
//! path spends most of its time copying (CRATES.md: 148 ms vs 20 ms forward for 20k voxels).
//!
//! The inner loops are axpy rows (`out[o, :] += x[i, ci] · W[k, ci, :]`) that the compiler
//! vectorises; an AVX2 copy of each kernel is selected at run time, so no `-C target-cpu` is
//! needed for it.

use crate::sparse::KernelMap;
use candle_core::{CpuStorage, CustomOp2, DType, Layout, Shape, Tensor};
use rayon::prelude::*;
use std::sync::Arc;

/// The element types the kernels run on (candle storage dtypes F32 and F64).
pub trait Real:
    Copy
    + Send
    + Sync
    + Default
    + PartialEq
    + std::ops::Mul<Output = Self>
    + std::ops::Add<Output = Self>
    + std::ops::AddAssign
    + 'static
{
}
impl Real for f32 {}
impl Real for f64 {}

/// out[o, :] = Σ_{(i, k) ∈ rows(o)} x[i, :] · W[k] with W[k] a cin×cout block.
#[inline(always)]
fn gather_gemm_body<T: Real>(
    x: &[T],
    w: &[T],
    cin: usize,
    cout: usize,
    rows: &crate::sparse::Csr,
    out: &mut [T],
) {
    out.par_chunks_mut(cout)
        .with_min_len(16)
        .enumerate()
        .for_each(|(o, acc)| {
            for &(i, k) in rows.row(o) {
                let xi = &x[i as usize * cin..][..cin];
                let wk = &w[k as usize * cin * cout..][..cin * cout];
                for (ci, &a) in xi.iter().enumerate() {
                    // ReLU outputs and their gradients are mostly zeros: skipping them is free work saved.
                    if a == T::default() {
                        continue;
                    }
                    let wrow = &wk[ci * cout..][..cout];
                    for (d, &wv) in acc.iter_mut().zip(wrow) {
                        *d += a * wv;
                    }
                }
            }
        });
}

/// dW[k] = Σ_{(i, o) under offset k} x[i, :]ᵀ g[o, :]. Work is cut into fixed chunks of pairs
/// (independent of the thread count, so the sum order — and the result — is deterministic).
#[inline(always)]
fn weight_grad_body<T: Real>(
    x: &[T],
    g: &[T],
    cin: usize,
    cout: usize,
    map: &KernelMap,
    dw: &mut [T],
) {
    const CHUNK: usize = 2048;
    let mut tasks = Vec::new();
    for k in 0..map.volume {
        let n = map.by_k.group_len(k);
        let mut s = 0;
        while s < n {
            tasks.push((k, s, (s + CHUNK).min(n)));
            s += CHUNK;
        }
    }
    let partials: Vec<(usize, Vec<T>)> = tasks
        .par_iter()
        .map(|&(k, s, e)| {
            let mut acc = vec![T::default(); cin * cout];
            for &p in &map.by_k.row(k)[s..e] {
                let (i, o) = map.k_pair(p);
                let xi = &x[i as usize * cin..][..cin];
                let go = &g[o as usize * cout..][..cout];
                for (ci, &a) in xi.iter().enumerate() {
                    if a == T::default() {
                        continue;
                    }
                    let row = &mut acc[ci * cout..][..cout];
                    for (d, &gv) in row.iter_mut().zip(go) {
                        *d += a * gv;
                    }
                }
            }
            (k, acc)
        })
        .collect();
    for (k, acc) in partials {
        for (d, v) in dw[k * cin * cout..][..cin * cout].iter_mut().zip(acc) {
            *d += v;
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn gather_gemm_avx2<T: Real>(
    x: &[T],
    w: &[T],
    cin: usize,
    cout: usize,
    rows: &crate::sparse::Csr,
    out: &mut [T],
) {
    gather_gemm_body(x, w, cin, cout, rows, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn weight_grad_avx2<T: Real>(
    x: &[T],
    g: &[T],
    cin: usize,
    cout: usize,
    map: &KernelMap,
    dw: &mut [T],
) {
    weight_grad_body(x, g, cin, cout, map, dw)
}

fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

fn gather_gemm<T: Real>(
    x: &[T],
    w: &[T],
    cin: usize,
    cout: usize,
    rows: &crate::sparse::Csr,
    out: &mut [T],
) {
    if cout == 0 {
        return; // nothing to compute, and rows of width 0 cannot be chunked
    }
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: the CPU supports AVX2 (checked just above).
        unsafe { gather_gemm_avx2(x, w, cin, cout, rows, out) };
        return;
    }
    gather_gemm_body(x, w, cin, cout, rows, out)
}

fn weight_grad<T: Real>(x: &[T], g: &[T], cin: usize, cout: usize, map: &KernelMap, dw: &mut [T]) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: the CPU supports AVX2 (checked just above).
        unsafe { weight_grad_avx2(x, g, cin, cout, map, dw) };
        return;
    }
    weight_grad_body(x, g, cin, cout, map, dw)
}

/// The contiguous data of a custom op's input; `what` names the op and the input in the error.
pub(crate) fn slice<'a, T>(v: &'a [T], l: &Layout, what: &str) -> candle_core::Result<&'a [T]> {
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => candle_core::bail!("{what} must be contiguous"),
    }
}

pub(crate) fn dims2(l: &Layout, what: &str) -> candle_core::Result<(usize, usize)> {
    match l.dims() {
        [a, b] => Ok((*a, *b)),
        d => candle_core::bail!("{what} must be 2-D, got {d:?}"),
    }
}

fn dims3(l: &Layout, what: &str) -> candle_core::Result<(usize, usize, usize)> {
    match l.dims() {
        [a, b, c] => Ok((*a, *b, *c)),
        d => candle_core::bail!("sparse conv: {what} must be 3-D, got {d:?}"),
    }
}

/// Forward of the sparse convolution over `map`: (x N_in×C_in, W K×C_in×C_out) → N_out×C_out.
struct SparseConv {
    map: Arc<KernelMap>,
}

impl CustomOp2 for SparseConv {
    fn name(&self) -> &'static str {
        "sparse-conv"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (n_in, cin) = dims2(l1, "sparse conv: features")?;
        let (k, wcin, cout) = dims3(l2, "weights")?;
        let m = &self.map;
        if n_in != m.n_in || k != m.volume || wcin != cin {
            candle_core::bail!(
                "sparse conv: features {n_in}×{cin} and weights {k}×{wcin}×{cout} do not fit a map of {}→{} rows, {} offsets",
                m.n_in,
                m.n_out,
                m.volume
            );
        }
        let shape = Shape::from((m.n_out, cout));
        match (s1, s2) {
            (CpuStorage::F32(x), CpuStorage::F32(w)) => {
                let mut out = vec![0f32; m.n_out * cout];
                let (x, w) = (
                    slice(x, l1, "sparse conv: features")?,
                    slice(w, l2, "sparse conv: weights")?,
                );
                if crate::kernels::available(cin, cout) {
                    crate::kernels::conv_f32(x, w, cin, cout, m, &mut out);
                } else {
                    gather_gemm(x, w, cin, cout, &m.by_out, &mut out);
                }
                Ok((CpuStorage::F32(out), shape))
            }
            (CpuStorage::F64(x), CpuStorage::F64(w)) => {
                let mut out = vec![0f64; m.n_out * cout];
                gather_gemm(
                    slice(x, l1, "sparse conv: features")?,
                    slice(w, l2, "sparse conv: weights")?,
                    cin,
                    cout,
                    &m.by_out,
                    &mut out,
                );
                Ok((CpuStorage::F64(out), shape))
            }
            _ => candle_core::bail!("sparse conv: F32 or F64 features and weights of one dtype"),
        }
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        // The input gradient is the transposed convolution of the output gradient with Wᵀ.
        let wt = w.transpose(1, 2)?.contiguous()?;
        let gx = grad.apply_op2_no_bwd(
            &wt,
            &SparseConv {
                map: self.map.transposed_shared(),
            },
        )?;
        let gw = x.contiguous()?.apply_op2_no_bwd(
            &grad,
            &WeightGrad {
                map: self.map.clone(),
            },
        )?;
        Ok((Some(gx), Some(gw)))
    }
}

/// (x N_in×C_in, g N_out×C_out) → dW K×C_in×C_out.
struct WeightGrad {
    map: Arc<KernelMap>,
}

impl CustomOp2 for WeightGrad {
    fn name(&self) -> &'static str {
        "sparse-conv-weight-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (_, cin) = dims2(l1, "sparse conv: features")?;
        let (_, cout) = dims2(l2, "sparse conv: gradient")?;
        let m = &self.map;
        let shape = Shape::from((m.volume, cin, cout));
        match (s1, s2) {
            (CpuStorage::F32(x), CpuStorage::F32(g)) => {
                let mut dw = vec![0f32; m.volume * cin * cout];
                let (x, g) = (
                    slice(x, l1, "sparse conv: features")?,
                    slice(g, l2, "sparse conv: gradient")?,
                );
                if crate::kernels::available(cin, cout) {
                    crate::kernels::weight_grad_f32(x, g, cin, cout, m, &mut dw);
                } else {
                    weight_grad(x, g, cin, cout, m, &mut dw);
                }
                Ok((CpuStorage::F32(dw), shape))
            }
            (CpuStorage::F64(x), CpuStorage::F64(g)) => {
                let mut dw = vec![0f64; m.volume * cin * cout];
                weight_grad(
                    slice(x, l1, "sparse conv: features")?,
                    slice(g, l2, "sparse conv: gradient")?,
                    cin,
                    cout,
                    m,
                    &mut dw,
                );
                Ok((CpuStorage::F64(dw), shape))
            }
            _ => candle_core::bail!("sparse conv: F32 or F64 of one dtype"),
        }
    }
}

/// The sparse convolution of `x` (N_in×C_in) with `w` (K×C_in×C_out) over `map`, with autograd.
pub fn sparse_conv(x: &Tensor, w: &Tensor, map: &Arc<KernelMap>) -> candle_core::Result<Tensor> {
    let x = x.contiguous()?;
    let w = w.contiguous()?;
    x.apply_op2(&w, SparseConv { map: map.clone() })
}

/// The same convolution with stock candle ops; slow (each `index_add` copies its destination),
/// kept as the independent reference for tests.
pub fn sparse_conv_reference(
    x: &Tensor,
    w: &Tensor,
    map: &KernelMap,
) -> candle_core::Result<Tensor> {
    let (_, _, cout) = w.dims3()?;
    let dev = x.device();
    let mut out = Tensor::zeros((map.n_out, cout), x.dtype(), dev)?;
    for k in 0..map.volume {
        let row = map.by_k.row(k);
        if row.is_empty() {
            continue;
        }
        let (ins, outs): (Vec<u32>, Vec<u32>) = row.iter().map(|&p| map.k_pair(p)).unzip();
        let ins = Tensor::new(ins.as_slice(), dev)?;
        let outs = Tensor::new(outs.as_slice(), dev)?;
        let contrib = x.index_select(&ins, 0)?.matmul(&w.get(k)?)?;
        out = out.index_add(&outs, &contrib, 0)?;
    }
    Ok(out)
}

/// Checks the dtype is one the fused kernels support.
pub fn supported_dtype(d: DType) -> bool {
    matches!(d, DType::F32 | DType::F64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sparse::CoordSet;
    use crate::test_util::max_abs_diff;
    use candle_core::{Device, Var};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_set(n: usize, extent: i32, batches: usize, seed: u64) -> CoordSet {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut coords = Vec::new();
        let mut seen = rustc_hash::FxHashSet::default();
        for b in 0..batches {
            let mut tries = 0;
            while coords
                .iter()
                .filter(|c: &&[i32; 4]| c[0] == b as i32)
                .count()
                < n
                && tries < 10 * n
            {
                tries += 1;
                let c = [
                    b as i32,
                    rng.random_range(-extent..extent),
                    rng.random_range(-extent..extent),
                    rng.random_range(-extent..extent),
                ];
                if seen.insert(c) {
                    coords.push(c);
                }
            }
        }
        CoordSet::new(coords, 1, batches).unwrap()
    }

    fn randn(shape: &[usize], seed: u64, dtype: DType) -> Tensor {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n: usize = shape.iter().product();
        let v: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        Tensor::from_vec(v, shape, &Device::Cpu)
            .unwrap()
            .to_dtype(dtype)
            .unwrap()
    }

    #[test]
    fn fused_matches_stock_ops_forward_and_backward() {
        let set = random_set(300, 5, 2, 1);
        let sub = set.submanifold_map(3).unwrap();
        let (_, down) = set.downsample();
        let up = Arc::new(down.transposed());
        // Channel counts that take the generic loops (5, 7), the register-blocked kernels'
        // 16-column tiles (16, 32) and 8-column tiles (8, 24), with input widths that are and
        // are not multiples of their row blocks (1, 7, 8, 16).
        let shapes = [(7, 5), (7, 16), (8, 24), (1, 8), (16, 32)];
        for (name, map) in [("submanifold", &sub), ("down", &down), ("up", &up)] {
            for dtype in [DType::F32, DType::F64] {
                for (s, &(cin, cout)) in shapes.iter().enumerate() {
                    let seed = 10 * s as u64;
                    let x = Var::from_tensor(&randn(&[map.n_in, cin], seed + 2, dtype)).unwrap();
                    let w = Var::from_tensor(&randn(&[map.volume, cin, cout], seed + 3, dtype))
                        .unwrap();
                    let g = randn(&[map.n_out, cout], seed + 4, dtype);
                    let fused = sparse_conv(&x, &w, map).unwrap();
                    let reference = sparse_conv_reference(&x, &w, map).unwrap();
                    let d = max_abs_diff(&fused, &reference);
                    assert!(
                        d < 1e-4,
                        "{name} {cin}→{cout} {dtype:?}: output differs by {d}"
                    );
                    let gf = (fused * &g).unwrap().sum_all().unwrap().backward().unwrap();
                    let gr = (reference * &g)
                        .unwrap()
                        .sum_all()
                        .unwrap()
                        .backward()
                        .unwrap();
                    for v in [&x, &w] {
                        let d = max_abs_diff(gf.get(v).unwrap(), gr.get(v).unwrap());
                        assert!(
                            d < 1e-4,
                            "{name} {cin}→{cout} {dtype:?}: gradient differs by {d}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn gradient_matches_finite_differences_f64() {
        let set = random_set(40, 3, 1, 5);
        let (coarse, down) = set.downsample();
        for (map, n_out) in [
            (set.submanifold_map(3).unwrap(), set.len()),
            (down.clone(), coarse.len()),
            (Arc::new(down.transposed()), set.len()),
        ] {
            let n_in = map.n_in;
            let x = Var::from_tensor(&randn(&[n_in, 3], 6, DType::F64)).unwrap();
            let w = Var::from_tensor(&randn(&[map.volume, 3, 2], 7, DType::F64)).unwrap();
            let g = randn(&[n_out, 2], 8, DType::F64);
            let loss = |x: &Tensor, w: &Tensor| -> f64 {
                (sparse_conv(x, w, &map).unwrap() * &g)
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .to_scalar::<f64>()
                    .unwrap()
            };
            let grads = (sparse_conv(&x, &w, &map).unwrap() * &g)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            for (v, other, is_x) in [(&x, &w, true), (&w, &x, false)] {
                let analytic: Vec<f64> = grads
                    .get(v)
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1()
                    .unwrap();
                let base: Vec<f64> = v.flatten_all().unwrap().to_vec1().unwrap();
                let eps = 1e-6;
                for j in (0..base.len()).step_by(3) {
                    let mut p = base.clone();
                    p[j] += eps;
                    let tp = Tensor::from_vec(p.clone(), v.shape(), &Device::Cpu).unwrap();
                    p[j] -= 2.0 * eps;
                    let tm = Tensor::from_vec(p, v.shape(), &Device::Cpu).unwrap();
                    let (lp, lm) = if is_x {
                        (loss(&tp, other), loss(&tm, other))
                    } else {
                        (loss(other, &tp), loss(other, &tm))
                    };
                    let numeric = (lp - lm) / (2.0 * eps);
                    assert!(
                        (numeric - analytic[j]).abs() < 1e-6,
                        "element {j}: numeric {numeric} vs analytic {}",
                        analytic[j]
                    );
                }
            }
        }
    }

    /// Submanifold convolution equals a dense 3-D convolution (zero padding, inactive sites
    /// zero) evaluated at the active sites.
    #[test]
    fn matches_dense_convolution_on_a_small_grid() {
        let size = 6i32;
        let set = random_set(60, size / 2, 1, 9);
        let cin = 2;
        let cout = 3;
        for k in [3u32, 5] {
            let map = set.submanifold_map(k).unwrap();
            let vol = (k * k * k) as usize;
            let x = randn(&[set.len(), cin], 10, DType::F64);
            let w = randn(&[vol, cin, cout], 11, DType::F64);
            let out: Vec<Vec<f64>> = sparse_conv(&x, &w, &map).unwrap().to_vec2().unwrap();
            // Dense grid.
            let xs: Vec<Vec<f64>> = x.to_vec2().unwrap();
            let ws: Vec<Vec<Vec<f64>>> = w.to_vec3().unwrap();
            let n = size as usize;
            let mut grid = vec![[0f64; 2]; n * n * n];
            let idx = |a: i32, b: i32, c: i32| -> Option<usize> {
                let (a, b, c) = (a + size / 2, b + size / 2, c + size / 2);
                ((0..size).contains(&a) && (0..size).contains(&b) && (0..size).contains(&c))
                    .then(|| ((a * size + b) * size + c) as usize)
            };
            for (r, c) in set.coords.iter().enumerate() {
                grid[idx(c[1], c[2], c[3]).unwrap()] = [xs[r][0], xs[r][1]];
            }
            let h = (k as i32 - 1) / 2;
            for (r, c) in set.coords.iter().enumerate() {
                let mut acc = vec![0f64; cout];
                let mut kk = 0;
                for da in -h..=h {
                    for db in -h..=h {
                        for dc in -h..=h {
                            if let Some(g) = idx(c[1] + da, c[2] + db, c[3] + dc) {
                                for ci in 0..cin {
                                    for co in 0..cout {
                                        acc[co] += grid[g][ci] * ws[kk][ci][co];
                                    }
                                }
                            }
                            kk += 1;
                        }
                    }
                }
                for co in 0..cout {
                    assert!((acc[co] - out[r][co]).abs() < 1e-12, "row {r} k{k}");
                }
            }
        }
    }
}
