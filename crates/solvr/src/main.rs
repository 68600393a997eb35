//! `solvr`: the command-line tool. Thin by design: it parses, calls the crates, prints.

mod cmd;
mod progress;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "solvr",
    version,
    about = "Submap-oriented LiDAR-visual re-localisation: localise a stereo camera in a LiDAR map",
    long_about = "solvr localises a robot that has only a stereo camera in a map made of LiDAR scans \
                  (SOLVR, Knights et al.). Stereo depth → occupancy-fused submaps → learned descriptors \
                  → retrieval → registration. Start with `solvr demo`."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the whole pipeline on a small simulated town and print the paper's tables.
    Demo(cmd::demo::Args),
    /// Summarise a dataset folder: frames, duration, path length, baseline, LiDAR coverage.
    Inspect(cmd::inspect::Args),
    /// Export a LiDAR scan, or the LiDAR map accumulated over frames, as PLY in world coordinates.
    ExportPly(cmd::export_ply::Args),
    /// Show the configuration (every stage's defaults) as TOML.
    Config(cmd::config::Args),
    /// Simulate a town and write two runs (mapping and query) in KITTI odometry layout.
    Simulate(cmd::simulate::Args),
    /// Stereo depth of one frame: a colour-mapped disparity PNG and/or a PLY depth projection.
    Depth(cmd::depth::Args),
    /// Measure the stereo matcher on Middlebury and on KITTI frames that have LiDAR.
    StereoEval(cmd::stereo_eval::Args),
    /// Build submaps (single / naive / bayes) of a sequence and write them as .bin + PLY.
    Submaps(cmd::submaps::Args),
    /// Register two point clouds (.bin, .ply, .pcd) with FPFH + spectral matching or RANSAC.
    Register(cmd::register::Args),
    /// Run the network on a point cloud and print its global descriptor and keypoints.
    Describe(cmd::describe::Args),
    /// Build a map database from the LiDAR scans of a sequence.
    Index(cmd::index::Args),
    /// Localise the stereo submaps of a query sequence in a map database.
    Localize(cmd::localize::Args),
    /// The evaluation protocol of the paper: recall, Top-1 and Comprehensive registration.
    Eval(cmd::eval::Args),
    /// Train the network from a TOML configuration.
    Train(cmd::train::Args),
}

fn main() {
    solvr_core::atomic::remove_temporaries_on_interrupt();
    solvr_core::alloc::retain_freed_memory();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(a) => cmd::demo::run(a),
        Command::Inspect(a) => cmd::inspect::run(a),
        Command::ExportPly(a) => cmd::export_ply::run(a),
        Command::Config(a) => cmd::config::run(a),
        Command::Simulate(a) => cmd::simulate::run(a),
        Command::Depth(a) => cmd::depth::run(a),
        Command::StereoEval(a) => cmd::stereo_eval::run(a),
        Command::Submaps(a) => cmd::submaps::run(a),
        Command::Register(a) => cmd::register::run(a),
        Command::Describe(a) => cmd::describe::run(a),
        Command::Index(a) => cmd::index::run(a),
        Command::Localize(a) => cmd::localize::run(a),
        Command::Eval(a) => cmd::eval::run(a),
        Command::Train(a) => cmd::train::run(a),
    };
    if let Err(e) = result {
        // One line: the chain of causes joined, as a user reads it in a terminal or a log.
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
