//! ScanContext (Kim & Kim, IROS 2018): a polar grid of the maximum height per bin, compared with
//! the best column shift (yaw) and a ring key for rotation-invariant pre-selection.
//!
//! Deviation, on purpose: the ring key averages each ring over its *occupied* sectors rather than
//! all sectors. A stereo submap only covers the camera's field of view (~90°) while a LiDAR scan
//! covers 360°; averaging over empty sectors would make the ring keys of the same place differ by
//! the coverage ratio, and pre-selection would then discard the true match.

use serde::{Deserialize, Serialize};
use solvr_core::PointCloud;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ScanContextConfig {
    pub rings: usize,
    pub sectors: usize,
    /// Points farther than this in the ground plane are ignored (metres).
    pub max_range: f32,
    /// Added to z so that bin values are heights above (roughly) the road; bins below it stay empty.
    pub lidar_height: f32,
    /// Ring-key pre-selection: this many candidates (at least the k asked) are re-ranked with the
    /// full column-shift distance; 0 re-ranks the whole map.
    pub candidates: usize,
}

impl Default for ScanContextConfig {
    fn default() -> Self {
        Self {
            rings: 20,
            sectors: 60,
            max_range: 80.0,
            lidar_height: 2.0,
            candidates: 50,
        }
    }
}

/// One descriptor: `rings × sectors` values, row-major (ring outer).
#[derive(Clone, Debug, PartialEq)]
pub struct ScanContext {
    pub rings: usize,
    pub sectors: usize,
    pub data: Vec<f32>,
}

