//! Why do learned keypoints not register across modalities? For each submap of sim towns and its
//! nearest scan (ground truth, within 5 m): how many keypoints each side keeps, their
//! repeatability (source keypoints with a target keypoint within 1 m under the true transform),
//! the inlier ratio of the descriptor matches (1 m), and whether spectral matching succeeds
//! (5°, 2 m).
//!
//! cargo run --release -p solvr-train --example keypoint_probe -- WEIGHTS SEED...
//!
//! Environment knobs: `MUTUAL=0` one-way matches; `TOPK=k` every source keypoint with its k
//! nearest target descriptors; `YAW_DEG=a` turns the submap by a first and `SHIFT_X=x` moves it x m (the truth follows);
//! `PHASES=P` also registers the submap turned by 16°·i/P for i < P and keeps the fit with the
//! most inliers (`UNION=1` pools the phases' matches into one problem instead);
//! `KEYPOINTS=n` keeps n keypoints per cloud instead of the weights' 128 (a large n keeps all).
//! `SOURCE=scan` replaces the submap by a LiDAR scan `GAP_MIN`–`GAP_MAX` m (default 1–6) from the
//! target scan (LiDAR to LiDAR through the scan branch; 0–0 is the scan itself), to tell a
//! modality gap from a pose gap.

use solvr_core::{KdTree3, PointCloud};
use solvr_net::{Branch, Model};
use solvr_train::sources::default_sim_set;

fn main() -> anyhow::Result<()> {
    solvr_core::alloc::retain_freed_memory();
    let mut args = std::env::args().skip(1);
    let mut model = Model::load(args.next().expect("WEIGHTS").as_ref())?;
    if let Some(n) = std::env::var("KEYPOINTS").ok().and_then(|v| v.parse().ok()) {
        model.set_num_keypoints(n);
    }
    let knob = |name: &str, default: f64| -> f64 {
        std::env::var(name)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    // YAW_DEG / SHIFT_X move the submap first (the truth follows), to see whether the local
    // descriptors hold across a heading or position change.
    let turn = solvr_core::Iso3::from_parts(
        nalgebra::Translation3::new(knob("SHIFT_X", 0.0), 0.0, 0.0),
        nalgebra::UnitQuaternion::from_axis_angle(
            &nalgebra::Vector3::z_axis(),
            knob("YAW_DEG", 0.0).to_radians(),
        ),
    );
    let mutual = std::env::var("MUTUAL").map_or(true, |v| v != "0");
    let topk = knob("TOPK", 1.0) as usize;
    // PHASES=P: also describe the submap turned by 0, c/P, …, (P−1)c/P (c = 16°, the period of
    // the local head's grid in yaw), register each, keep the fit with the most inliers.
    let phases = knob("PHASES", 0.0) as usize;
    // UNION=1: pool the phases' correspondences (keypoints turned back into the submap's frame)
    // into one spectral problem instead of keeping the best phase.
    let union = std::env::var("UNION").is_ok_and(|v| v == "1");
    let scan_source = std::env::var("SOURCE").is_ok_and(|v| v == "scan");
    let gaps = knob("GAP_MIN", 1.0)..=knob("GAP_MAX", 6.0);
    for seed in args {
        let seed: u64 = seed.parse()?;
        let set = default_sim_set(seed)?;
        let (mut n_s, mut n_d, mut rep, mut inl, mut ok, mut n, mut corr) =
            (0.0, 0.0, 0.0, 0.0, 0, 0, 0.0);
        let mut phase_hits = 0;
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
            let (q, source_branch) = if scan_source {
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
            let turned = q.cloud.transformed(&turn);
            let ds = model.describe(&turned, source_branch)?;
            let dd = model.describe(&scan.cloud, Branch::Lidar)?;
            let to_kp = |d: &solvr_net::Description| solvr_reg::Keypoints {
                xyz: d.keypoints.clone(),
                desc: d.descriptors.clone(),
                dim: d.descriptor_dim(),
                sigma: Some(d.sigma.clone()),
            };
            let (s, d) = (to_kp(&ds), to_kp(&dd));
            let moved = PointCloud::new(s.xyz.clone()).transformed(&gt).points;
            let tree = KdTree3::new(&d.xyz);
            let near = moved
                .iter()
                .filter(|p| tree.nearest(p).is_some_and(|(_, d2)| d2 <= 1.0))
                .count();
            let pairs = if topk <= 1 {
                solvr_reg::correspondences(&s, &d, mutual)
            } else {
                top_k(&s, &d, topk)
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
            let phase_ok = (phases > 0)
                .then(|| -> anyhow::Result<bool> {
                    let mut best: Option<solvr_reg::RegResult> = None;
                    let (mut ua, mut ub) = (Vec::new(), Vec::new());
                    for i in 0..phases {
                        let yp = solvr_core::Iso3::from_parts(
                            Default::default(),
                            nalgebra::UnitQuaternion::from_axis_angle(
                                &nalgebra::Vector3::z_axis(),
                                (16.0 * i as f64 / phases as f64).to_radians(),
                            ),
                        );
                        let mut sp =
                            to_kp(&model.describe(&turned.transformed(&yp), source_branch)?);
                        sp.xyz = PointCloud::new(sp.xyz).transformed(&yp.inverse()).points;
                        let pairs = solvr_reg::correspondences(&sp, &d, mutual);
                        let (a, b) = solvr_reg::paired_points(&sp, &d, &pairs);
                        if union {
                            ua.extend(a);
                            ub.extend(b);
                        } else if let Ok(r) = solvr_reg::spectral(&a, &b, &Default::default())
                            && best.as_ref().is_none_or(|b| r.inliers > b.inliers)
                        {
                            best = Some(r);
                        }
                    }
                    if union {
                        best = solvr_reg::spectral(&ua, &ub, &Default::default()).ok();
                    }
                    Ok(best
                        .is_some_and(|r| solvr_reg::metrics::success(&r.target_from_source, &gt)))
                })
                .transpose()?;
            phase_hits += phase_ok.unwrap_or(false) as usize;
            n += 1;
            n_s += s.xyz.len() as f64;
            n_d += d.xyz.len() as f64;
            rep += near as f64 / s.xyz.len().max(1) as f64;
            corr += pairs.len() as f64;
            inl += good as f64 / pairs.len().max(1) as f64;
            ok += success as usize;
        }
        let m = n.max(1) as f64;
        println!(
            "seed {seed}: {n} pairs; keypoints {:.0} / {:.0}; repeatability@1m {:.3}; mutual matches {:.0}, inlier ratio@1m {:.3}; spectral ok {ok}/{n}, with phase search {phase_hits}/{n}",
            n_s / m,
            n_d / m,
            rep / m,
            corr / m,
            inl / m
        );
    }
    Ok(())
}

/// Every source keypoint paired with its `k` nearest target keypoints in descriptor space.
fn top_k(s: &solvr_reg::Keypoints, d: &solvr_reg::Keypoints, k: usize) -> Vec<(usize, usize)> {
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
