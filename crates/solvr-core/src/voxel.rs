//! Voxel keys and voxel downsampling.

use crate::PointCloud;
use rustc_hash::FxHashMap;

/// ⌊x⌋ as an integer, exact for |x| < 2³¹ (saturating beyond, NaN → 0, as `as i32` does).
///
/// `f32::floor` is a call into libm on the baseline x86-64 target (no SSE4.1 `roundss`); in the
/// fusion's per-voxel loops that call alone took ~9 % of the submap stage.
#[inline(always)]
pub fn floor_i32(x: f32) -> i32 {
    let t = x as i32;
    t.saturating_sub((x < t as f32) as i32)
}

/// Integer voxel coordinates of a point at voxel size `voxel`.
#[inline]
pub fn voxel_key(p: &[f32; 3], voxel: f32) -> [i32; 3] {
    let inv = 1.0 / voxel;
    [
        floor_i32(p[0] * inv),
        floor_i32(p[1] * inv),
        floor_i32(p[2] * inv),
    ]
}

/// Centre of the voxel with key `k`.
#[inline]
pub fn voxel_centre(k: &[i32; 3], voxel: f32) -> [f32; 3] {
    [
        (k[0] as f32 + 0.5) * voxel,
        (k[1] as f32 + 0.5) * voxel,
        (k[2] as f32 + 0.5) * voxel,
    ]
}

/// One point per occupied voxel: the centroid of the points that fall in it (and the mean
/// intensity). The output order is the order in which voxels are first met, so the result is
/// deterministic for a given input.
pub fn voxel_downsample(cloud: &PointCloud, voxel: f32) -> PointCloud {
    assert!(voxel > 0.0, "voxel size must be positive");
    let mut index: FxHashMap<[i32; 3], usize> = FxHashMap::default();
    let mut sums: Vec<([f64; 3], f64, u32)> = Vec::new();
    for (i, p) in cloud.points.iter().enumerate() {
        if !p.iter().all(|v| v.is_finite()) {
            continue;
        }
        let k = voxel_key(p, voxel);
        let slot = *index.entry(k).or_insert_with(|| {
            sums.push(([0.0; 3], 0.0, 0));
            sums.len() - 1
        });
        let s = &mut sums[slot];
        for a in 0..3 {
            s.0[a] += p[a] as f64;
        }
        s.1 += cloud.intensity.as_ref().map_or(0.0, |v| v[i] as f64);
        s.2 += 1;
    }
    let points = sums
        .iter()
        .map(|(s, _, n)| {
            let n = *n as f64;
            [(s[0] / n) as f32, (s[1] / n) as f32, (s[2] / n) as f32]
        })
        .collect();
    let intensity = cloud.intensity.as_ref().map(|_| {
        sums.iter()
            .map(|(_, i, n)| (*i / *n as f64) as f32)
            .collect()
    });
    PointCloud { points, intensity }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_i32_matches_floor() {
        let mut xs = vec![
            0.0f32, -0.0, 1.0, -1.0, 0.5, -0.5, 1e-7, -1e-7, 7.999_999, -7.999_999,
        ];
        xs.extend((-2000..2000).map(|i| i as f32 * 0.173_1));
        xs.extend((-50..50).map(|i| i as f32));
        xs.extend([
            3e9,
            -3e9,
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
        ]);
        for x in xs {
            assert_eq!(floor_i32(x), x.floor() as i32, "x = {x}");
        }
    }

    #[test]
    fn downsample_merges_voxel() {
        let c = PointCloud::new(vec![
            [0.01, 0.01, 0.01],
            [0.03, 0.03, 0.03],
            [1.0, 1.0, 1.0],
        ]);
        let d = voxel_downsample(&c, 0.1);
        assert_eq!(d.len(), 2);
        assert!((d.points[0][0] - 0.02).abs() < 1e-6);
        assert_eq!(voxel_key(&[-0.01, 0.0, 0.19], 0.1), [-1, 0, 1]);
    }
}
