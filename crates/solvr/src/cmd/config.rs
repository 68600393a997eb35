//! `solvr config dump`: every stage's default settings as one TOML document.

use serde::Serialize;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub action: Action,
}

#[derive(clap::Subcommand)]
pub enum Action {
    /// Print the defaults of every stage as TOML (a starting point for a configuration file).
    Dump,
}

/// The default configuration, one table per stage. Each stage adds one `section(...)` line.
pub fn defaults() -> anyhow::Result<toml::Table> {
    let mut t = toml::Table::new();
    section(&mut t, "dataset", &solvr_io::DatasetConfig::default())?;
    section(&mut t, "stereo", &solvr_stereo::SgmConfig::default())?;
    section(&mut t, "submap", &solvr_submap::SubmapConfig::default())?;
    section(&mut t, "network", &solvr_net::ModelConfig::small())?;
    section(
        &mut t,
        "scancontext",
        &solvr_place::ScanContextConfig::default(),
    )?;
    section(&mut t, "fpfh", &solvr_reg::fpfh::FpfhConfig::default())?;
    section(&mut t, "spectral", &solvr_reg::SpectralConfig::default())?;
    section(&mut t, "ransac", &solvr_reg::RansacConfig::default())?;
    Ok(t)
}

fn section<T: Serialize>(t: &mut toml::Table, name: &str, value: &T) -> anyhow::Result<()> {
    t.insert(name.to_string(), toml::Value::try_from(value)?);
    Ok(())
}

pub fn run(args: Args) -> anyhow::Result<()> {
    match args.action {
        Action::Dump => print!("{}", toml::to_string(&defaults()?)?),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn dump_parses_back() {
        let text = toml::to_string(&super::defaults().unwrap()).unwrap();
        let back: toml::Table = toml::from_str(&text).unwrap();
        let ds: solvr_io::DatasetConfig = back["dataset"].clone().try_into().unwrap();
        assert_eq!(ds, solvr_io::DatasetConfig::default());
    }
}
