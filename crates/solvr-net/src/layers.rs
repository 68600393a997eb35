//! Network layers on sparse tensors. The sparse convolutions go through the fused op of
//! [`crate::conv`]; everything else is stock candle ops, so autograd covers it.

use crate::conv::sparse_conv;
use crate::sparse::{CoordSet, SparseTensor};
use candle_core::{D, DType, Device, Tensor, Var};
use candle_nn::VarMap;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use solvr_core::{Error, Result};
use std::sync::Arc;

pub(crate) fn ce(e: candle_core::Error) -> Error {
    Error::invalid(format!("network: {e}"))
}

/// Creates the named variables of a model in a [`VarMap`] from a seeded generator (candle's own
/// `randn` is not reproducible across runs).
pub struct ParamBuilder<'a> {
    pub varmap: &'a VarMap,
    rng: ChaCha8Rng,
    prefix: Vec<String>,
    /// While set, [`ParamBuilder::var`] hands out the variable of the same name under this
    /// top-level prefix instead of creating one; [`ParamBuilder::own_var`] still creates.
    share_from: Option<String>,
    pub dtype: DType,
    pub device: Device,
}

pub enum Init {
    /// Uniform in ±√(6 / fan_in): He initialisation for ReLU networks.
    He(usize),
    Const(f64),
}

impl<'a> ParamBuilder<'a> {
    pub fn new(varmap: &'a VarMap, seed: u64, dtype: DType) -> Self {
        ParamBuilder {
            varmap,
            rng: ChaCha8Rng::seed_from_u64(seed),
            prefix: Vec::new(),
            share_from: None,
            dtype,
            device: Device::Cpu,
        }
    }

    pub fn push(&mut self, p: impl Into<String>) {
        self.prefix.push(p.into());
    }

    pub fn pop(&mut self) {
        self.prefix.pop();
    }

    /// From now on, [`ParamBuilder::var`] reuses the variables already created under the
    /// top-level prefix `from` (the same path below it); `None` ends the sharing. Normalisation
    /// layers call [`ParamBuilder::own_var`], so two branches can share their convolutions while
    /// each keeps its own normalisation.
    pub fn share_from(&mut self, from: Option<&str>) {
        self.share_from = from.map(str::to_string);
    }

    fn full_name(&self, name: &str) -> String {
        let mut full = self.prefix.join(".");
        if !full.is_empty() {
            full.push('.');
        }
        full.push_str(name);
        full
    }

    /// A weight: created, or while sharing ([`ParamBuilder::share_from`]) the shared one.
    pub fn var(&mut self, name: &str, shape: &[usize], init: Init) -> Result<Tensor> {
        let Some(from) = self.share_from.clone() else {
            return self.own_var(name, shape, init);
        };
        let mut path = self.prefix.clone();
        if let Some(top) = path.first_mut() {
            *top = from;
        }
        path.push(name.to_string());
        let full = path.join(".");
        let data = self.varmap.data().lock().expect("varmap lock");
        let var = data
            .get(&full)
            .ok_or_else(|| Error::invalid(format!("shared parameter {full} does not exist")))?;
        if var.dims() != shape {
            return Err(Error::invalid(format!(
                "shared parameter {full} has shape {:?}, wanted {shape:?}",
                var.dims()
            )));
        }
        Ok(var.as_tensor().clone())
    }

    /// A variable of this builder's own prefix, never shared.
    pub fn own_var(&mut self, name: &str, shape: &[usize], init: Init) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        let data: Vec<f64> = match init {
            Init::He(fan_in) => {
                let bound = (6.0 / fan_in.max(1) as f64).sqrt();
                (0..n)
                    .map(|_| self.rng.random_range(-bound..bound))
                    .collect()
            }
            Init::Const(v) => vec![v; n],
        };
        let t = Tensor::from_vec(data, shape, &self.device)
            .and_then(|t| t.to_dtype(self.dtype))
            .map_err(ce)?;
        let var = Var::from_tensor(&t).map_err(ce)?;
        let full = self.full_name(name);
        let tensor = var.as_tensor().clone();
        let mut data = self.varmap.data().lock().expect("varmap lock");
        if data.insert(full.clone(), var).is_some() {
            return Err(Error::invalid(format!("parameter {full} defined twice")));
        }
        Ok(tensor)
    }

    /// A running statistic: a variable (so it is saved) that the optimiser never sees a
    /// gradient for.
    pub fn stat(&mut self, name: &str, shape: &[usize], v: f64) -> Result<Var> {
        self.own_var(name, shape, Init::Const(v))?;
        let full = self.full_name(name);
        Ok(self.varmap.data().lock().expect("varmap lock")[&full].clone())
    }
}

