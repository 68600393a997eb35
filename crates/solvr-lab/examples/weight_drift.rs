//! How far each tensor moved from its initial value (is every layer learning?).
//! cargo run --release -p solvr-lab --example weight_drift -- WEIGHTS [SEED]
use clap::Parser;
use solvr_net::Model;

#[derive(Parser)]
#[command(about = "How far each tensor moved from its initial value")]
struct Args {
    /// The trained weights (.safetensors).
    weights: std::path::PathBuf,
    /// The seed the training initialised the model with.
    #[arg(default_value_t = 1)]
    seed: u64,
}

fn main() -> anyhow::Result<()> {
    let Args { weights, seed } = Args::parse();
    let trained = Model::load(&weights)?;
    let init = Model::new(trained.config().clone(), seed)?;
    let i: std::collections::HashMap<_, _> = init.trainable_named_vars().into_iter().collect();
    let mut rows: Vec<_> = trained.trainable_named_vars();
    rows.sort_by(|x, y| x.0.cmp(&y.0));
    for (name, v) in rows {
        let t: Vec<f32> = v.as_tensor().flatten_all()?.to_vec1()?;
        let s: Vec<f32> = i[&name].as_tensor().flatten_all()?.to_vec1()?;
        let n0 = s.iter().map(|x| x * x).sum::<f32>().sqrt();
        let d = t
            .iter()
            .zip(&s)
            .map(|(x, y)| (x - y) * (x - y))
            .sum::<f32>()
            .sqrt();
        println!(
            "{name:50} {:8} |w0| {n0:8.3} |w-w0| {d:8.3} rel {:6.3}",
            t.len(),
            d / n0.max(1e-9)
        );
    }
    Ok(())
}
