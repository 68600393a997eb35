//! The EgoNN-style network of docs/DESIGN.md, stage 3: a sparse residual backbone of 8 levels, an FPN global
//! head (GeM-pooled 256-d descriptor) and an FPN local head (one keypoint per stride-8 cell with
//! a 128-d descriptor and an uncertainty σ). Two branches of this design, separate weights.

use crate::layers::{
    BatchNorm, ConvKind, Linear, Mlp, ParamBuilder, ResBlock, SparseConv, ce, gem, gem_segments,
    l2_normalise, softplus,
};
use crate::quant::Quantisation;
use crate::sparse::{Coord, CoordSet, SparseTensor};
use crate::{BatchOutput, Branch};
use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};
use solvr_core::{Error, PointCloud, Result, invalid};
use std::sync::Arc;

/// The network's hyper-parameters. `paper()` is docs/DESIGN.md, stage 3 exactly; `small()` keeps the structure
/// with fewer channels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ModelConfig {
    pub name: String,
    /// Output channels of backbone levels 0..L (tensor stride 2^level).
    pub channels: Vec<usize>,
    /// Kernel size of the level-0 convolution.
    pub conv0_kernel: u32,
    /// Kernel size of the stride-2 downsampling convolutions: 2 (docs/DESIGN.md, stage 3) or 3, whose windows
    /// overlap and so alias less when the input's cylindrical grid shifts in phase.
    pub down_kernel: u32,
    /// Backbone levels feeding the global head, lowest first (its output is at the lowest).
    pub global_levels: [usize; 2],
    pub global_channels: usize,
    pub global_hidden: usize,
    pub global_dim: usize,
    pub gem_p: f64,
    pub gem_eps: f64,
    /// Pool the global head per ring of the scene (equal-width bands of horizontal range out
    /// to the quantisation radius) instead of over the whole cloud, then project the rings'
    /// concatenated features to `global_dim`. The descriptor stays invariant to yaw (a ring
    /// pools over azimuth) but keeps how far from the sensor each kind of structure is, as
    /// ScanContext's ring key does. 0: one GeM over the cloud, EgoNN's head.
    pub global_rings: usize,
    /// Batch-normalise the pooled global descriptor. Off: it makes a cloud's descriptor depend
    /// on the rest of its batch in training (and so breaks a descriptor memory), and on the
    /// other modality's statistics at inference. Kept only so that old configurations parse.
    pub global_bn: bool,
    /// L2-normalise the global descriptor (a per-cloud normalisation, so a cloud's descriptor
    /// never depends on its batch); what the contrastive global loss expects.
    pub global_l2: bool,
    /// One set of convolution and MLP weights for both branches (submap and LiDAR) instead of
    /// two. Each branch keeps its own batch normalisation (γ, β and running statistics) either
    /// way: the modalities' feature statistics differ.
    pub shared_branches: bool,
    /// Backbone levels feeding the local head; keypoints live at the lowest.
    pub local_levels: [usize; 2],
    pub local_channels: usize,
    pub desc_hidden: usize,
    pub desc_dim: usize,
    pub keypoint_hidden: usize,
    pub sigma_hidden: usize,
    /// Keypoints kept by `describe` (smallest σ first).
    pub num_keypoints: usize,
    pub quant: Quantisation,
    /// How the clouds the network was trained on were made; every command that feeds the
    /// network makes its clouds the same way unless told otherwise.
    pub recipe: crate::InputRecipe,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig::paper()
    }
}
impl ModelConfig {
    /// This configuration with the keypoint head's settings and the name set to `other`'s:
    /// equal to `other` exactly when the two networks differ at most in that head.
    pub fn with_local_head_of(&self, other: &ModelConfig) -> ModelConfig {
        ModelConfig {
            name: other.name.clone(),
            local_levels: other.local_levels,
            local_channels: other.local_channels,
            desc_hidden: other.desc_hidden,
            desc_dim: other.desc_dim,
            keypoint_hidden: other.keypoint_hidden,
            sigma_hidden: other.sigma_hidden,
            num_keypoints: other.num_keypoints,
            ..self.clone()
        }
    }

