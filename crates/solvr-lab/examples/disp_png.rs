//! Colour-mapped disparity of one KITTI frame (a look at what the matcher does).
//! cargo run --release -p solvr-lab --example disp_png -- DATASET SEQ FRAME OUT.png [CONFIG_JSON] [--raw DISP.f32]

use clap::Parser;
use solvr_stereo::{Sgm, SgmConfig};
use std::path::PathBuf;

#[derive(Parser)]
#[command(about = "Colour-mapped disparity of one KITTI frame")]
struct Args {
    /// The dataset folder.
    dataset: PathBuf,
    /// The sequence (drive) in it.
    seq: String,
    /// The frame.
    frame: usize,
    /// The colour-mapped disparity PNG written.
    out: PathBuf,
    /// The matcher's settings as JSON [default: SgmConfig::default()].
    config: Option<String>,
    /// Also write the raw disparities here (little-endian f32, row-major).
    #[arg(long)]
    raw: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    let a = Args::parse();
    let seq = solvr_io::open(&a.dataset, Some(&a.seq), None)?;
    let config: SgmConfig = match &a.config {
        Some(j) => serde_json::from_str(j)?,
        None => SgmConfig::default(),
    };
    let (l, r) = seq.stereo(a.frame)?;
    let d = Sgm::new(config.clone()).disparity(&l, &r)?;
    let rgb = solvr_stereo::colormap::disparity_rgb(&d.disp, config.max_disparity as f32 / 2.0);
    solvr_io::png::write_rgb8(&a.out, d.width, d.height, &rgb)?;
    if let Some(raw) = &a.raw {
        let bytes: Vec<u8> = d.disp.iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(raw, bytes)?;
    }
    println!(
        "density {:.3}",
        d.valid_count() as f64 / d.disp.len() as f64
    );
    Ok(())
}