pub use crate::batchnorm::BatchNorm;

/// Per-cloud mean over active sites: N×C → B×C.
pub fn segment_mean(x: &Tensor, coords: &CoordSet) -> candle_core::Result<Tensor> {
    let (_, c) = x.dims2()?;
    let b = coords.batch_size();
    let idx = Tensor::new(coords.batch_index().as_slice(), x.device())?;
    let sums = Tensor::zeros((b, c), x.dtype(), x.device())?.index_add(&idx, x, 0)?;
    let counts: Vec<f64> = coords
        .batch_ranges
        .iter()
        .map(|r| 1.0 / r.len().max(1) as f64)
        .collect();
    let inv = Tensor::from_vec(counts, (b, 1), x.device())?.to_dtype(x.dtype())?;
    sums.broadcast_mul(&inv)
}

/// Broadcasts a per-cloud B×C tensor back to the N active sites.
pub fn per_site(v: &Tensor, coords: &CoordSet) -> candle_core::Result<Tensor> {
    let idx = Tensor::new(coords.batch_index().as_slice(), v.device())?;
    v.index_select(&idx, 0)
}

pub fn sigmoid(x: &Tensor) -> candle_core::Result<Tensor> {
    (x.neg()?.exp()? + 1.0)?.recip()
}

/// ln(1 + eˣ), written to stay finite for large |x|.
pub fn softplus(x: &Tensor) -> candle_core::Result<Tensor> {
    x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?
}

/// ECA kernel size: t = ⌊(log₂C + 1)/2⌋, made odd.
pub fn eca_kernel(c: usize) -> usize {
    let t = (((c as f64).log2() + 1.0) / 2.0).floor() as usize;
    if t % 2 == 1 { t } else { t + 1 }
}

/// Efficient channel attention: per-cloud channel means → 1-D conv across channels → sigmoid.
pub struct Eca {
    w: Tensor,
    k: usize,
}

impl Eca {
    pub fn new(pb: &mut ParamBuilder, name: &str, c: usize) -> Result<Self> {
        let k = eca_kernel(c);
        pb.push(name);
        let w = pb.var("weight", &[k], Init::He(k))?;
        pb.pop();
        Ok(Eca { w, k })
    }

    pub fn forward(&self, x: &SparseTensor) -> Result<Tensor> {
        eca(&x.feats, &self.w, self.k, &x.coords).map_err(ce)
    }
}

pub fn eca(x: &Tensor, w: &Tensor, k: usize, coords: &CoordSet) -> candle_core::Result<Tensor> {
    let (_, c) = x.dims2()?;
    let mean = segment_mean(x, coords)?;
    let h = (k - 1) / 2;
    let padded = mean.pad_with_zeros(1, h, h)?;
    let mut y = padded.narrow(1, 0, c)?.broadcast_mul(&w.narrow(0, 0, 1)?)?;
    for j in 1..k {
        y = (y + padded.narrow(1, j, c)?.broadcast_mul(&w.narrow(0, j, 1)?)?)?;
    }
    x * per_site(&sigmoid(&y)?, coords)?
}

/// Generalised-mean pooling per cloud with a learnable exponent p: (mean xᵖ)^(1/p).
pub fn gem(x: &Tensor, p: &Tensor, eps: f64, coords: &CoordSet) -> candle_core::Result<Tensor> {
    let xp = x.maximum(eps)?.log()?.broadcast_mul(p)?.exp()?;
    segment_mean(&xp, coords)?.log()?.broadcast_div(p)?.exp()
}