    pub fn paper() -> Self {
        ModelConfig {
            name: "paper".into(),
            channels: vec![32, 32, 64, 64, 128, 128, 128, 128],
            conv0_kernel: 5,
            down_kernel: 2,
            global_levels: [5, 7],
            global_channels: 128,
            global_hidden: 192,
            global_dim: 256,
            gem_p: 3.0,
            gem_eps: 1e-6,
            global_rings: 0,
            global_bn: false,
            global_l2: true,
            shared_branches: false,
            local_levels: [3, 4],
            local_channels: 64,
            desc_hidden: 96,
            desc_dim: 128,
            keypoint_hidden: 32,
            sigma_hidden: 32,
            num_keypoints: 128,
            quant: Quantisation::default(),
            recipe: crate::InputRecipe::default(),
        }
    }

    /// The same structure with a quarter of the backbone channels: trains in minutes on 2 cores.
    pub fn small() -> Self {
        ModelConfig {
            name: "small".into(),
            channels: vec![8, 8, 16, 16, 32, 32, 32, 32],
            global_channels: 32,
            global_hidden: 64,
            local_channels: 32,
            desc_hidden: 64,
            keypoint_hidden: 16,
            sigma_hidden: 16,
            conv0_kernel: 3,
            ..ModelConfig::paper()
        }
    }

    /// Half the paper's backbone channels: 4× the `small` network's compute per step.
    pub fn medium() -> Self {
        ModelConfig {
            name: "medium".into(),
            channels: vec![16, 16, 32, 32, 64, 64, 64, 64],
            global_channels: 64,
            global_hidden: 128,
            local_channels: 48,
            desc_hidden: 96,
            keypoint_hidden: 32,
            sigma_hidden: 32,
            conv0_kernel: 3,
            ..ModelConfig::paper()
        }
    }

    pub fn validate(&self) -> Result<()> {
        let l = self.channels.len();
        let [gl, gh] = self.global_levels;
        let [ll, lh] = self.local_levels;
        if l < 2 || gh >= l || lh >= l || gl > gh || ll > lh || ll == 0 {
            invalid!(
                "model config {}: levels global {:?} / local {:?} do not fit {} backbone levels",
                self.name,
                self.global_levels,
                self.local_levels,
                l
            );
        }
        if !matches!(self.down_kernel, 2 | 3) {
            invalid!("model config {}: down_kernel must be 2 or 3", self.name);
        }
        if self.conv0_kernel.is_multiple_of(2) {
            invalid!("model config {}: conv0_kernel must be odd", self.name);
        }
        if self.global_rings > 64 {
            invalid!(
                "model config {}: global_rings must be at most 64",
                self.name
            );
        }
        if self.channels.contains(&0) || self.global_dim == 0 || self.desc_dim == 0 {
            invalid!("model config {}: zero channels", self.name);
        }
        Ok(())
    }

    /// Tensor stride of the keypoint level.
    pub fn keypoint_stride(&self) -> i32 {
        1 << self.local_levels[0]
    }
}

/// An FPN head: a 1×1 conv on the top level, then transposed convs down with 1×1 laterals.
struct Fpn {
    levels: [usize; 2],
    top: SparseConv,
    /// For levels hi−1 down to lo: (transposed conv, lateral 1×1).
    steps: Vec<(SparseConv, SparseConv)>,
}

impl Fpn {
    fn new(
        pb: &mut ParamBuilder,
        name: &str,
        cfg: &ModelConfig,
        levels: [usize; 2],
        c: usize,
    ) -> Result<Self> {
        pb.push(name);
        let top = SparseConv::new(pb, "top", ConvKind::Pointwise, cfg.channels[levels[1]], c)?;
        let mut steps = Vec::new();
        for l in (levels[0]..levels[1]).rev() {
            steps.push((
                SparseConv::new(pb, &format!("up{l}"), ConvKind::Up, c, c)?,
                SparseConv::new(
                    pb,
                    &format!("lateral{l}"),
                    ConvKind::Pointwise,
                    cfg.channels[l],
                    c,
                )?,
            ));
        }
        pb.pop();
        Ok(Fpn { levels, top, steps })
    }

