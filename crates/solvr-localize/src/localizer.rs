//! describe → retrieve → register → verify: one submap against one map.

use crate::describer::{Describer, Place};
use crate::registration::RegistrationConfig;
use crate::timings::Timings;
use rayon::prelude::*;
use solvr_core::{Iso3, Result};
use solvr_net::Branch;
use solvr_place::MapDb;
use solvr_reg::{RegResult, Verdict};
use solvr_submap::Submap;
use std::borrow::Cow;

/// The result of localising one submap.
#[derive(Clone, Debug)]
pub struct Localization {
    /// Map entries by descriptor distance, nearest first.
    pub ranked: Vec<(usize, f32)>,
    /// The map entry answered with (the best-fitting candidate), if the map is not empty.
    pub retrieved: Option<usize>,
    /// Its place in `ranked` (0: the top-1).
    pub rank: Option<usize>,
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

/// A retrieved map entry, registered and verified.
struct Candidate {
    entry: usize,
    rank: usize,
    registration: std::result::Result<RegResult, String>,
    verdict: Option<Verdict>,
}

/// describe → retrieve → register → verify against one map.
pub struct Localizer<'a> {
    pub db: &'a MapDb,
    pub describer: &'a dyn Describer,
    pub registration: &'a RegistrationConfig,
    /// How many entries retrieval ranks (the Recall@N curve needs 25; at least the
    /// registration's candidates).
    pub top_k: usize,
    pub cam_from_velo: Iso3,
}

