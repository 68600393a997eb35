//! Median times of the whole SGM disparity, the census transform of both images and the speckle
//! filter on frame 0 of KITTI raw 2011_09_26 drive 0005.
//!
//! cargo run --release -p solvr-lab --example stimes -- [--data DIR (default $SOLVR_DATA)]

use clap::Parser;
use solvr_stereo::{CensusWindow, Sgm, SgmConfig, census, speckle};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "Median times of SGM, census and the speckle filter on one KITTI raw pair")]
struct Args {
    /// The data folder (its KITTI raw drive 0005).
    #[arg(long, env = "SOLVR_DATA")]
    data: PathBuf,
}

fn main() {
    let args = Args::parse();
    let dir = solvr_lab::raw_drive(&args.data);
    let l = image::open(dir.join("image_00/data/0000000000.png"))
        .unwrap()
        .to_luma8();
    let r = image::open(dir.join("image_01/data/0000000000.png"))
        .unwrap()
        .to_luma8();
    let (w, h) = (l.width() as usize, l.height() as usize);
    let gl = solvr_core::Gray8 {
        width: w,
        height: h,
        data: l.into_raw(),
    };
    let gr = solvr_core::Gray8 {
        width: w,
        height: h,
        data: r.into_raw(),
    };
    let sgm = Sgm::new(SgmConfig::default());
    for _ in 0..3 {
        let _ = sgm.disparity(&gl, &gr).unwrap();
    }
    let mut t = Vec::new();
    for _ in 0..9 {
        let s = Instant::now();
        let _ = sgm.disparity(&gl, &gr).unwrap();
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(f64::total_cmp);
    println!("disparity median {:.1} ms", t[4]);
    let mut t = Vec::new();
    for _ in 0..9 {
        let s = Instant::now();
        let _ = census::census(&gl.data, w, h, CensusWindow::W9x7);
        let _ = census::census(&gr.data, w, h, CensusWindow::W9x7);
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(f64::total_cmp);
    println!("2x census median {:.1} ms", t[4]);
    let d = sgm.disparity(&gl, &gr).unwrap();
    let mut t = Vec::new();
    for _ in 0..9 {
        let mut x = d.disp.clone();
        let s = Instant::now();
        speckle::filter_speckles(&mut x, w, h, 100, 2.0);
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(f64::total_cmp);
    println!("speckle median {:.1} ms", t[4]);
}