/// GeM over arbitrary segments of the sites (`segment[i]` < `n`): N×C → n×C. An empty
/// segment pools to ~0 rather than to a NaN gradient.
pub fn gem_segments(
    x: &Tensor,
    p: &Tensor,
    eps: f64,
    segment: &[u32],
    n: usize,
) -> candle_core::Result<Tensor> {
    let (_, c) = x.dims2()?;
    let mut counts = vec![0.0f64; n];
    for &s in segment {
        counts[s as usize] += 1.0;
    }
    let inv: Vec<f64> = counts.iter().map(|&k| 1.0 / k.max(1.0)).collect();
    let inv = Tensor::from_vec(inv, (n, 1), x.device())?.to_dtype(x.dtype())?;
    let idx = Tensor::new(segment, x.device())?;
    let xp = x.maximum(eps)?.log()?.broadcast_mul(p)?.exp()?;
    let sums = Tensor::zeros((n, c), x.dtype(), x.device())?.index_add(&idx, &xp, 0)?;
    let floor = eps.powf(4.0).max(1e-30);
    sums.broadcast_mul(&inv)?
        .maximum(floor)?
        .log()?
        .broadcast_div(p)?
        .exp()
}

/// A fully connected layer with bias.
pub struct Linear {
    w: Tensor,
    b: Tensor,
}

impl Linear {
    pub fn new(pb: &mut ParamBuilder, name: &str, cin: usize, cout: usize) -> Result<Self> {
        pb.push(name);
        let l = Linear {
            w: pb.var("weight", &[cin, cout], Init::He(cin))?,
            b: pb.var("bias", &[cout], Init::Const(0.0))?,
        };
        pb.pop();
        Ok(l)
    }

    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        x.matmul(&self.w)?.broadcast_add(&self.b)
    }
}

/// Linear → ReLU → Linear.
pub struct Mlp {
    a: Linear,
    b: Linear,
}

impl Mlp {
    pub fn new(pb: &mut ParamBuilder, name: &str, dims: [usize; 3]) -> Result<Self> {
        pb.push(name);
        let m = Mlp {
            a: Linear::new(pb, "0", dims[0], dims[1])?,
            b: Linear::new(pb, "1", dims[1], dims[2])?,
        };
        pb.pop();
        Ok(m)
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.a
            .forward(x)
            .and_then(|h| h.relu())
            .and_then(|h| self.b.forward(&h))
            .map_err(ce)
    }
}

/// The kinds of sparse convolution the model uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvKind {
    /// Submanifold, stride 1, odd kernel size.
    Sub(u32),
    /// Kernel 2, stride 2, onto the coarser coordinates it creates.
    Down,
    /// Kernel 3, stride 2, onto the same coarser coordinates (overlapping windows).
    Down3,
    /// Transposed kernel 2, stride 2, onto an existing finer coordinate set.
    Up,
    /// 1×1: a per-site matrix product.
    Pointwise,
}

/// A sparse convolution without bias; weights K×C_in×C_out (C_in×C_out for 1×1).
pub struct SparseConv {
    w: Tensor,
    kind: ConvKind,
}

impl SparseConv {
    pub fn new(
        pb: &mut ParamBuilder,
        name: &str,
        kind: ConvKind,
        cin: usize,
        cout: usize,
    ) -> Result<Self> {
        let vol = match kind {
            ConvKind::Sub(k) => (k * k * k) as usize,
            ConvKind::Down | ConvKind::Up => 8,
            ConvKind::Down3 => 27,
            ConvKind::Pointwise => 1,
        };
        pb.push(name);
        let w = if kind == ConvKind::Pointwise {
            pb.var("kernel", &[cin, cout], Init::He(cin))?
        } else if kind == ConvKind::Up {
            // Each fine site receives exactly one (offset, coarse site) pair: its fan-in is cin.
            pb.var("kernel", &[vol, cin, cout], Init::He(cin))?
        } else {
            pb.var("kernel", &[vol, cin, cout], Init::He(cin * vol))?
        };
        pb.pop();
        Ok(SparseConv { w, kind })
    }

