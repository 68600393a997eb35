//! Speckle removal: small connected blobs of similar disparity are almost always mismatches
//! (repetitive texture, reflections); OpenCV's filterSpeckles on NaN-marked float disparities.

/// Invalidates (NaN) every 4-connected region of at most `max_size` pixels whose neighbours
/// differ by at most `max_diff`. Two buffers of `w·h` for the whole image, none per pixel.
pub fn filter_speckles(disp: &mut [f32], w: usize, h: usize, max_size: usize, max_diff: f32) {
    if max_size == 0 || w == 0 || h == 0 {
        return;
    }
    let n = w * h;
    // 0 = not visited yet; otherwise 1 + region index.
    let mut labels = vec![0u32; n];
    let mut stack: Vec<u32> = Vec::with_capacity(n.min(1 << 16));
    let mut small: Vec<bool> = Vec::new();
    for i in 0..n {
        if !disp[i].is_finite() {
            continue;
        }
        if labels[i] != 0 {
            if small[labels[i] as usize - 1] {
                disp[i] = f32::NAN;
            }
            continue;
        }
        // Raster order reaches a region first at its first pixel, so the whole region is
        // labelled here and its later pixels are handled by the branch above.
        small.push(false);
        let label = small.len() as u32;
        labels[i] = label;
        stack.clear();
        stack.push(i as u32);
        let mut count = 0usize;
        while let Some(q) = stack.pop() {
            count += 1;
            let q = q as usize;
            let dq = disp[q];
            let (x, y) = (q % w, q / w);
            let mut visit = |r: usize| {
                if labels[r] == 0 {
                    let dr = disp[r];
                    if dr.is_finite() && (dr - dq).abs() <= max_diff {
                        labels[r] = label;
                        stack.push(r as u32);
                    }
                }
            };
            if x > 0 {
                visit(q - 1);
            }
            if x + 1 < w {
                visit(q + 1);
            }
            if y > 0 {
                visit(q - w);
            }
            if y + 1 < h {
                visit(q + w);
            }
        }
        if count <= max_size {
            small[label as usize - 1] = true;
            disp[i] = f32::NAN;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn removes_small_blobs_keeps_large() {
        let (w, h) = (20, 10);
        let mut d = vec![10.0f32; w * h];
        // A 2×2 blob at disparity 30 inside a large region at 10.
        for y in 4..6 {
            for x in 4..6 {
                d[y * w + x] = 30.0;
            }
        }
        filter_speckles(&mut d, w, h, 10, 1.0);
        assert!(d[4 * w + 4].is_nan() && d[5 * w + 5].is_nan());
        assert_eq!(d[0], 10.0);
        assert_eq!(d.iter().filter(|v| v.is_nan()).count(), 4);
    }
}
