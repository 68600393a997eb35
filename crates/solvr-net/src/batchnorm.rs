//! Batch normalisation over the active sites of a batch, optionally followed by ReLU.
//!
//! In training mode it is one fused candle `CustomOp3` (x, γ, β) with a hand-written backward:
//! as stock ops it was ~8 tensor passes forward and ~16 backward, each allocating an N×C tensor,
//! and those elementwise passes, not the convolutions, dominated a training step. The stock-op
//! version is kept as the reference the tests compare against.
//!
//! Reductions run over fixed chunks of rows summed in order, so the result does not depend on
//! the thread count.

use crate::conv::{dims2, slice};
use crate::layers::{ParamBuilder, ce};
use candle_core::{CpuStorage, CustomOp3, DType, Layout, Shape, Tensor, Var};
use rayon::prelude::*;
use solvr_core::Result;
use std::sync::{Arc, Mutex};

/// Rows per reduction chunk (fixed: see the module note on determinism).
const CHUNK_ROWS: usize = 1024;

pub struct BatchNorm {
    pub(crate) gamma: Tensor,
    pub(crate) beta: Tensor,
    pub(crate) running_mean: Var,
    pub(crate) running_var: Var,
    momentum: f64,
    eps: f64,
}

impl BatchNorm {
    pub fn new(pb: &mut ParamBuilder, name: &str, c: usize) -> Result<Self> {
        pb.push(name);
        let bn = BatchNorm {
            // Each branch normalises with its own γ/β and statistics, also when the
            // convolutions are shared (`ParamBuilder::share_from`): see `Branches::new`.
            gamma: pb.own_var("weight", &[c], crate::layers::Init::Const(1.0))?,
            beta: pb.own_var("bias", &[c], crate::layers::Init::Const(0.0))?,
            running_mean: pb.stat("running_mean", &[c], 0.0)?,
            running_var: pb.stat("running_var", &[c], 1.0)?,
            momentum: 0.1,
            eps: 1e-5,
        };
        pb.pop();
        Ok(bn)
    }

    /// BN, then ReLU when `relu` is set. Training mode normalises by the batch statistics and
    /// updates the running ones; evaluation mode uses the running statistics.
    pub fn forward_act(&self, x: &Tensor, train: bool, relu: bool) -> Result<Tensor> {
        if !train {
            let mean = self.running_mean.as_tensor().detach().unsqueeze(0);
            let var = self.running_var.as_tensor().detach().unsqueeze(0);
            return mean
                .and_then(|m| self.normalise(x, &m, &var?, relu))
                .map_err(ce);
        }
        let stats = Arc::new(Mutex::new(None));
        let op = BnTrain {
            eps: self.eps,
            relu,
            stats: stats.clone(),
        };
        let x = x.contiguous().map_err(ce)?;
        let y = x.apply_op3(&self.gamma, &self.beta, op).map_err(ce)?;
        let Some(st) = stats.lock().expect("bn stats").clone() else {
            return Err(solvr_core::Error::invalid(
                "batch norm: forward kept no statistics",
            ));
        };
        let m = self.momentum;
        let update = |run: &Var, batch: Vec<f64>| -> candle_core::Result<()> {
            let b = Tensor::from_vec(batch, run.dims(), run.device())?.to_dtype(run.dtype())?;
            run.set(&((run.as_tensor() * (1.0 - m))? + (b * m)?)?)
        };
        update(&self.running_mean, st.mean).map_err(ce)?;
        // The running variance estimates the population's: the batch's unbiased variance.
        let n = x.dim(0).map_err(ce)? as f64;
        let unbiased = n / (n - 1.0).max(1.0);
        update(
            &self.running_var,
            st.var.iter().map(|v| v * unbiased).collect(),
        )
        .map_err(ce)?;
        Ok(y)
    }

    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        self.forward_act(x, train, false)
    }

    /// The same training-mode BN (+ ReLU) with stock candle ops: the tests' reference.
    pub fn forward_reference(&self, x: &Tensor, relu: bool) -> candle_core::Result<Tensor> {
        let mean = x.mean_keepdim(0)?;
        let var = x.broadcast_sub(&mean)?.sqr()?.mean_keepdim(0)?;
        self.normalise(x, &mean, &var, relu)
    }

    /// (x − mean) / √(var + ε) · γ + β, then ReLU when `relu` is set, with stock ops (1×C stats).
    fn normalise(
        &self,
        x: &Tensor,
        mean: &Tensor,
        var: &Tensor,
        relu: bool,
    ) -> candle_core::Result<Tensor> {
        let y = x
            .broadcast_sub(mean)?
            .broadcast_div(&(var + self.eps)?.sqrt()?)?
            .broadcast_mul(&self.gamma)?
            .broadcast_add(&self.beta)?;
        if relu { y.relu() } else { Ok(y) }
    }
}

