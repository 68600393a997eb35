//! `solvr export-ply` — not built yet.

#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`solvr export-ply` is not built yet")
}