impl Localizer<'_> {
    pub fn localize(&self, submap: &Submap) -> Result<Localization> {
        let mut timings = Timings::default();
        let place = self.describe(submap, &mut timings)?;
        let ranked = self.retrieve(&place, &mut timings);
        let answer = self.best_candidate(&place, &ranked, &mut timings);
        let world_from_vvelo = answer.as_ref().and_then(|a| match &a.registration {
            Ok(r) => Some(self.db.world_from_velo(a.entry) * r.target_from_source),
            Err(_) => None,
        });
        Ok(Localization {
            retrieved: answer.as_ref().map(|a| a.entry),
            rank: answer.as_ref().map(|a| a.rank),
            verdict: answer.as_ref().and_then(|a| a.verdict),
            registration: answer.map(|a| a.registration),
            ranked,
            world_from_cam: world_from_vvelo.map(|p| p * self.cam_from_velo.inverse()),
            world_from_vvelo,
            place,
            timings,
        })
    }

    /// register → verify each of the first `candidates` retrievals (in parallel: each is an
    /// independent registration); the best fit is the answer (the earlier rank on a tie; the
    /// top-1 with its error when none registers). Timed as one stage of wall time.
    fn best_candidate(
        &self,
        place: &Place,
        ranked: &[(usize, f32)],
        timings: &mut Timings,
    ) -> Option<Candidate> {
        let n = self.registration.shortlist();
        let shortlist: Vec<(usize, usize)> =
            ranked.iter().take(n).map(|r| r.0).enumerate().collect();
        timings.time("register + verify", || {
            let ranking = self.registration.answer_only();
            let candidates: Vec<Candidate> = shortlist
                .par_iter()
                .map(|&(rank, entry)| self.candidate(&ranking, place, rank, entry))
                .collect();
            let best =
                RegistrationConfig::best_fitting(candidates, |c| c.verdict.map(|v| v.confidence))?;
            Some(match ranking {
                Cow::Borrowed(_) => best,
                Cow::Owned(_) => self.candidate(self.registration, place, best.rank, best.entry),
            })
        })
    }

    /// Map entry `entry`, registered with `registration` (a failure is part of the answer, not
    /// an error of the call, so the caller can report it per submap) and verified.
    fn candidate(
        &self,
        reg: &RegistrationConfig,
        place: &Place,
        rank: usize,
        entry: usize,
    ) -> Candidate {
        let registration = reg
            .register(
                self.db.describer.kind,
                place,
                self.db.keypoints(entry),
                self.db.structure(entry),
            )
            .map_err(|e| e.to_string());
        let verdict = registration.as_ref().ok().map(|r| {
            let t = &r.target_from_source;
            self.registration
                .verdict(place, self.db.structure(entry), t)
        });
        Candidate {
            entry,
            rank,
            registration,
            verdict,
        }
    }

    fn describe(&self, submap: &Submap, timings: &mut Timings) -> Result<Place> {
        timings.time("describe", || {
            self.describer.place(&submap.cloud, Branch::Submap)
        })
    }

    fn retrieve(&self, place: &Place, timings: &mut Timings) -> Vec<(usize, f32)> {
        let k = self.top_k.max(self.registration.shortlist());
        timings.time("retrieve", || self.db.retrieve(&place.query, k))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::describer::Classical;
    use crate::registration::Method;
    use solvr_core::Keypoints;
    use solvr_place::{DescriptorKind, MapEntry, Query};

    /// A street of place `seed`: two facades with doorways where a hash of the position says,
    /// poles, and a ground plane; one seed's street does not fit another's.
    fn street(seed: u64) -> Vec<[f32; 3]> {
        let hash = |k: u64| {
            let h =
                (k ^ seed.wrapping_mul(0x9e37_79b9_7f4a_7c15)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            ((h >> 33) % 1000) as f32 / 1000.0
        };
        let mut pts = Vec::new();
        for (s, side) in [-8.0f32, 8.0].into_iter().enumerate() {
            for i in 0..260u64 {
                let gap = hash(i * 2 + s as u64) < 0.3;
                for z in 0..12 {
                    if !gap || z > 8 {
                        pts.push([-39.0 + 0.3 * i as f32, side, -1.6 + 0.4 * z as f32]);
                    }
                }
            }
        }
        for p in 0..12u64 {
            let (x, y) = (70.0 * hash(1000 + p) - 35.0, 12.0 * hash(2000 + p) - 6.0);
            pts.extend((0..15).map(|z| [x, y, -1.6 + 0.3 * z as f32]));
        }
        for i in 0..3000u64 {
            pts.push([
                80.0 * hash(3000 + i) - 40.0,
                16.0 * hash(9000 + i) - 8.0,
                -1.73,
            ]);
        }
        pts
    }

    fn entry(frame: usize, global: [f32; 2], structure: Vec<[f32; 3]>) -> MapEntry {
        MapEntry {
            frame,
            timestamp: frame as f64,
            world_from_velo: Iso3::translation(100.0 * frame as f64, 0.0, 0.0),
            global: global.to_vec(),
            scancontext: None,
            keypoints: Keypoints::default(),
            structure,
        }
    }

    #[test]
    fn the_best_fitting_candidate_answers_not_the_nearest_descriptor() {
        let classical = Classical::default();
        let mut db = MapDb::new(DescriptorKind::Learned, "streets", &classical.scancontext);
        db.push(entry(0, [1.0, 0.0], street(1))).unwrap();
        db.push(entry(1, [0.8, 0.6], street(2))).unwrap();
        // The query sees street 2, 1 m along it, but its descriptor is nearest entry 0's.
        let place = Place {
            query: Query {
                global: vec![0.99, 0.14],
                scancontext: None,
            },
            keypoints: Keypoints::default(),
            structure: street(2).iter().map(|p| [p[0] - 1.0, p[1], p[2]]).collect(),
        };
        let answer = |candidates| {
            let registration = RegistrationConfig {
                candidates,
                ..RegistrationConfig::with_method(Method::Csm)
            };
            let loc = Localizer {
                db: &db,
                describer: &classical,
                registration: &registration,
                top_k: 1,
                cam_from_velo: Iso3::identity(),
            };
            let mut timings = Timings::default();
            let ranked = loc.retrieve(&place, &mut timings);
            let c = loc.best_candidate(&place, &ranked, &mut timings).unwrap();
            let fit = c.verdict.map_or(-1.0, |v| v.confidence);
            (c.entry, c.rank, fit, ranked.len())
        };
        let (top1, rank1, fit1, ranked1) = answer(1);
        let (best, rank2, fit2, ranked2) = answer(2);
        assert_eq!((top1, rank1, ranked1), (0, 0, 1));
        // Retrieval ranks as many entries as there are candidates; the right street wins.
        assert_eq!((best, rank2, ranked2), (1, 1, 2));
        assert!(fit2 > fit1 + 0.2, "fits {fit1:.2} → {fit2:.2}");
    }
}
