//! Why do learned keypoints not register across modalities? For each submap of sim towns and its
//! nearest scan (ground truth, within 5 m): how many keypoints each side keeps, their
//! repeatability (source keypoints with a target keypoint within 1 m under the true transform),
//! the inlier ratio of the descriptor matches (1 m), and whether spectral matching succeeds
//! (5°, 2 m).
//!
//! cargo run --release -p solvr-lab --example keypoint_probe -- WEIGHTS SEED...
//!
//! Options: `--one-way` one-way matches; `--top-k K` every source keypoint with its K nearest
//! target descriptors; `--yaw-deg A` turns the submap by A first and `--shift-x X` moves it X m
//! (the truth follows); `--phases P` also registers the submap turned by 16°·i/P for i < P and
//! keeps the fit with the most inliers (`--union` pools the phases' matches into one problem
//! instead); `--keypoints N` keeps N keypoints per cloud instead of the weights' 128 (a large N
//! keeps all). `--source scan` replaces the submap by a LiDAR scan `--gap-min`–`--gap-max` m
//! (default 1–6) from the target scan (LiDAR to LiDAR through the scan branch; 0–0 is the scan
//! itself), to tell a modality gap from a pose gap.

use clap::{Parser, ValueEnum};
use solvr_core::{Iso3, KdTree3, PointCloud};
use solvr_net::{Branch, Description, Model};
use solvr_reg::Keypoints;
use solvr_train::sources::default_sim_set;
use std::path::PathBuf;

#[derive(Clone, Copy, PartialEq, ValueEnum)]
enum Source {
    /// The town's stereo submaps, through the submap branch.
    Submap,
    /// LiDAR scans near the target scan, through the scan branch.
    Scan,
}

#[derive(Parser)]
#[command(about = "Repeatability, match inlier ratio and spectral success of learned keypoints")]
struct Args {
    /// The trained weights (.safetensors).
    weights: PathBuf,
    /// Seeds of the simulated towns.
    #[arg(required = true)]
    seeds: Vec<u64>,
    /// Keypoints kept per cloud [default: the weights' count].
    #[arg(long)]
    keypoints: Option<usize>,
    /// One-way descriptor matches instead of mutual ones.
    #[arg(long)]
    one_way: bool,
    /// Pair every source keypoint with its K nearest target descriptors (1: nearest-neighbour
    /// matching).
    #[arg(long, default_value_t = 1)]
    top_k: usize,
    /// Turn the source by this yaw first (the truth follows), degrees.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    yaw_deg: f64,
    /// Move the source this far along x first (the truth follows), m.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    shift_x: f64,
    /// Also register the source turned by 16°·i/P for i < P (16° is the period of the local
    /// head's grid in yaw) and keep the fit with the most inliers; 0: off.
    #[arg(long, default_value_t = 0)]
    phases: usize,
    /// Pool the phases' correspondences (keypoints turned back into the source's frame) into one
    /// spectral problem instead of keeping the best phase.
    #[arg(long)]
    union: bool,
    /// What is registered against the scans.
    #[arg(long, value_enum, default_value_t = Source::Submap)]
    source: Source,
    /// With `--source scan`: the least distance of the source scan from the target scan, m.
    #[arg(long, default_value_t = 1.0)]
    gap_min: f64,
    /// With `--source scan`: the largest distance of the source scan from the target scan, m.
    #[arg(long, default_value_t = 6.0)]
    gap_max: f64,
}

/// Sums over the pairs of one town.
#[derive(Default)]
struct Tally {
    n_s: f64,
    n_d: f64,
    rep: f64,
    inl: f64,
    corr: f64,
    ok: usize,
    n: usize,
    phase_hits: usize,
}

fn main() -> anyhow::Result<()> {
    solvr_core::alloc::retain_freed_memory();
    let args = Args::parse();
    let mut model = Model::load(&args.weights)?;
    if let Some(n) = args.keypoints {
        model.set_num_keypoints(n);
    }
    // Moving the source first (the truth follows) shows whether the local descriptors hold across
    // a heading or position change.
    let turn = Iso3::from_parts(
        nalgebra::Translation3::new(args.shift_x, 0.0, 0.0),
        nalgebra::UnitQuaternion::from_axis_angle(
            &nalgebra::Vector3::z_axis(),
            args.yaw_deg.to_radians(),
        ),
    );
    for &seed in &args.seeds {
        let t = probe_town(&model, &args, &turn, seed)?;
        let (n, ok, phase_hits) = (t.n, t.ok, t.phase_hits);
        let m = n.max(1) as f64;
        println!(
            "seed {seed}: {n} pairs; keypoints {:.0} / {:.0}; repeatability@1m {:.3}; mutual matches {:.0}, inlier ratio@1m {:.3}; spectral ok {ok}/{n}, with phase search {phase_hits}/{n}",
            t.n_s / m,
            t.n_d / m,
            t.rep / m,
            t.corr / m,
            t.inl / m
        );
    }
    Ok(())
}

