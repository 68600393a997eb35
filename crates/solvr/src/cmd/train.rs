//! `solvr train --config FILE [--resume | --resume-from CKPT] [--json]`: trains both branches
//! (solvr-train).

use anyhow::Context;
use solvr_train::dataset::TrainSet;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Training configuration (TOML), e.g. configs/train-small.toml.
    #[arg(long)]
    config: PathBuf,
    /// Continue from the latest checkpoint in the config's output folder.
    #[arg(long, conflicts_with = "resume_from")]
    resume: bool,
    /// Continue from this checkpoint folder (`ckpt-NNNN`, e.g. one committed between runs) into
    /// the config's output folder; its recipe must be the config's, folders aside.
    #[arg(long, value_name = "CKPT")]
    resume_from: Option<PathBuf>,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// Override the number of epochs.
    #[arg(long)]
    epochs: Option<usize>,
    /// Override any setting of the config, `KEY=VALUE` with a dotted key into its tables
    /// (`--set lr=5e-4 --set augment.enabled=false --set data.sim_seeds=[101,102]`); repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Override the output folder.
    #[arg(long)]
    out: Option<PathBuf>,
    /// EgoNN's single-threshold baseline: use this α for both positives (the ablation).
    #[arg(long)]
    single_threshold: Option<f32>,
    /// Build (or read) the training and validation sets, print their sizes and stop: fills the
    /// cache ahead of a long run, e.g. on more threads than the run itself uses.
    #[arg(long)]
    prepare_only: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = config(&args)?;
    if let Some(dir) = &args.resume_from {
        // Before the minutes the training sets take: a checkpoint of another recipe is refused.
        solvr_train::checkpoint::read_state(dir, &cfg)?;
    }
    let (train, val) = training_data(&cfg, &args.config)?;
    if args.prepare_only {
        for (role, sets) in [("train", &train), ("val", &val)] {
            for s in sets {
                println!(
                    "{role} {}: {} submaps, {} scans",
                    s.name,
                    s.submaps.len(),
                    s.scans.len()
                );
            }
        }
        return Ok(());
    }
    let mut bar: Option<indicatif::ProgressBar> = None;
    let pair_on = cfg.loss_weights.lidar_pair > 0.0;
    let resume = match (&args.resume_from, args.resume) {
        (Some(dir), _) => solvr_train::Resume::From(dir.clone()),
        (None, true) => solvr_train::Resume::Latest,
        (None, false) => solvr_train::Resume::Fresh,
    };
    let summary = solvr_train::train(&cfg, train, val, resume, &mut |ev| {
        on_event(ev, &mut bar, args.json, pair_on)
    })
    .with_context(|| format!("training with {}", args.config.display()))?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let curves = cfg.out.join("training.png");
    plot_curves(&curves, &summary, pair_on)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print_summary(&summary, &cfg, &curves);
    }
    Ok(())
}

/// The config file with the command line's overrides applied.
fn config(args: &Args) -> anyhow::Result<solvr_train::TrainConfig> {
    let mut cfg = solvr_train::TrainConfig::load_with(&args.config, &args.set)?;
    if let Some(e) = args.epochs {
        cfg.epochs = e;
    }
    if let Some(o) = &args.out {
        cfg.out = o.clone();
    }
    if let Some(a) = args.single_threshold {
        cfg.thresholds = solvr_train::tuples::Thresholds {
            alpha_pr: a,
            alpha_reg: a,
            ..cfg.thresholds.clone()
        };
    }
    cfg.validate()?;
    Ok(cfg)
}

/// The training and validation sets, built (one progress bar per stage) or read from the cache.
fn training_data(
    cfg: &solvr_train::TrainConfig,
    path: &std::path::Path,
) -> anyhow::Result<(Vec<TrainSet>, Vec<TrainSet>)> {
    let current: std::sync::Mutex<Option<(String, indicatif::ProgressBar)>> = Default::default();
    let on_build = |what: &str, done: usize, total: usize| {
        let mut c = current.lock().unwrap_or_else(|e| e.into_inner());
        if c.as_ref().is_none_or(|(w, _)| w != what) {
            if let Some((_, b)) = c.take() {
                b.finish_and_clear();
            }
            *c = Some((what.to_string(), crate::progress::bar(total as u64, what)));
        }
        if let Some((_, b)) = c.as_ref() {
            b.set_position(done as u64);
        }
    };
    let sets = solvr_train::dataset::from_config(cfg, &on_build)
        .with_context(|| format!("building the training data of {}", path.display()))?;
    if let Some((_, b)) = current.lock().unwrap_or_else(|e| e.into_inner()).take() {
        b.finish_and_clear();
    }
    Ok(sets)
}