/// Per-channel mean and biased variance of N rows of C values (f64 sums over fixed chunks).
fn stats_of<T: Copy + Into<f64> + Sync>(x: &[T], n: usize, c: usize) -> (Vec<f64>, Vec<f64>) {
    let sums = chunked_sums(n, c, |r, acc| {
        for (a, &v) in acc.iter_mut().zip(&x[r * c..][..c]) {
            *a += v.into();
        }
    });
    let mean: Vec<f64> = sums.iter().map(|s| s / n.max(1) as f64).collect();
    let sq = chunked_sums(n, c, |r, acc| {
        for ((a, &v), m) in acc.iter_mut().zip(&x[r * c..][..c]).zip(&mean) {
            let d = v.into() - m;
            *a += d * d;
        }
    });
    let var = sq.iter().map(|s| s / n.max(1) as f64).collect();
    (mean, var)
}

/// Σ over rows of `add(row, acc)`, as per-chunk partial sums (in parallel) added in chunk order.
fn chunked_sums(n: usize, c: usize, add: impl Fn(usize, &mut [f64]) + Sync) -> Vec<f64> {
    let partials: Vec<Vec<f64>> = (0..n.div_ceil(CHUNK_ROWS))
        .into_par_iter()
        .map(|ch| {
            let mut acc = vec![0.0; c];
            for r in ch * CHUNK_ROWS..((ch + 1) * CHUNK_ROWS).min(n) {
                add(r, &mut acc);
            }
            acc
        })
        .collect();
    let mut total = vec![0.0; c];
    for p in partials {
        for (t, v) in total.iter_mut().zip(p) {
            *t += v;
        }
    }
    total
}

#[derive(Clone)]
struct Stats {
    mean: Vec<f64>,
    var: Vec<f64>,
}

/// Training-mode BN (+ ReLU): (x N×C, γ C, β C) → N×C. The forward leaves the batch
/// statistics in `stats`, for the running averages and for the backward.
struct BnTrain {
    eps: f64,
    relu: bool,
    stats: Arc<Mutex<Option<Stats>>>,
}

trait Elem: Copy + Send + Sync + Into<f64> + 'static {
    fn from_f64(v: f64) -> Self;
    fn wrap(v: Vec<Self>) -> CpuStorage;
}
impl Elem for f32 {
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    fn wrap(v: Vec<Self>) -> CpuStorage {
        CpuStorage::F32(v)
    }
}
impl Elem for f64 {
    fn from_f64(v: f64) -> Self {
        v
    }
    fn wrap(v: Vec<Self>) -> CpuStorage {
        CpuStorage::F64(v)
    }
}

/// Rows per parallel task of the elementwise passes.
const ROWS_PER_TASK: usize = 64;

fn bn_forward<T: Elem>(
    x: &[T],
    gamma: &[T],
    beta: &[T],
    c: usize,
    st: &Stats,
    eps: f64,
    relu: bool,
) -> Vec<T> {
    // y = x·a + b per channel.
    let a: Vec<f64> = (0..c)
        .map(|j| gamma[j].into() / (st.var[j] + eps).sqrt())
        .collect();
    let b: Vec<f64> = (0..c).map(|j| beta[j].into() - st.mean[j] * a[j]).collect();
    let mut y = vec![T::from_f64(0.0); x.len()];
    y.par_chunks_mut(c * ROWS_PER_TASK)
        .zip(x.par_chunks(c * ROWS_PER_TASK))
        .for_each(|(out, xin)| {
            for (row, xr) in out.chunks_mut(c).zip(xin.chunks(c)) {
                for j in 0..c {
                    let v = xr[j].into() * a[j] + b[j];
                    row[j] = T::from_f64(if relu && v < 0.0 { 0.0 } else { v });
                }
            }
        });
    y
}

