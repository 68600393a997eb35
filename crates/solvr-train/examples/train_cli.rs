//! `solvr train` built on its own (the command file of crates/solvr, with a stand-in progress
//! module), so the trainer can be run and the command checked without building every crate:
//! `cargo run --release -p solvr-train --example train_cli -- --config configs/train-small.toml`.

mod progress {
    pub fn bar(len: u64, what: &str) -> indicatif::ProgressBar {
        let pb = indicatif::ProgressBar::new(len);
        if std::env::var_os("CI").is_some() {
            pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
        }
        pb.set_prefix(what.to_string());
        pb
    }
}

#[path = "../../solvr/src/cmd/train.rs"]
mod train;

#[derive(clap::Parser)]
struct Cli {
    #[command(flatten)]
    args: train::Args,
}

fn main() {
    let cli = <Cli as clap::Parser>::parse();
    if let Err(e) = train::run(cli.args) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