fn probe_town(model: &Model, args: &Args, turn: &Iso3, seed: u64) -> anyhow::Result<Tally> {
    let set = default_sim_set(seed)?;
    let gaps = args.gap_min..=args.gap_max;
    let mutual = !args.one_way;
    let mut t = Tally::default();
    for q in &set.submaps {
        let Some((j, dist)) =
            solvr_train::dataset::nearest(&set.scans, &q.world_from_frame.translation.vector)
        else {
            continue;
        };
        if dist > 5.0 {
            continue;
        }
        let scan = &set.scans[j];
        let (q, source_branch) = if args.source == Source::Scan {
            let Some(other) = set.scans.iter().find(|p| {
                let gap = (p.world_from_frame.translation.vector
                    - scan.world_from_frame.translation.vector)
                    .norm();
                gaps.contains(&gap)
            }) else {
                continue;
            };
            (other, Branch::Lidar)
        } else {
            (q, Branch::Submap)
        };
        let gt = scan.world_from_frame.inverse() * q.world_from_frame * turn.inverse();
        let turned = q.cloud.transformed(turn);
        let s = to_kp(&model.describe(&turned, source_branch)?);
        let d = to_kp(&model.describe(&scan.cloud, Branch::Lidar)?);
        let moved = PointCloud::new(s.xyz.clone()).transformed(&gt).points;
        let tree = KdTree3::new(&d.xyz);
        let near = moved
            .iter()
            .filter(|p| tree.nearest(p).is_some_and(|(_, d2)| d2 <= 1.0))
            .count();
        let pairs = if args.top_k <= 1 {
            solvr_reg::correspondences(&s, &d, mutual)
        } else {
            top_k(&s, &d, args.top_k)
        };
        let good = pairs
            .iter()
            .filter(|&&(a, b)| {
                let (p, t) = (moved[a], d.xyz[b]);
                (p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2) + (p[2] - t[2]).powi(2) <= 1.0
            })
            .count();
        let (a, b) = solvr_reg::paired_points(&s, &d, &pairs);
        let success = solvr_reg::spectral(&a, &b, &Default::default())
            .is_ok_and(|r| solvr_reg::metrics::success(&r.target_from_source, &gt));
        if args.phases > 0 {
            let phase_ok = phase_search(model, args, &turned, source_branch, &d, &gt)?;
            t.phase_hits += phase_ok as usize;
        }
        t.n += 1;
        t.n_s += s.xyz.len() as f64;
        t.n_d += d.xyz.len() as f64;
        t.rep += near as f64 / s.xyz.len().max(1) as f64;
        t.corr += pairs.len() as f64;
        t.inl += good as f64 / pairs.len().max(1) as f64;
        t.ok += success as usize;
    }
    Ok(t)
}

/// Does registering the source turned by each of `args.phases` phases (the best fit, or all the
/// phases' matches pooled with `--union`) succeed?
fn phase_search(
    model: &Model,
    args: &Args,
    turned: &PointCloud,
    source_branch: Branch,
    d: &Keypoints,
    gt: &Iso3,
) -> anyhow::Result<bool> {
    let phases = args.phases;
    let mut best: Option<solvr_reg::RegResult> = None;
    let (mut ua, mut ub) = (Vec::new(), Vec::new());
    for i in 0..phases {
        let yp = Iso3::from_parts(
            Default::default(),
            nalgebra::UnitQuaternion::from_axis_angle(
                &nalgebra::Vector3::z_axis(),
                (16.0 * i as f64 / phases as f64).to_radians(),
            ),
        );
        let mut sp = to_kp(&model.describe(&turned.transformed(&yp), source_branch)?);
        sp.xyz = PointCloud::new(sp.xyz).transformed(&yp.inverse()).points;
        let pairs = solvr_reg::correspondences(&sp, d, !args.one_way);
        let (a, b) = solvr_reg::paired_points(&sp, d, &pairs);
        if args.union {
            ua.extend(a);
            ub.extend(b);
        } else if let Ok(r) = solvr_reg::spectral(&a, &b, &Default::default())
            && best.as_ref().is_none_or(|b| r.inliers > b.inliers)
        {
            best = Some(r);
        }
    }
    if args.union {
        best = solvr_reg::spectral(&ua, &ub, &Default::default()).ok();
    }
    Ok(best.is_some_and(|r| solvr_reg::metrics::success(&r.target_from_source, gt)))
}

fn to_kp(d: &Description) -> Keypoints {
    Keypoints {
        xyz: d.keypoints.clone(),
        desc: d.descriptors.clone(),
        dim: d.descriptor_dim(),
        sigma: Some(d.sigma.clone()),
    }
}

/// Every source keypoint paired with its `k` nearest target keypoints in descriptor space.
fn top_k(s: &Keypoints, d: &Keypoints, k: usize) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for i in 0..s.xyz.len() {
        let a = &s.desc[i * s.dim..(i + 1) * s.dim];
        let mut ds: Vec<(f32, usize)> = (0..d.xyz.len())
            .map(|j| {
                let b = &d.desc[j * d.dim..(j + 1) * d.dim];
                (a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum(), j)
            })
            .collect();
        ds.sort_by(|x, y| x.0.total_cmp(&y.0));
        out.extend(ds.iter().take(k).map(|&(_, j)| (i, j)));
    }
    out
}