    fn forward(&self, feats: &[SparseTensor]) -> Result<SparseTensor> {
        let mut y = self.top.forward(&feats[self.levels[1]], None)?;
        for (l, (up, lateral)) in (self.levels[0]..self.levels[1]).rev().zip(&self.steps) {
            let u = up.forward(&y, Some(&feats[l].coords))?;
            let lat = lateral.forward(&feats[l], None)?;
            y = u.with_feats((u.feats.clone() + lat.feats).map_err(ce)?);
        }
        Ok(y)
    }
}

/// The variables' scopes of the keypoint head (the local FPN and its three MLPs), in each
/// branch: what a local phase trains while the backbone and the global head stay as they are.
pub const LOCAL_HEAD: [&str; 4] = ["local_fpn", "desc_mlp", "keypoint_mlp", "sigma_mlp"];

/// Whether the variable `name` (`branch.scope.…`) belongs to the keypoint head.
pub fn in_local_head(name: &str) -> bool {
    name.split('.')
        .nth(1)
        .is_some_and(|scope| LOCAL_HEAD.contains(&scope))
}

/// One branch.
struct Net {
    conv0: SparseConv,
    bn0: BatchNorm,
    levels: Vec<(SparseConv, BatchNorm, ResBlock)>,
    global: Fpn,
    global_mlp: Mlp,
    gem_p: Tensor,
    /// With `global_rings`: the rings' concatenated pooled features → `global_dim`.
    ring_proj: Option<Linear>,
    global_bn: Option<BatchNorm>,
    local: Fpn,
    desc: Mlp,
    keypoint: Mlp,
    sigma: Mlp,
}

impl Net {
    fn new(pb: &mut ParamBuilder, cfg: &ModelConfig) -> Result<Self> {
        let c = &cfg.channels;
        let conv0 = SparseConv::new(pb, "conv0", ConvKind::Sub(cfg.conv0_kernel), 1, c[0])?;
        let bn0 = BatchNorm::new(pb, "bn0", c[0])?;
        let down = if cfg.down_kernel == 3 {
            ConvKind::Down3
        } else {
            ConvKind::Down
        };
        let mut levels = Vec::new();
        for l in 1..c.len() {
            pb.push(format!("level{l}"));
            levels.push((
                SparseConv::new(pb, "down", down, c[l - 1], c[l - 1])?,
                BatchNorm::new(pb, "down_bn", c[l - 1])?,
                ResBlock::new(pb, "block", c[l - 1], c[l])?,
            ));
            pb.pop();
        }
        let global = Fpn::new(
            pb,
            "global_fpn",
            cfg,
            cfg.global_levels,
            cfg.global_channels,
        )?;
        let pooled_dim = if cfg.global_rings > 0 {
            cfg.global_channels
        } else {
            cfg.global_dim
        };
        let global_mlp = Mlp::new(
            pb,
            "global_mlp",
            [cfg.global_channels, cfg.global_hidden, pooled_dim],
        )?;
        let gem_p = pb.var("gem_p", &[1], crate::layers::Init::Const(cfg.gem_p))?;
        let ring_proj = if cfg.global_rings > 0 {
            let cin = cfg.global_rings * pooled_dim;
            Some(Linear::new(pb, "ring_proj", cin, cfg.global_dim)?)
        } else {
            None
        };
        let global_bn = if cfg.global_bn {
            Some(BatchNorm::new(pb, "global_bn", cfg.global_dim)?)
        } else {
            None
        };
        let [local_fpn, desc_mlp, keypoint_mlp, sigma_mlp] = LOCAL_HEAD;
        let local = Fpn::new(pb, local_fpn, cfg, cfg.local_levels, cfg.local_channels)?;
        let lc = cfg.local_channels;
        Ok(Net {
            conv0,
            bn0,
            levels,
            global,
            global_mlp,
            gem_p,
            ring_proj,
            global_bn,
            local,
            desc: Mlp::new(pb, desc_mlp, [lc, cfg.desc_hidden, cfg.desc_dim])?,
            keypoint: Mlp::new(pb, keypoint_mlp, [lc, cfg.keypoint_hidden, 3])?,
            sigma: Mlp::new(pb, sigma_mlp, [lc, cfg.sigma_hidden, 1])?,
        })
    }