impl CustomOp3 for BnTrain {
    fn name(&self) -> &'static str {
        "batch-norm-train"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (n, c) = dims2(l1, "batch norm: input")?;
        if l2.dims() != [c] || l3.dims() != [c] {
            candle_core::bail!("batch norm: γ and β must have {c} entries");
        }
        fn run<T: Elem>(op: &BnTrain, x: &[T], g: &[T], b: &[T], n: usize, c: usize) -> CpuStorage {
            let (mean, var) = stats_of(x, n, c);
            let st = Stats { mean, var };
            let y = bn_forward(x, g, b, c, &st, op.eps, op.relu);
            *op.stats.lock().expect("bn stats") = Some(st);
            T::wrap(y)
        }
        let out = match (s1, s2, s3) {
            (CpuStorage::F32(x), CpuStorage::F32(g), CpuStorage::F32(b)) => run(
                self,
                slice(x, l1, "batch norm: x")?,
                slice(g, l2, "batch norm: γ")?,
                slice(b, l3, "batch norm: β")?,
                n,
                c,
            ),
            (CpuStorage::F64(x), CpuStorage::F64(g), CpuStorage::F64(b)) => run(
                self,
                slice(x, l1, "batch norm: x")?,
                slice(g, l2, "batch norm: γ")?,
                slice(b, l3, "batch norm: β")?,
                n,
                c,
            ),
            _ => candle_core::bail!("batch norm: F32 or F64 inputs of one dtype"),
        };
        Ok((out, Shape::from((n, c))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        _beta: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let Some(st) = self.stats.lock().expect("bn stats").clone() else {
            candle_core::bail!("batch norm: backward before forward");
        };
        let (n, _) = x.dims2()?;
        let op = BnBackward {
            relu: self.relu,
            gamma: gamma.to_dtype(DType::F64)?.to_vec1()?,
            mean: st.mean,
            inv_std: st.var.iter().map(|v| 1.0 / (v + self.eps).sqrt()).collect(),
        };
        // One packed (N + 2)×C result: dx, then dγ, then dβ.
        let packed = x.apply_op3_no_bwd(&grad.contiguous()?, &res.contiguous()?, &op)?;
        Ok((
            Some(packed.narrow(0, 0, n)?),
            Some(packed.get(n)?),
            Some(packed.get(n + 1)?),
        ))
    }
}

/// (x, ∂L/∂y, y) → [∂L/∂x; ∂L/∂γ; ∂L/∂β] as one (N + 2)×C tensor.
struct BnBackward {
    relu: bool,
    gamma: Vec<f64>,
    mean: Vec<f64>,
    inv_std: Vec<f64>,
}

impl BnBackward {
    fn run<T: Elem>(&self, x: &[T], g: &[T], y: &[T], n: usize, c: usize) -> Vec<T> {
        let relu = self.relu;
        // Through the ReLU, the gradient is zero where the output was clamped.
        let geff = |i: usize| -> f64 {
            if relu && y[i].into() <= 0.0 {
                0.0
            } else {
                g[i].into()
            }
        };
        let (mean, inv_std) = (&self.mean, &self.inv_std);
        // dβ = Σ g; dγ = Σ g·x̂; dx = γ/σ · (g − mean(g) − x̂·mean(g·x̂)).
        let sums = chunked_sums(n, 2 * c, |r, acc| {
            for j in 0..c {
                let i = r * c + j;
                let gv = geff(i);
                acc[j] += gv;
                acc[c + j] += gv * (x[i].into() - mean[j]) * inv_std[j];
            }
        });
        let (dbeta, dgamma) = sums.split_at(c);
        let nf = n.max(1) as f64;
        let mut out = vec![T::from_f64(0.0); (n + 2) * c];
        let (dx, tail) = out.split_at_mut(n * c);
        dx.par_chunks_mut(c * ROWS_PER_TASK)
            .enumerate()
            .for_each(|(t, rows)| {
                for (k, row) in rows.chunks_mut(c).enumerate() {
                    let r = t * ROWS_PER_TASK + k;
                    for j in 0..c {
                        let i = r * c + j;
                        let xh = (x[i].into() - mean[j]) * inv_std[j];
                        row[j] = T::from_f64(
                            self.gamma[j]
                                * inv_std[j]
                                * (geff(i) - dbeta[j] / nf - xh * dgamma[j] / nf),
                        );
                    }
                }
            });
        for j in 0..c {
            tail[j] = T::from_f64(dgamma[j]);
            tail[c + j] = T::from_f64(dbeta[j]);
        }
        out
    }
}

impl CustomOp3 for BnBackward {
    fn name(&self) -> &'static str {
        "batch-norm-train-backward"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (n, c) = dims2(l1, "batch norm: input")?;
        if dims2(l2, "batch norm: gradient")? != (n, c)
            || dims2(l3, "batch norm: output")? != (n, c)
        {
            candle_core::bail!("batch norm backward: shapes differ");
        }
        let out = match (s1, s2, s3) {
            (CpuStorage::F32(x), CpuStorage::F32(g), CpuStorage::F32(y)) => f32::wrap(self.run(
                slice(x, l1, "batch norm: x")?,
                slice(g, l2, "batch norm: gradient")?,
                slice(y, l3, "batch norm: output")?,
                n,
                c,
            )),
            (CpuStorage::F64(x), CpuStorage::F64(g), CpuStorage::F64(y)) => f64::wrap(self.run(
                slice(x, l1, "batch norm: x")?,
                slice(g, l2, "batch norm: gradient")?,
                slice(y, l3, "batch norm: output")?,
                n,
                c,
            )),
            _ => candle_core::bail!("batch norm backward: F32 or F64 of one dtype"),
        };
        Ok((out, Shape::from((n + 2, c))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::max_abs_diff;
    use candle_core::Device;
    use candle_nn::VarMap;

    #[test]
    fn fused_matches_stock_ops_forward_and_backward() {
        // 2,500 rows: several reduction chunks and a partial last one.
        let (n, c) = (2500, 5);
        for dtype in [DType::F64, DType::F32] {
            for relu in [false, true] {
                let varmap = VarMap::new();
                let mut pb = ParamBuilder::new(&varmap, 3, dtype);
                let bn = BatchNorm::new(&mut pb, "bn", c).unwrap();
                // Non-trivial γ, β so that their gradients and the ReLU mask matter.
                let gvals: Vec<f64> = (0..c).map(|j| 0.5 + 0.3 * j as f64).collect();
                let bvals: Vec<f64> = (0..c).map(|j| 0.2 * j as f64 - 0.4).collect();
                let vars = varmap.data().lock().unwrap().clone();
                let set = |name: &str, v: &[f64]| {
                    let t = Tensor::from_vec(v.to_vec(), c, &Device::Cpu).unwrap();
                    vars[name].set(&t.to_dtype(dtype).unwrap()).unwrap();
                };
                set("bn.weight", &gvals);
                set("bn.bias", &bvals);
                let xv: Vec<f64> = (0..n * c)
                    .map(|i| ((i as f64 * 0.731).sin() * 3.0) + (i % c) as f64)
                    .collect();
                let x = Var::from_tensor(
                    &Tensor::from_vec(xv, (n, c), &Device::Cpu)
                        .unwrap()
                        .to_dtype(dtype)
                        .unwrap(),
                )
                .unwrap();
                let w = Tensor::from_vec(
                    (0..n * c)
                        .map(|i| (i as f64 * 0.37).cos())
                        .collect::<Vec<_>>(),
                    (n, c),
                    &Device::Cpu,
                )
                .unwrap()
                .to_dtype(dtype)
                .unwrap();
                let fused = bn.forward_act(&x, true, relu).unwrap();
                let reference = bn.forward_reference(&x, relu).unwrap();
                let tol = if dtype == DType::F64 { 1e-9 } else { 1e-4 };
                let d = max_abs_diff(&fused, &reference);
                assert!(d < tol, "{dtype:?} relu {relu}: output differs by {d}");
                let gf = (fused * &w).unwrap().sum_all().unwrap().backward().unwrap();
                let gr = (reference * &w)
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .backward()
                    .unwrap();
                for (name, t) in [("x", x.as_tensor()), ("γ", &bn.gamma), ("β", &bn.beta)] {
                    let d = max_abs_diff(gf.get(t).unwrap(), gr.get(t).unwrap());
                    // Gradients of γ and β are sums over 2,500 rows: scale the f32 tolerance.
                    let tol = if dtype == DType::F64 { 1e-8 } else { 2e-2 };
                    assert!(d < tol, "{dtype:?} relu {relu}: ∂/∂{name} differs by {d}");
                }
            }
        }
    }
}
