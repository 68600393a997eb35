//! The realism statistics of a LiDAR scan (docs/DESIGN.md, stage 7), computed the same way for simulated and
//! real scans so they can be put side by side.

use serde::Serialize;
use solvr_core::PointCloud;

#[derive(Clone, Debug, Default, Serialize)]
pub struct ScanStats {
    pub points: usize,
    pub range_p10: f64,
    pub range_p50: f64,
    pub range_p90: f64,
    pub range_max: f64,
    /// Fraction of points within 40 m (horizontal and vertical: the 3-D range).
    pub within_40m: f64,
    /// Fraction of points below z = −1.5 m in the LiDAR frame (ground, for a sensor 1.73 m up).
    pub ground: f64,
    /// Elevation percentiles 0.5 % and 99.5 % (degrees): the beam fan without outliers.
    pub elevation_p005_deg: f64,
    pub elevation_p995_deg: f64,
    pub mean_reflectance: f64,
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let k = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[k]
}

pub fn scan_stats(c: &PointCloud) -> ScanStats {
    let mut ranges: Vec<f64> = Vec::with_capacity(c.len());
    let mut elev: Vec<f64> = Vec::with_capacity(c.len());
    let mut ground = 0usize;
    for p in &c.points {
        let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
        let r = (x * x + y * y + z * z).sqrt();
        if !r.is_finite() || r < 1e-6 {
            continue;
        }
        ranges.push(r);
        elev.push((z / r).asin().to_degrees());
        ground += usize::from(z < -1.5);
    }
    let n = ranges.len();
    ranges.sort_by(f64::total_cmp);
    elev.sort_by(f64::total_cmp);
    let nf = n.max(1) as f64;
    ScanStats {
        points: n,
        range_p10: percentile(&ranges, 0.1),
        range_p50: percentile(&ranges, 0.5),
        range_p90: percentile(&ranges, 0.9),
        range_max: ranges.last().copied().unwrap_or(f64::NAN),
        within_40m: ranges.iter().filter(|&&r| r <= 40.0).count() as f64 / nf,
        ground: ground as f64 / nf,
        elevation_p005_deg: percentile(&elev, 0.005),
        elevation_p995_deg: percentile(&elev, 0.995),
        mean_reflectance: c.intensity.as_ref().map_or(f64::NAN, |i| {
            i.iter().map(|&v| v as f64).sum::<f64>() / i.len().max(1) as f64
        }),
    }
}

/// Element-wise mean of several scans' statistics.
pub fn mean_stats(all: &[ScanStats]) -> ScanStats {
    let n = all.len().max(1) as f64;
    let m = |f: fn(&ScanStats) -> f64| all.iter().map(f).sum::<f64>() / n;
    ScanStats {
        points: (all.iter().map(|s| s.points).sum::<usize>() as f64 / n).round() as usize,
        range_p10: m(|s| s.range_p10),
        range_p50: m(|s| s.range_p50),
        range_p90: m(|s| s.range_p90),
        range_max: m(|s| s.range_max),
        within_40m: m(|s| s.within_40m),
        ground: m(|s| s.ground),
        elevation_p005_deg: m(|s| s.elevation_p005_deg),
        elevation_p995_deg: m(|s| s.elevation_p995_deg),
        mean_reflectance: m(|s| s.mean_reflectance),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_of_a_known_cloud() {
        // Ten points on the ground at 1..10 m, one above at 50 m.
        let mut pts: Vec<[f32; 3]> = (1..=10).map(|i| [i as f32, 0.0, -1.73]).collect();
        pts.push([50.0, 0.0, 0.0]);
        let c = PointCloud::with_intensity(pts, vec![0.5; 11]);
        let s = scan_stats(&c);
        assert_eq!(s.points, 11);
        assert!((s.ground - 10.0 / 11.0).abs() < 1e-9);
        assert!((s.within_40m - 10.0 / 11.0).abs() < 1e-9);
        assert!((s.range_max - 50.0).abs() < 1e-6);
        assert!((s.mean_reflectance - 0.5).abs() < 1e-6);
    }
}