    fn backbone(&self, x: &SparseTensor, train: bool) -> Result<Vec<SparseTensor>> {
        let h = self.conv0.forward(x, None)?;
        let mut h = h.with_feats(self.bn0.forward_act(&h.feats, train, true)?);
        let mut out = vec![h.clone()];
        for (down, bn, block) in &self.levels {
            let d = down.forward(&h, None)?;
            let d = d.with_feats(bn.forward_act(&d.feats, train, true)?);
            h = block.forward(&d, train)?;
            out.push(h.clone());
        }
        Ok(out)
    }
}

/// Voxelises a batch: the stride-1 input tensor (feature 1 per cell) and the points kept.
pub fn voxelise(
    clouds: &[PointCloud],
    branch: Branch,
    quant: &Quantisation,
    dtype: DType,
) -> Result<(SparseTensor, Vec<Vec<[f32; 3]>>)> {
    let mut coords: Vec<Coord> = Vec::new();
    let mut inputs = Vec::with_capacity(clouds.len());
    for (b, cloud) in clouds.iter().enumerate() {
        let (cells, kept) = quant.quantise(&quant.preprocess_for(cloud, branch));
        if cells.is_empty() {
            invalid!(
                "{branch} cloud {b} of the batch has no points left after pre-processing (z > {} m, radius {} m, submap elevation {:?}°)",
                quant.ground_z,
                quant.radius,
                quant.submap_elevation_deg
            );
        }
        coords.extend(cells.iter().map(|c| [b as i32, c[0], c[1], c[2]]));
        inputs.push(kept);
    }
    let n = coords.len();
    let set = Arc::new(CoordSet::new(coords, 1, clouds.len())?);
    let feats = Tensor::ones((n, 1), dtype, &Device::Cpu).map_err(ce)?;
    Ok((SparseTensor::new(set, feats)?, inputs))
}

/// Keypoints of the stride-s cells: p = (C + s/2 + s/2·o)·step in cylindrical space → Cartesian.
fn keypoint_positions(
    cells: &CoordSet,
    offset: &Tensor,
    quant: &Quantisation,
) -> candle_core::Result<Tensor> {
    let half = cells.stride as f64 / 2.0;
    let corner: Vec<f32> = cells
        .coords
        .iter()
        .flat_map(|c| [c[1] as f32, c[2] as f32, c[3] as f32])
        .collect();
    let corner =
        Tensor::from_vec(corner, (cells.len(), 3), offset.device())?.to_dtype(offset.dtype())?;
    let p = ((corner + half)? + (offset * half)?)?;
    let s = quant.steps;
    let theta = ((p.narrow(1, 0, 1)? * (s[0] as f64 * std::f64::consts::PI / 180.0))?
        - std::f64::consts::PI)?;
    let r = (p.narrow(1, 1, 1)? * s[1] as f64)?;
    let z = (p.narrow(1, 2, 1)? * s[2] as f64)?;
    Tensor::cat(&[(&r * theta.cos()?)?, (&r * theta.sin()?)?, z], 1)
}

/// Each site's segment b·rings + ring, the ring of its cell centre's horizontal range (equal
/// bands out to the quantisation radius; sites beyond it fall in the last).
fn ring_index(cells: &CoordSet, quant: &Quantisation, rings: usize) -> Vec<u32> {
    let band = quant.radius as f64 / rings as f64;
    let half = cells.stride as f64 / 2.0;
    cells
        .coords
        .iter()
        .map(|c| {
            let r = (c[2] as f64 + half) * quant.steps[1] as f64;
            let ring = ((r / band).floor().max(0.0) as usize).min(rings - 1);
            (c[0] as usize * rings + ring) as u32
        })
        .collect()
}