fn pair_loss(l: &solvr_train::trainer::Losses, on: bool) -> String {
    if on {
        format!(" pair {:.3}", l.lidar_pair)
    } else {
        String::new()
    }
}

/// A progress bar over all batches, and a line per epoch (on stderr unless `json`).
fn on_event(
    ev: solvr_train::Event,
    bar: &mut Option<indicatif::ProgressBar>,
    json: bool,
    pair_on: bool,
) {
    match ev {
        solvr_train::Event::Start {
            start_epoch,
            epochs,
            batches_per_epoch,
            untrained_recall,
        } => {
            let total = ((epochs - start_epoch.min(epochs)) * batches_per_epoch) as u64;
            *bar = Some(crate::progress::bar(total, "train"));
            if !json {
                eprintln!(
                    "epochs {start_epoch}..{epochs}, {batches_per_epoch} batches each; untrained R@1 {}",
                    fmt_recall(untrained_recall)
                );
            }
        }
        solvr_train::Event::Batch { epoch, losses, .. } => {
            if let Some(b) = bar {
                b.inc(1);
                b.set_message(format!(
                    "ep {epoch} L {:.3} (global {:.3} desc {:.3} pc {:.3} p2p {:.3}{})",
                    losses.total,
                    losses.global,
                    losses.descriptor,
                    losses.chamfer,
                    losses.point_to_point,
                    pair_loss(losses, pair_on)
                ));
            }
        }
        solvr_train::Event::Epoch(r) => {
            let line = format!(
                "epoch {:>3}  lr {:.0e}  loss {:.4}  global {:.4}  desc {:.4}  chamfer {:.4}  p2p {:.4}{}  R@1 {}  {:.1} s",
                r.epoch,
                r.lr,
                r.losses.total,
                r.losses.global,
                r.losses.descriptor,
                r.losses.chamfer,
                r.losses.point_to_point,
                pair_loss(&r.losses, pair_on),
                fmt_recall(r.recall_at_1),
                r.seconds
            );
            match bar {
                // A hidden bar (not a terminal, or CI) swallows println: say it on stderr instead.
                Some(b) if !json && !b.is_hidden() => b.println(line),
                _ if !json => eprintln!("{line}"),
                _ => {}
            }
        }
    }
}

/// The loss and validation curves of the run, as a PNG.
fn plot_curves(
    path: &std::path::Path,
    summary: &solvr_train::Summary,
    pair_on: bool,
) -> anyhow::Result<()> {
    let h = &summary.history;
    let series = |f: fn(&solvr_train::trainer::Losses) -> f64| -> Vec<f64> {
        h.iter().map(|r| f(&r.losses)).collect()
    };
    let mut curve_set = vec![
        ("total", series(|l| l.total)),
        ("global", series(|l| l.global)),
        ("descriptor", series(|l| l.descriptor)),
        ("chamfer", series(|l| l.chamfer)),
        ("point-to-point", series(|l| l.point_to_point)),
    ];
    if pair_on {
        curve_set.push(("scan pair", series(|l| l.lidar_pair)));
    }
    solvr_eval::plot::training_curves(
        path,
        &curve_set,
        &h.iter().map(|r| r.recall_at_1).collect::<Vec<_>>(),
    )?;
    Ok(())
}

fn print_summary(
    summary: &solvr_train::Summary,
    cfg: &solvr_train::TrainConfig,
    curves: &std::path::Path,
) {
    println!("weights   {}", summary.weights.display());
    println!("summary   {}", cfg.out.join("summary.json").display());
    println!("curves    {}", curves.display());
    println!(
        "untrained R@1 {}",
        fmt_recall(summary.untrained_recall_at_1)
    );
    if let Some(last) = summary.history.last() {
        println!(
            "final     loss {:.4}  validation R@1 {}",
            last.losses.total,
            fmt_recall(last.recall_at_1)
        );
    }
    println!(
        "training anchors R@1 {} (memorisation, deployed mode)",
        fmt_recall(summary.anchor_recall_at_1)
    );
}

fn fmt_recall(r: Option<f64>) -> String {
    r.map_or("n/a".into(), |v| format!("{:.1} %", 100.0 * v))
}
