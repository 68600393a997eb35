//! Why does cross-modal registration fail? For each submap of a simulated town's training set and
//! its nearest LiDAR scan: how many descriptor correspondences there are, how many of them are
//! inliers under the ground truth (< 1 m), and what spectral and RANSAC make of them (and csm,
//! which needs no correspondences).
//!
//! cargo run --release -p solvr-lab --example reg_probe -- [SEED] [WEIGHTS|classical] [MAX_SUBMAPS]

use clap::Parser;
use solvr_localize::{Classical, Describer, Learned, Method, RegistrationConfig};
use solvr_net::Branch;
use solvr_reg::metrics::{rre_deg, rte, success};
use solvr_train::sources::default_sim_set;

#[derive(Parser)]
#[command(
    about = "Correspondences and registration of simulated submaps against their nearest scans"
)]
struct Args {
    /// Seed of the simulated town.
    #[arg(default_value_t = 201)]
    seed: u64,
    /// Network weights (.safetensors), or `classical` for ScanContext + FPFH.
    #[arg(default_value = "classical")]
    weights: String,
    /// At most this many submaps, spread over the set.
    #[arg(default_value_t = 20)]
    max_submaps: usize,
}

fn main() -> anyhow::Result<()> {
    let Args {
        seed,
        weights,
        max_submaps: max,
    } = Args::parse();
    let set = default_sim_set(seed)?;
    let describer: Box<dyn Describer> = if weights == "classical" {
        Box::new(Classical::default())
    } else {
        Box::new(Learned::load(weights.as_ref())?)
    };
    println!("{}", describer.describe_self());
    let spectral = RegistrationConfig::default();
    let ransac = RegistrationConfig::with_method(Method::Ransac);
    let csm = RegistrationConfig::with_method(Method::Csm);
    let (mut ok_s, mut ok_r, mut ok_c, mut n) = (0, 0, 0, 0);
    println!(
        "sub  scan  dist  kp_s kp_t  corr  gt_in  spectral(rre,rte)  ransac(rre,rte)  csm(rre,rte)"
    );
    for (k, s) in set
        .submaps
        .iter()
        .enumerate()
        .step_by((set.submaps.len() / max).max(1))
    {
        let (j, d) =
            solvr_train::dataset::nearest(&set.scans, &s.world_from_frame.translation.vector)
                .unwrap();
        let scan = &set.scans[j];
        let gt = scan.world_from_frame.inverse() * s.world_from_frame;
        let ps = describer.place(&s.cloud, Branch::Submap)?;
        let pt = describer.place(&scan.cloud, Branch::Lidar)?;
        let (rs, rt) = (&ps.keypoints, &pt.keypoints);
        let pairs = spectral.solver_for(describer.kind()).pairs(rs, rt);
        let m = gt.to_homogeneous().cast::<f32>();
        let gt_in = pairs
            .iter()
            .filter(|&&(a, b)| {
                let p = m.transform_point(&nalgebra::Point3::from(rs.xyz[a]));
                (p - nalgebra::Point3::from(rt.xyz[b])).norm() < 1.0
            })
            .count();
        // How many source keypoints have a target keypoint within 1 m at all (repeatability).
        let tree = solvr_core::KdTree3::new(&rt.xyz);
        let repeat = rs
            .xyz
            .iter()
            .filter(|p| {
                let q = m.transform_point(&nalgebra::Point3::from(**p));
                !tree.within(&[q.x, q.y, q.z], 1.0).is_empty()
            })
            .count();
        let fmt = |r: &solvr_core::Result<solvr_reg::RegResult>, ok: &mut usize| match r {
            Ok(r) => {
                *ok += success(&r.target_from_source, &gt) as usize;
                format!(
                    "{:6.1}° {:5.1} m",
                    rre_deg(&r.target_from_source, &gt),
                    rte(&r.target_from_source, &gt)
                )
            }
            Err(_) => "   fail        ".into(),
        };
        let a = fmt(
            &spectral.register(describer.kind(), &ps, pt.keypoints.view(), &pt.structure),
            &mut ok_s,
        );
        let b = fmt(
            &ransac.register(describer.kind(), &ps, pt.keypoints.view(), &pt.structure),
            &mut ok_r,
        );
        let c = fmt(
            &csm.register(describer.kind(), &ps, pt.keypoints.view(), &pt.structure),
            &mut ok_c,
        );
        n += 1;
        println!(
            "{k:3} {j:4} {d:5.1} {:5} {:4} {:5} {gt_in:5}  rep {repeat:4}  {a}  {b}  {c}",
            rs.len(),
            rt.len(),
            pairs.len()
        );
    }
    println!("success: spectral {ok_s}/{n}, ransac {ok_r}/{n}, csm {ok_c}/{n}");
    Ok(())
}