pub(crate) struct Branches {
    submap: Net,
    lidar: Net,
}

impl Branches {
    /// With `shared_branches` the LiDAR branch reuses the submap branch's convolutions and
    /// MLPs but has batch norms of its own: one set of running statistics over both modalities
    /// puts back at inference the offset between them that per-batch statistics remove in
    /// training (memorising 20 submaps against 102 scans: R@1 at 5 m 90 % with per-branch
    /// statistics, 20 % with shared ones).
    pub(crate) fn new(pb: &mut ParamBuilder, cfg: &ModelConfig) -> Result<Self> {
        pb.push("submap");
        let submap = Net::new(pb, cfg)?;
        pb.pop();
        pb.push("lidar");
        if cfg.shared_branches {
            pb.share_from(Some("submap"));
        }
        let lidar = Net::new(pb, cfg);
        pb.share_from(None);
        pb.pop();
        Ok(Branches {
            submap,
            lidar: lidar?,
        })
    }

    pub(crate) fn forward(
        &self,
        cfg: &ModelConfig,
        clouds: &[PointCloud],
        branch: Branch,
        train: bool,
    ) -> Result<BatchOutput> {
        if clouds.is_empty() {
            invalid!("forward: empty batch");
        }
        let net = match branch {
            Branch::Submap => &self.submap,
            Branch::Lidar => &self.lidar,
        };
        let (x, inputs) = voxelise(clouds, branch, &cfg.quant, DType::F32)?;
        let feats = net.backbone(&x, train)?;

        let g = net.global.forward(&feats)?;
        let gf = net.global_mlp.forward(&g.feats)?;
        let global = match &net.ring_proj {
            Some(proj) => {
                let rings = ring_index(&g.coords, &cfg.quant, cfg.global_rings);
                let b = g.coords.batch_size();
                let pooled =
                    gem_segments(&gf, &net.gem_p, cfg.gem_eps, &rings, b * cfg.global_rings)
                        .and_then(|t| t.reshape((b, ())))
                        .map_err(ce)?;
                proj.forward(&pooled).map_err(ce)?
            }
            None => gem(&gf, &net.gem_p, cfg.gem_eps, &g.coords).map_err(ce)?,
        };
        let global = match &net.global_bn {
            Some(bn) => bn.forward(&global, train)?,
            None => global,
        };
        let global = if cfg.global_l2 {
            l2_normalise(&global).map_err(ce)?
        } else {
            global
        };

        let l = net.local.forward(&feats)?;
        let desc = l2_normalise(&net.desc.forward(&l.feats)?).map_err(ce)?;
        let offset = net.keypoint.forward(&l.feats)?.tanh().map_err(ce)?;
        let xyz = keypoint_positions(&l.coords, &offset, &cfg.quant).map_err(ce)?;
        let sigma = softplus(&net.sigma.forward(&l.feats)?)
            .and_then(|s| s.squeeze(1))
            .map_err(ce)?;

        let mut out = BatchOutput {
            global,
            keypoints: Vec::new(),
            descriptors: Vec::new(),
            sigma: Vec::new(),
            cells: Vec::new(),
            inputs,
        };
        for r in &l.coords.batch_ranges {
            let (s, n) = (r.start, r.len());
            out.keypoints.push(xyz.narrow(0, s, n).map_err(ce)?);
            out.descriptors.push(desc.narrow(0, s, n).map_err(ce)?);
            out.sigma.push(sigma.narrow(0, s, n).map_err(ce)?);
            out.cells.push(
                l.coords.coords[r.clone()]
                    .iter()
                    .map(|c| [c[1], c[2], c[3]])
                    .collect(),
            );
        }
        Ok(out)
    }
}

pub(crate) fn check_config(cfg: &ModelConfig) -> Result<()> {
    cfg.validate().map_err(|e| Error::invalid(format!("{e}")))
}