impl ScanContext {
    /// Builds the descriptor of a cloud in a (virtual) LiDAR frame: x forward, z up.
    pub fn new(cloud: &PointCloud, cfg: &ScanContextConfig) -> Self {
        let (nr, ns) = (cfg.rings.max(1), cfg.sectors.max(1));
        let mut data = vec![0.0f32; nr * ns];
        let ring_w = cfg.max_range / nr as f32;
        let sector_w = std::f32::consts::TAU / ns as f32;
        for p in &cloud.points {
            if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
                continue;
            }
            let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
            if r >= cfg.max_range {
                continue;
            }
            let h = p[2] + cfg.lidar_height;
            if h <= 0.0 {
                continue;
            }
            let ring = ((r / ring_w) as usize).min(nr - 1);
            let a = p[1].atan2(p[0]) + std::f32::consts::PI;
            let sector = ((a / sector_w) as usize).min(ns - 1);
            let v = &mut data[ring * ns + sector];
            if h > *v {
                *v = h;
            }
        }
        Self {
            rings: nr,
            sectors: ns,
            data,
        }
    }

    /// Rebuilds a descriptor from stored values; `None` if the size does not match.
    pub fn from_data(rings: usize, sectors: usize, data: Vec<f32>) -> Option<Self> {
        (rings * sectors == data.len() && rings > 0 && sectors > 0).then_some(Self {
            rings,
            sectors,
            data,
        })
    }

    /// Per ring, the mean over occupied sectors (0 for an empty ring): rotation invariant.
    pub fn ring_key(&self) -> Vec<f32> {
        self.data
            .chunks_exact(self.sectors)
            .map(|row| {
                let (s, n) = row
                    .iter()
                    .filter(|v| **v > 0.0)
                    .fold((0.0f32, 0usize), |(s, n), v| (s + v, n + 1));
                if n == 0 { 0.0 } else { s / n as f32 }
            })
            .collect()
    }

    /// The ScanContext distance and the column shift that achieves it: over all shifts s, the
    /// minimum of 1 − mean cosine similarity between column j of `self` and column j + s of
    /// `other`, the mean taken over column pairs that are both non-empty. In [0, 2]; 2 when the
    /// descriptors share no occupied column under any shift. The shift times 2π/sectors is the
    /// yaw of `self` in `other` (positive = `self` rotated clockwise seen from above).
    pub fn distance(&self, other: &ScanContext) -> (f32, usize) {
        if self.rings != other.rings || self.sectors != other.sectors {
            return (2.0, 0);
        }
        let (nr, ns) = (self.rings, self.sectors);
        let col = |d: &[f32], j: usize| -> Vec<f32> { (0..nr).map(|i| d[i * ns + j]).collect() };
        let a: Vec<Vec<f32>> = (0..ns).map(|j| col(&self.data, j)).collect();
        let b: Vec<Vec<f32>> = (0..ns).map(|j| col(&other.data, j)).collect();
        let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
        let na: Vec<f32> = a.iter().map(|c| norm(c)).collect();
        let nb: Vec<f32> = b.iter().map(|c| norm(c)).collect();
        let mut best = (2.0f32, 0usize);
        for s in 0..ns {
            let (mut sum, mut n) = (0.0f32, 0usize);
            for j in 0..ns {
                let k = (j + s) % ns;
                if na[j] > 0.0 && nb[k] > 0.0 {
                    let dot: f32 = a[j].iter().zip(&b[k]).map(|(x, y)| x * y).sum();
                    sum += dot / (na[j] * nb[k]);
                    n += 1;
                }
            }
            if n > 0 {
                let d = 1.0 - sum / n as f32;
                if d < best.0 {
                    best = (d, s);
                }
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use solvr_core::Iso3;

    /// A synthetic street: ground, two building walls of varying height and some poles.
    fn street(shift_x: f32) -> PointCloud {
        let mut pts = Vec::new();
        for i in 0..200 {
            let x = -50.0 + i as f32 * 0.5 - shift_x;
            let h = 3.0 + 6.0 * ((i / 17) % 3) as f32;
            for k in 0..10 {
                let z = -1.73 + h * k as f32 / 9.0;
                pts.push([x, 8.0, z]);
                pts.push([x, -10.0, z * 0.7]);
            }
            pts.push([x, 0.0, -1.73]);
        }
        for p in [[12.0f32, 4.0], [-20.0, -5.0], [30.0, 6.0]] {
            for k in 0..20 {
                pts.push([p[0] - shift_x, p[1], -1.73 + k as f32 * 0.3]);
            }
        }
        PointCloud::new(pts)
    }

    #[test]
    fn binning_hand_case() {
        let cfg = ScanContextConfig::default();
        // r = 5 m → ring 1 (4 m rings); straight ahead (angle 0 → +π) → sector 30.
        let c = PointCloud::new(vec![[5.0, 0.0, 1.0], [5.0, 0.0, 0.5], [100.0, 0.0, 1.0]]);
        let sc = ScanContext::new(&c, &cfg);
        assert_eq!(sc.data.iter().filter(|v| **v > 0.0).count(), 1);
        assert!((sc.data[60 + 30] - 3.0).abs() < 1e-6, "max height + 2 m");
        assert!((sc.ring_key()[1] - 3.0).abs() < 1e-6);
    }

    #[test]
    fn identical_is_zero_and_rotation_is_found() {
        let cfg = ScanContextConfig::default();
        let a = street(0.0);
        let sa = ScanContext::new(&a, &cfg);
        assert!(sa.distance(&sa).0 < 1e-5);
        // Rotating the cloud by 10 sectors (60°) changes nothing but the shift.
        let yaw = 10.0 * std::f64::consts::TAU / 60.0 + 0.01;
        let rot = Iso3::rotation(nalgebra::Vector3::new(0.0, 0.0, yaw));
        let sb = ScanContext::new(&a.transformed(&rot), &cfg);
        let (d, s) = sa.distance(&sb);
        assert!(d < 0.1, "rotated copy distance {d}");
        assert_eq!(s, 10);
        let rk_a = sa.ring_key();
        let rk_b = sb.ring_key();
        let dk: f32 = rk_a.iter().zip(&rk_b).map(|(x, y)| (x - y).abs()).sum();
        let total: f32 = rk_a.iter().sum();
        assert!(
            dk < 0.1 * total,
            "ring key is rotation invariant up to binning: {dk} of {total}"
        );
    }

    #[test]
    fn nearby_closer_than_far() {
        let cfg = ScanContextConfig::default();
        let s0 = ScanContext::new(&street(0.0), &cfg);
        let s1 = ScanContext::new(&street(1.0), &cfg);
        let s20 = ScanContext::new(&street(25.0), &cfg);
        assert!(s0.distance(&s1).0 < s0.distance(&s20).0);
        let empty = ScanContext::new(&PointCloud::new(vec![]), &cfg);
        assert_eq!(s0.distance(&empty).0, 2.0);
    }
}
