//! One sparse convolution layer (k3, 64→64) on the voxels of a real KITTI scan, cylindrically
//! quantised as docs/DESIGN.md, stage 3: the fused op vs candle's stock ops, forward and forward + backward.
//! Also writes the pairs, features, weights and output to a folder for the PyTorch peer
//! (`bench/torch_conv.py`).
//!
//! cargo run --release -p solvr-lab --example bench_conv -- [SCAN.bin] [OUT_DIR] [RUNS] [--no-ground] [--data DIR]
//! (RAYON_NUM_THREADS sets the thread count; the scan defaults to the data folder's raw drive,
//! frame 0.)

use candle_core::{DType, Device, Tensor, Var};
use clap::Parser;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use solvr_core::PointCloud;
use solvr_net::conv::{sparse_conv, sparse_conv_reference};
use solvr_net::quant::Quantisation;
use solvr_net::sparse::CoordSet;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "One sparse convolution layer: the fused op vs candle's stock ops")]
struct Args {
    /// A KITTI `.bin` scan [default: the data folder's raw drive 0005, frame 0].
    scan: Option<PathBuf>,
    /// Folder the inputs and output are exported to, for the PyTorch peer.
    #[arg(default_value = "target/bench-conv")]
    out_dir: PathBuf,
    /// Timed runs (median).
    #[arg(default_value_t = 15)]
    runs: usize,
    /// Keep the ground and drop the radius crop: ~2× the voxels of docs/DESIGN.md, stage 3's
    /// pre-processing, the size of the CRATES.md measurement.
    #[arg(long)]
    no_ground: bool,
    /// The data folder (KITTI raw), for the default scan.
    #[arg(long, env = "SOLVR_DATA")]
    data: Option<PathBuf>,
}

fn read_bin(path: &std::path::Path) -> PointCloud {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let n = bytes.len() / 16;
    let mut floats = vec![0f32; n * 4];
    bytemuck::cast_slice_mut::<f32, u8>(&mut floats).copy_from_slice(&bytes[..n * 16]);
    PointCloud::new(floats.chunks_exact(4).map(|r| [r[0], r[1], r[2]]).collect())
}

fn median_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn write_f32(path: &std::path::Path, t: &Tensor) {
    let v: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
    std::fs::write(path, bytemuck::cast_slice::<f32, u8>(&v)).unwrap();
}

fn main() {
    // As the `solvr` binary does: keep freed tensors' pages (see solvr_core::alloc).
    solvr_core::alloc::retain_freed_memory();
    let args = Args::parse();
    let scan = args
        .scan
        .or_else(|| args.data.as_deref().map(solvr_lab::raw_scan0))
        .expect("give a scan, --data or SOLVR_DATA");
    let (out_dir, runs) = (args.out_dir, args.runs);
    std::fs::create_dir_all(&out_dir).unwrap();

    let cloud = read_bin(&scan);
    let mut q = Quantisation::default();
    if args.no_ground {
        q.ground_z = f32::NEG_INFINITY;
        q.radius = f32::INFINITY;
    }
    let (cells, _) = q.quantise(&q.preprocess(&cloud));
    let coords: Vec<[i32; 4]> = cells.iter().map(|c| [0, c[0], c[1], c[2]]).collect();
    let set = CoordSet::new(coords, 1, 1).unwrap();
    let t = Instant::now();
    let map = set.submanifold_map(3).unwrap();
    let map_ms = t.elapsed().as_secs_f64() * 1e3;
    let (n, c) = (set.len(), 64);
    let threads = rayon::current_num_threads();
    println!(
        "scan {}: {} points → {n} voxels, {} pairs (kernel map {map_ms:.1} ms), {threads} threads",
        scan.display(),
        cloud.len(),
        map.n_pairs()
    );

    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut rand_t = |shape: &[usize]| {
        let k: usize = shape.iter().product();
        let v: Vec<f32> = (0..k).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    };
    let x = Var::from_tensor(&rand_t(&[n, c])).unwrap();
    let w = Var::from_tensor(&(rand_t(&[27, c, c]) * 0.1).unwrap()).unwrap();
    let g = rand_t(&[n, c]);

    let fused = sparse_conv(&x, &w, &map).unwrap();
    let reference = sparse_conv_reference(&x, &w, &map).unwrap();
    let diff: f32 = (&fused - &reference)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar()
        .unwrap();
    println!("fused vs stock forward max |Δ| = {diff:.2e}");

    let fwd = median_ms(runs, || {
        sparse_conv(&x, &w, &map).unwrap();
    });
    let fwd_bwd = median_ms(runs, || {
        let y = sparse_conv(&x, &w, &map).unwrap();
        (y * &g).unwrap().sum_all().unwrap().backward().unwrap();
    });
    let ref_runs = (runs / 3).max(3);
    let ref_fwd = median_ms(ref_runs, || {
        sparse_conv_reference(&x, &w, &map).unwrap();
    });
    let ref_fwd_bwd = median_ms(ref_runs, || {
        let y = sparse_conv_reference(&x, &w, &map).unwrap();
        (y * &g).unwrap().sum_all().unwrap().backward().unwrap();
    });
    println!("| variant | forward ms | forward + backward ms |");
    println!("|---|---|---|");
    println!("| solvr fused CustomOp2 | {fwd:.1} | {fwd_bwd:.1} |");
    println!("| candle stock index_select/matmul/index_add | {ref_fwd:.1} | {ref_fwd_bwd:.1} |");

    // Export for the PyTorch peer: triples (in, out, k) as u32, then f32 features, weights, G, output.
    let triples: Vec<u32> = map
        .triples()
        .into_iter()
        .flat_map(|(i, o, k)| [i, o, k])
        .collect();
    std::fs::write(
        out_dir.join("pairs.u32"),
        bytemuck::cast_slice::<u32, u8>(&triples),
    )
    .unwrap();
    write_f32(&out_dir.join("x.f32"), &x);
    write_f32(&out_dir.join("w.f32"), &w);
    write_f32(&out_dir.join("g.f32"), &g);
    write_f32(&out_dir.join("y.f32"), &fused.to_dtype(DType::F32).unwrap());
    let meta = serde_json::json!({"n": n, "c": c, "k": 27, "pairs": map.n_pairs(), "threads": threads,
        "solvr_fwd_ms": fwd, "solvr_fwd_bwd_ms": fwd_bwd});
    std::fs::write(out_dir.join("meta.json"), meta.to_string()).unwrap();
    println!("exported to {}", out_dir.display());
}