    /// Applies the convolution; `Up` needs the finer target set.
    pub fn forward(
        &self,
        x: &SparseTensor,
        target: Option<&Arc<CoordSet>>,
    ) -> Result<SparseTensor> {
        match self.kind {
            ConvKind::Pointwise => Ok(x.with_feats(x.feats.matmul(&self.w).map_err(ce)?)),
            ConvKind::Sub(k) => {
                let map = x.coords.submanifold_map(k)?;
                Ok(x.with_feats(sparse_conv(&x.feats, &self.w, &map).map_err(ce)?))
            }
            ConvKind::Down => {
                let (coarse, map) = x.coords.downsample();
                let f = sparse_conv(&x.feats, &self.w, &map).map_err(ce)?;
                SparseTensor::new(coarse, f)
            }
            ConvKind::Down3 => {
                let (coarse, map) = x.coords.downsample3();
                let f = sparse_conv(&x.feats, &self.w, &map).map_err(ce)?;
                SparseTensor::new(coarse, f)
            }
            ConvKind::Up => {
                let fine = target
                    .ok_or_else(|| Error::invalid("transposed convolution needs a target set"))?;
                let (coarse, map) = fine.downsample();
                if !Arc::ptr_eq(&coarse, &x.coords) {
                    return Err(Error::invalid(
                        "transposed convolution: the input is not the coarser set of the target",
                    ));
                }
                let map = map.transposed_shared();
                SparseTensor::new(
                    fine.clone(),
                    sparse_conv(&x.feats, &self.w, &map).map_err(ce)?,
                )
            }
        }
    }
}

/// conv 3³ → BN → ReLU → conv 3³ → BN → ECA → + shortcut → ReLU; the shortcut is a 1×1 conv
/// with BN when the channel count changes.
pub struct ResBlock {
    conv1: SparseConv,
    bn1: BatchNorm,
    conv2: SparseConv,
    bn2: BatchNorm,
    eca: Eca,
    shortcut: Option<(SparseConv, BatchNorm)>,
}

impl ResBlock {
    pub fn new(pb: &mut ParamBuilder, name: &str, cin: usize, cout: usize) -> Result<Self> {
        pb.push(name);
        let b = ResBlock {
            conv1: SparseConv::new(pb, "conv1", ConvKind::Sub(3), cin, cout)?,
            bn1: BatchNorm::new(pb, "bn1", cout)?,
            conv2: SparseConv::new(pb, "conv2", ConvKind::Sub(3), cout, cout)?,
            bn2: BatchNorm::new(pb, "bn2", cout)?,
            eca: Eca::new(pb, "eca", cout)?,
            shortcut: if cin != cout {
                Some((
                    SparseConv::new(pb, "shortcut", ConvKind::Pointwise, cin, cout)?,
                    BatchNorm::new(pb, "shortcut_bn", cout)?,
                ))
            } else {
                None
            },
        };
        pb.pop();
        Ok(b)
    }

    pub fn forward(&self, x: &SparseTensor, train: bool) -> Result<SparseTensor> {
        let h = self.conv1.forward(x, None)?;
        let h = h.with_feats(self.bn1.forward_act(&h.feats, train, true)?);
        let h = self.conv2.forward(&h, None)?;
        let h = h.with_feats(self.bn2.forward(&h.feats, train)?);
        let h = self.eca.forward(&h)?;
        let s = match &self.shortcut {
            Some((conv, bn)) => bn.forward(&conv.forward(x, None)?.feats, train)?,
            None => x.feats.clone(),
        };
        Ok(x.with_feats((h + s).and_then(|t| t.relu()).map_err(ce)?))
    }
}

