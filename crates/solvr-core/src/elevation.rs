//! A LiDAR's vertical field of view seen from its origin: what a map made by that LiDAR can hold.
//! The test compares z against tan(elevation)·r, so no point needs an atan2.

/// The HDL-64E's vertical field of view (degrees): KITTI's LiDAR.
pub const HDL64_ELEVATION_DEG: [f32; 2] = [-24.8, 2.0];

/// Elevations from `lo` to `hi` degrees, as the tangents the test uses.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ElevationWindow {
    tan_lo: f32,
    tan_hi: f32,
}

impl ElevationWindow {
    pub fn from_deg([lo, hi]: [f32; 2]) -> Self {
        Self {
            tan_lo: lo.to_radians().tan(),
            tan_hi: hi.to_radians().tan(),
        }
    }

    /// Whether the sensor at the origin sees `p` within the window.
    pub fn contains(&self, p: &[f32; 3]) -> bool {
        let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
        p[2] >= self.tan_lo * r && p[2] <= self.tan_hi * r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_window_is_the_beams_elevations() {
        let w = ElevationWindow::from_deg(HDL64_ELEVATION_DEG);
        let at = |deg: f32| [10.0, 0.0, 10.0 * deg.to_radians().tan()];
        assert!(w.contains(&at(1.9)) && w.contains(&at(-24.7)) && w.contains(&at(0.0)));
        assert!(!w.contains(&at(2.1)) && !w.contains(&at(-25.0)) && !w.contains(&at(40.0)));
    }
}
