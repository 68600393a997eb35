//! The named network sizes, as a training config and `solvr describe` name them.

use crate::ModelConfig;
use serde::{Deserialize, Serialize};
use solvr_core::{Error, Result};

/// The named network sizes a training config chooses from (`model = "small-shared"`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// EgoNN's channels.
    Paper,
    /// A quarter of the paper's backbone channels.
    Small,
    /// `small` with the convolutions shared by both branches (batch norm stays per branch).
    SmallShared,
    /// `small-shared` with 3³ strided convolutions instead of 2³.
    SmallSharedK3,
    /// `small-shared` with the global head pooled per ring (8 bands of 5 m) from the stride-16
    /// level instead of over the whole cloud from stride 32.
    SmallSharedRings,
    /// `small-shared` with its keypoints on the stride-4 grid (local head on levels 2–3)
    /// instead of stride 8: cells of 4° × 1.2 m × 0.8 m, which a turn of the cloud moves its
    /// content across far less than 8° cells (docs/DESIGN.md).
    SmallSharedS4,
    /// Half the paper's backbone channels.
    Medium,
    MediumShared,
}

impl Preset {
    pub const ALL: [Preset; 8] = [
        Preset::Paper,
        Preset::Small,
        Preset::SmallShared,
        Preset::SmallSharedK3,
        Preset::SmallSharedRings,
        Preset::SmallSharedS4,
        Preset::Medium,
        Preset::MediumShared,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Preset::Paper => "paper",
            Preset::Small => "small",
            Preset::SmallShared => "small-shared",
            Preset::SmallSharedK3 => "small-shared-k3",
            Preset::SmallSharedRings => "small-shared-rings",
            Preset::SmallSharedS4 => "small-shared-s4",
            Preset::Medium => "medium",
            Preset::MediumShared => "medium-shared",
        }
    }

    pub fn config(self) -> ModelConfig {
        let named = |c: ModelConfig| ModelConfig {
            name: self.name().into(),
            ..c
        };
        match self {
            Preset::Paper => ModelConfig::paper(),
            Preset::Small => ModelConfig::small(),
            Preset::SmallShared => named(ModelConfig {
                shared_branches: true,
                ..ModelConfig::small()
            }),
            Preset::SmallSharedK3 => named(ModelConfig {
                shared_branches: true,
                down_kernel: 3,
                ..ModelConfig::small()
            }),
            Preset::SmallSharedRings => named(ModelConfig {
                shared_branches: true,
                global_levels: [4, 7],
                global_rings: 8,
                ..ModelConfig::small()
            }),
            Preset::SmallSharedS4 => named(ModelConfig {
                shared_branches: true,
                local_levels: [2, 3],
                ..ModelConfig::small()
            }),
            Preset::Medium => ModelConfig::medium(),
            Preset::MediumShared => named(ModelConfig {
                shared_branches: true,
                ..ModelConfig::medium()
            }),
        }
    }
}

impl std::fmt::Display for Preset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Preset {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Preset::ALL.iter().map(|p| p.name()).collect();
                Error::invalid(format!("unknown model {s:?} ({})", names.join(", ")))
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_parse_by_name_and_configure_their_network() {
        for p in Preset::ALL {
            assert_eq!(p.name().parse::<Preset>().unwrap(), p);
            let c = p.config();
            assert_eq!(c.name, p.name());
            assert!(c.validate().is_ok(), "{p}");
            let toml = serde_json::to_string(&p).unwrap();
            assert_eq!(toml, format!("\"{}\"", p.name()));
        }
        assert!(Preset::SmallShared.config().shared_branches);
        assert!(!Preset::Small.config().shared_branches);
        let e = "huge".parse::<Preset>().unwrap_err().to_string();
        assert!(e.contains("huge") && e.contains("small-shared"), "{e}");
    }
}
