//! Does the LiDAR branch carry to real scans? Every pair of the raw drive's LiDAR scans
//! (frames 0–4) is registered with learned keypoints + spectral matching and with csm, against
//! the OXTS poses; the cross-modal evaluation's failures on this drive are then the submap
//! branch's (or the stereo's) when these succeed.
//!
//! cargo run --release -p solvr-lab --example real_scan_probe -- WEIGHTS [DATA]

use clap::Parser;
use solvr_localize::{Describer, Learned, Method, RegistrationConfig};
use solvr_net::Branch;
use solvr_reg::metrics::{rre_deg, rte, success};
use std::path::PathBuf;

#[derive(Parser)]
#[command(about = "Learned keypoints on the raw drive's real LiDAR scans, scan against scan")]
struct Args {
    /// Network weights (.safetensors).
    weights: PathBuf,
    /// The data folder [default: $SOLVR_DATA].
    data: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let data = args
        .data
        .or_else(|| std::env::var_os("SOLVR_DATA").map(PathBuf::from))
        .ok_or_else(|| anyhow::anyhow!("give the data folder or set SOLVR_DATA"))?;
    let seq = solvr_io::open(&data.join(solvr_lab::RAW_DATE), Some("0005"), None)?;
    let learned = Learned::load(&args.weights)?;
    let frames: Vec<usize> = (0..seq.len()).filter(|&i| seq.has_lidar(i)).collect();
    let mut places = Vec::new();
    for &i in &frames {
        let cloud = seq.lidar(i)?.expect("has_lidar");
        places.push(learned.place(&cloud, Branch::Lidar)?);
    }
    let spectral = RegistrationConfig::default();
    let csm = RegistrationConfig::with_method(Method::Csm);
    let (mut ok_s, mut ok_c, mut n) = (0, 0, 0);
    for (a, &i) in frames.iter().enumerate() {
        for (b, &j) in frames.iter().enumerate().filter(|&(b, _)| b != a) {
            let gt = seq.world_from_velo(j).inverse() * seq.world_from_velo(i);
            let (src, dst) = (&places[a], &places[b]);
            let run = |cfg: &RegistrationConfig| {
                cfg.register(learned.kind(), src, dst.keypoints.view(), &dst.structure)
            };
            let show = |r: &solvr_core::Result<solvr_reg::RegResult>, ok: &mut usize| match r {
                Ok(r) => {
                    *ok += success(&r.target_from_source, &gt) as usize;
                    format!(
                        "{:6.1}° {:5.2} m ({} inl)",
                        rre_deg(&r.target_from_source, &gt),
                        rte(&r.target_from_source, &gt),
                        r.inliers
                    )
                }
                Err(_) => "fail".into(),
            };
            let s = show(&run(&spectral), &mut ok_s);
            let c = show(&run(&csm), &mut ok_c);
            n += 1;
            println!(
                "{i} → {j}: {:5.2} m apart  spectral {s}  csm {c}",
                gt.translation.vector.norm()
            );
        }
    }
    println!("success: spectral {ok_s}/{n}, csm {ok_c}/{n}");
    Ok(())
}
