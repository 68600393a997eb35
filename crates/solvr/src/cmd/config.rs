//! `solvr config dump`: the settings file of `index`, `localize` and `eval` (`--config`), with
//! every stage's defaults.

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub action: Action,
}

#[derive(clap::Subcommand)]
pub enum Action {
    /// Print the default settings as TOML: edit it and pass it with `--config`.
    Dump,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    match args.action {
        Action::Dump => print!("{}", solvr_localize::Settings::default().to_toml()?),
    }
    Ok(())
}
