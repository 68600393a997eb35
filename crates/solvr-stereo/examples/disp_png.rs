//! Colour-mapped disparity of one KITTI frame (a look at what the matcher does).
//! cargo run --release -p solvr-stereo --example disp_png -- DATASET SEQ FRAME OUT.png [CONFIG_JSON]

use solvr_stereo::{Sgm, SgmConfig};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    anyhow::ensure!(
        a.len() >= 5,
        "usage: disp_png DATASET SEQ FRAME OUT.png [CONFIG_JSON]"
    );
    let seq = solvr_io::open(a[1].as_ref(), Some(&a[2]), None)?;
    let config: SgmConfig = match a.get(5) {
        Some(j) => serde_json::from_str(j)?,
        None => SgmConfig::default(),
    };
    let (l, r) = seq.stereo(a[3].parse()?)?;
    let d = Sgm::new(config.clone()).disparity(&l, &r)?;
    let rgb = solvr_stereo::colormap::disparity_rgb(&d.disp, config.max_disparity as f32 / 2.0);
    solvr_io::png::write_rgb8(a[4].as_ref(), d.width, d.height, &rgb)?;
    if let Some(raw) = std::env::var_os("DISP_RAW") {
        let bytes: Vec<u8> = d.disp.iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(raw, bytes)?;
    }
    println!(
        "density {:.3}",
        d.valid_count() as f64 / d.disp.len() as f64
    );
    Ok(())
}
