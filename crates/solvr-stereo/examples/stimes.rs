use solvr_stereo::{CensusWindow, Sgm, SgmConfig, census, speckle};
use std::time::Instant;
fn main() {
    let dir = "/work/shared/data/kitti-raw/2011_09_26/2011_09_26_drive_0005_sync";
    let l = image::open(format!("{dir}/image_00/data/0000000000.png"))
        .unwrap()
        .to_luma8();
    let r = image::open(format!("{dir}/image_01/data/0000000000.png"))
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
