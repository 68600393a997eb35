//! describe → retrieve → register → verify: one submap against one map.

use crate::describer::{Describer, Place};
use crate::registration::RegistrationConfig;
use crate::timings::Timings;
use solvr_core::{Iso3, Result};
use solvr_net::Branch;
use solvr_place::MapDb;
use solvr_reg::{RegResult, Verdict};
use solvr_submap::Submap;

/// The result of localising one submap.
#[derive(Clone, Debug)]
pub struct Localization {
    /// Map entries by descriptor distance, nearest first.
    pub ranked: Vec<(usize, f32)>,
    /// The map entry registered to (the top-1), if the map is not empty.
    pub retrieved: Option<usize>,
    /// `velo_retrieved_from_vvelo`, or the registration error.
    pub registration: Option<std::result::Result<RegResult, String>>,
    /// Whether the registered pose holds (`None` when nothing was registered).
    pub verdict: Option<Verdict>,
    /// Estimated `world_from_vvelo` and `world_from_cam` of the submap's reference frame.
    pub world_from_vvelo: Option<Iso3>,
    pub world_from_cam: Option<Iso3>,
    pub place: Place,
    pub timings: Timings,
}

/// describe → retrieve → register → verify against one map.
pub struct Localizer<'a> {
    pub db: &'a MapDb,
    pub describer: &'a dyn Describer,
    pub registration: &'a RegistrationConfig,
    /// How many entries retrieval ranks (the Recall@N curve needs 25).
    pub top_k: usize,
    pub cam_from_velo: Iso3,
}

impl Localizer<'_> {
    pub fn localize(&self, submap: &Submap) -> Result<Localization> {
        let mut timings = Timings::default();
        let place = self.describe(submap, &mut timings)?;
        let ranked = self.retrieve(&place, &mut timings);
        let retrieved = ranked.first().map(|r| r.0);
        let registration = retrieved.map(|j| self.register(&place, j, &mut timings));
        let (verdict, world_from_vvelo) = match (retrieved, &registration) {
            (Some(j), Some(Ok(r))) => (
                Some(self.verify(&place, j, r, &mut timings)),
                Some(self.db.world_from_velo(j) * r.target_from_source),
            ),
            _ => (None, None),
        };
        Ok(Localization {
            ranked,
            retrieved,
            world_from_cam: world_from_vvelo.map(|p| p * self.cam_from_velo.inverse()),
            world_from_vvelo,
            registration,
            verdict,
            place,
            timings,
        })
    }

    fn describe(&self, submap: &Submap, timings: &mut Timings) -> Result<Place> {
        timings.time("describe", || {
            self.describer.place(&submap.cloud, Branch::Submap)
        })
    }

    fn retrieve(&self, place: &Place, timings: &mut Timings) -> Vec<(usize, f32)> {
        timings.time("retrieve", || self.db.retrieve(&place.query, self.top_k))
    }

    /// Map entry `j`'s `velo_from_vvelo`; a failure is part of the answer, not an error of the
    /// call, so the caller can report it per submap.
    fn register(
        &self,
        place: &Place,
        j: usize,
        timings: &mut Timings,
    ) -> std::result::Result<RegResult, String> {
        let r = self
            .registration
            .register(place, self.db.keypoints(j), self.db.structure(j));
        timings.add("register", r.as_ref().map_or(0.0, |r| r.ms));
        r.map_err(|e| e.to_string())
    }

    fn verify(&self, place: &Place, j: usize, r: &RegResult, timings: &mut Timings) -> Verdict {
        timings.time("verify", || {
            let t = &r.target_from_source;
            self.registration.verdict(place, self.db.structure(j), t)
        })
    }
}
