//! Colour-mapped disparity for looking at results.

/// RGB of a disparity map: near (large d) red, far blue, invalid black. `max_d` sets the scale.
pub fn disparity_rgb(disp: &[f32], max_d: f32) -> Vec<u8> {
    let mut out = Vec::with_capacity(disp.len() * 3);
    for &d in disp {
        if d.is_finite() && max_d > 0.0 {
            out.extend_from_slice(&jet((d / max_d).clamp(0.0, 1.0)));
        } else {
            out.extend_from_slice(&[0, 0, 0]);
        }
    }
    out
}

/// The classic "jet" ramp, `t` ∈ [0, 1]: blue → cyan → yellow → red.
pub fn jet(t: f32) -> [u8; 3] {
    let f = |o: f32| ((1.5 - (4.0 * t - o).abs()).clamp(0.0, 1.0) * 255.0) as u8;
    [f(3.0), f(2.0), f(1.0)]
}

#[cfg(test)]
mod tests {
    #[test]
    fn ends_of_the_ramp() {
        let rgb = super::disparity_rgb(&[0.0, 10.0, f32::NAN], 10.0);
        assert!(rgb[2] > 100 && rgb[0] == 0, "far is blue");
        assert!(rgb[3] > 100 && rgb[5] == 0, "near is red");
        assert_eq!(&rgb[6..9], &[0, 0, 0]);
    }
}