/// Sum of squares of the last dimension, kept: for L2 normalisation.
pub fn l2_normalise(x: &Tensor) -> candle_core::Result<Tensor> {
    let n = x.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?.maximum(1e-12)?;
    x.broadcast_div(&n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sparse::CoordSet;

    fn rand_vec(n: usize, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    /// Central finite differences of `Σ f(x) ⊙ G` against autograd, every element, in f64.
    fn check_grad(
        shape: &[usize],
        seed: u64,
        shift: f64,
        f: &dyn Fn(&Tensor) -> candle_core::Result<Tensor>,
    ) {
        let n: usize = shape.iter().product();
        let base: Vec<f64> = rand_vec(n, seed).into_iter().map(|v| v + shift).collect();
        let x = Var::from_vec(base.clone(), shape, &Device::Cpu).unwrap();
        let y = f(&x).unwrap();
        let g =
            Tensor::from_vec(rand_vec(y.elem_count(), seed + 1), y.shape(), &Device::Cpu).unwrap();
        let loss = |t: &Tensor| -> f64 {
            (f(t).unwrap() * &g)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar()
                .unwrap()
        };
        let grads = (y * &g).unwrap().sum_all().unwrap().backward().unwrap();
        let analytic: Vec<f64> = grads
            .get(&x)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let eps = 1e-6;
        for j in 0..n {
            let mut p = base.clone();
            p[j] += eps;
            let lp = loss(&Tensor::from_vec(p.clone(), shape, &Device::Cpu).unwrap());
            p[j] -= 2.0 * eps;
            let lm = loss(&Tensor::from_vec(p, shape, &Device::Cpu).unwrap());
            let numeric = (lp - lm) / (2.0 * eps);
            let tol = 1e-6 * (1.0 + numeric.abs());
            assert!(
                (numeric - analytic[j]).abs() < tol,
                "element {j}: numeric {numeric}, analytic {}",
                analytic[j]
            );
        }
    }

    fn two_clouds() -> CoordSet {
        let coords = vec![
            [0, 0, 0, 0],
            [0, 1, 0, 0],
            [0, 0, 2, 1],
            [1, 0, 0, 0],
            [1, 3, 3, 3],
        ];
        CoordSet::new(coords, 1, 2).unwrap()
    }

    #[test]
    fn eca_kernel_sizes_follow_the_spec() {
        assert_eq!(eca_kernel(32), 3);
        assert_eq!(eca_kernel(64), 3);
        assert_eq!(eca_kernel(128), 5);
    }

    #[test]
    fn batch_norm_gradient_and_statistics() {
        let varmap = VarMap::new();
        let mut pb = ParamBuilder::new(&varmap, 1, DType::F64);
        let bn = BatchNorm::new(&mut pb, "bn", 3).unwrap();
        check_grad(&[5, 3], 2, 0.0, &|x| {
            bn.forward(x, true)
                .map_err(|e| candle_core::Error::Msg(e.to_string()))
        });
        let x = Tensor::from_vec(rand_vec(15, 3), (5, 3), &Device::Cpu).unwrap();
        let y = bn.forward(&x, true).unwrap();
        let mean: Vec<f64> = y.mean(0).unwrap().to_vec1().unwrap();
        assert!(mean.iter().all(|m| m.abs() < 1e-9), "{mean:?}");
        let rm: Vec<f64> = bn.running_mean.as_tensor().to_vec1().unwrap();
        assert!(rm.iter().any(|v| v.abs() > 1e-6), "running mean updated");
    }

    #[test]
    fn eca_gem_softplus_normalise_gradients() {
        let set = two_clouds();
        let varmap = VarMap::new();
        let mut pb = ParamBuilder::new(&varmap, 1, DType::F64);
        let eca_layer = Eca::new(&mut pb, "eca", 4).unwrap();
        check_grad(&[5, 4], 4, 0.0, &|x| {
            eca(x, &eca_layer.w, eca_layer.k, &set)
        });
        check_grad(&[3], 5, 0.0, &|w| {
            let x = Tensor::from_vec(rand_vec(20, 6), (5, 4), &Device::Cpu)?;
            eca(&x, w, 3, &set)
        });
        let p = Tensor::new(&[3.0f64], &Device::Cpu).unwrap();
        // GeM sees positive features (after the MLP they may be negative: clamped at ε).
        check_grad(&[5, 4], 7, 1.5, &|x| gem(x, &p, 1e-6, &set));
        check_grad(&[1], 8, 3.0, &|p| {
            let x = (Tensor::from_vec(rand_vec(20, 9), (5, 4), &Device::Cpu)? + 1.5)?;
            gem(&x, p, 1e-6, &set)
        });
        check_grad(&[4, 3], 10, 0.0, &|x| softplus(&(x * 5.0)?));
        check_grad(&[4, 3], 11, 0.0, &l2_normalise);
        check_grad(&[4, 3], 12, 0.0, &|x| {
            segment_mean(
                x,
                &CoordSet::new(
                    vec![[0, 0, 0, 0], [0, 1, 0, 0], [1, 0, 0, 0], [1, 0, 0, 1]],
                    1,
                    2,
                )
                .unwrap(),
            )
        });
    }

    #[test]
    fn gem_of_constant_features_is_the_constant() {
        let set = two_clouds();
        let x = Tensor::full(2.5f64, (5, 4), &Device::Cpu).unwrap();
        let p = Tensor::new(&[3.0f64], &Device::Cpu).unwrap();
        let g: Vec<Vec<f64>> = gem(&x, &p, 1e-6, &set).unwrap().to_vec2().unwrap();
        assert_eq!(g.len(), 2);
        assert!(g.iter().flatten().all(|v| (v - 2.5).abs() < 1e-12));
    }

    /// Per-cloud segments reproduce `gem`; an empty segment pools to ~0 and the gradient stays
    /// finite and exact for the others.
    #[test]
    fn gem_over_segments_matches_gem_and_survives_empty_segments() {
        let set = two_clouds();
        let p = Tensor::new(&[3.0f64], &Device::Cpu).unwrap();
        let x = Tensor::from_vec(rand_vec(20, 11), (5, 4), &Device::Cpu)
            .unwrap()
            .abs()
            .unwrap();
        let per_cloud: Vec<u32> = set.batch_index();
        let a: Vec<Vec<f64>> = gem(&x, &p, 1e-6, &set).unwrap().to_vec2().unwrap();
        let b: Vec<Vec<f64>> = gem_segments(&x, &p, 1e-6, &per_cloud, 2)
            .unwrap()
            .to_vec2()
            .unwrap();
        for (u, v) in a.iter().flatten().zip(b.iter().flatten()) {
            assert!((u - v).abs() < 1e-9, "{u} vs {v}");
        }
        // Segments 1 and 3 are empty.
        let seg = [0u32, 0, 2, 2, 2];
        let e: Vec<Vec<f64>> = gem_segments(&x, &p, 1e-6, &seg, 4)
            .unwrap()
            .to_vec2()
            .unwrap();
        assert!(e[1].iter().chain(&e[3]).all(|v| v.abs() < 1e-6), "{e:?}");
        check_grad(&[5, 4], 12, 1.5, &|x| gem_segments(x, &p, 1e-6, &seg, 4));
    }

    #[test]
    fn kernel3_downsampling_gradient_and_coarse_set() {
        let fine = Arc::new(two_clouds());
        let varmap = VarMap::new();
        let mut pb = ParamBuilder::new(&varmap, 1, DType::F64);
        let down = SparseConv::new(&mut pb, "down", ConvKind::Down3, 2, 3).unwrap();
        let fine2 = fine.clone();
        let x = Tensor::ones((5, 2), DType::F64, &Device::Cpu).unwrap();
        let c = down
            .forward(&SparseTensor::new(fine.clone(), x).unwrap(), None)
            .unwrap();
        // The same coarse set as kernel 2, so the FPN's transposed convs still apply.
        assert!(Arc::ptr_eq(&c.coords, &fine.downsample().0));
        check_grad(&[5, 2], 11, 0.0, &|t| {
            let x = SparseTensor::new(fine2.clone(), t.clone()).unwrap();
            Ok(down.forward(&x, None).unwrap().feats)
        });
    }

    #[test]
    fn transposed_conv_lands_on_the_finer_set() {
        let fine = Arc::new(two_clouds());
        let varmap = VarMap::new();
        let mut pb = ParamBuilder::new(&varmap, 1, DType::F64);
        let down = SparseConv::new(&mut pb, "down", ConvKind::Down, 2, 3).unwrap();
        let up = SparseConv::new(&mut pb, "up", ConvKind::Up, 3, 2).unwrap();
        let x = SparseTensor::new(
            fine.clone(),
            Tensor::ones((5, 2), DType::F64, &Device::Cpu).unwrap(),
        )
        .unwrap();
        let c = down.forward(&x, None).unwrap();
        assert_eq!(c.coords.stride, 2);
        let f = up.forward(&c, Some(&fine)).unwrap();
        assert!(Arc::ptr_eq(&f.coords, &fine));
        assert_eq!(f.feats.dims(), &[5, 2]);
        // Each fine site receives exactly one pair: from its parent.
        let (_, map) = fine.downsample();
        let t = map.transposed();
        assert!((0..t.n_out).all(|o| t.by_out.group_len(o) == 1));
        // A tensor on an unrelated set is refused.
        let other = Arc::new(two_clouds());
        assert!(up.forward(&c, Some(&other)).is_err());
    }
}
