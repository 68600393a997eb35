//! Census transform: each pixel becomes a bit string saying which neighbours are darker than it.
//! The Hamming distance between two such strings is the matching cost; it is robust to the gain
//! and exposure differences between the two cameras, which a grey-level difference is not.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Census window (width × height). Both fit in a `u64`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CensusWindow {
    /// 9×7: 62 bits, the most discriminative.
    W9x7,
    /// 7×5: 34 bits.
    W7x5,
    /// 5×5: 24 bits, the cheapest.
    W5x5,
}

impl CensusWindow {
    pub fn half_size(self) -> (usize, usize) {
        match self {
            CensusWindow::W9x7 => (4, 3),
            CensusWindow::W7x5 => (3, 2),
            CensusWindow::W5x5 => (2, 2),
        }
    }

    /// Largest Hamming distance the window can produce.
    pub fn max_cost(self) -> u32 {
        let (hw, hh) = self.half_size();
        ((2 * hw + 1) * (2 * hh + 1) - 1) as u32
    }
}

/// Census image, row-major, one `u64` per pixel. Neighbours outside the image replicate the
/// border pixel, so that the border rows still get a (weaker) descriptor rather than none.
pub fn census(data: &[u8], width: usize, height: usize, window: CensusWindow) -> Vec<u64> {
    let mut out = vec![0u64; width * height];
    census_into(data, width, height, window, &mut out);
    out
}

pub fn census_into(
    data: &[u8],
    width: usize,
    height: usize,
    window: CensusWindow,
    out: &mut [u64],
) {
    let (hw, hh) = window.half_size();
    out.par_chunks_mut(width).enumerate().for_each_init(
        || (vec![0u8; 8 * width], vec![0u8; width + 2 * hw]),
        |(planes, padded), (y, row_out)| {
            census_row(data, width, height, y, hw, hh, row_out, planes, padded);
        },
    );
}

fn census_row(
    data: &[u8],
    w: usize,
    h: usize,
    y: usize,
    hw: usize,
    hh: usize,
    out: &mut [u64],
    planes: &mut [u8],
    padded: &mut [u8],
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512bw") {
            // SAFETY: the feature was detected at run time.
            unsafe { census_row_avx512(data, w, h, y, hw, hh, out, planes, padded) };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the feature was detected at run time.
            unsafe { census_row_avx2(data, w, h, y, hw, hh, out, planes, padded) };
            return;
        }
    }
    census_row_impl(data, w, h, y, hw, hh, out, planes, padded)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx2")]
unsafe fn census_row_avx512(
    data: &[u8],
    w: usize,
    h: usize,
    y: usize,
    hw: usize,
    hh: usize,
    out: &mut [u64],
    planes: &mut [u8],
    padded: &mut [u8],
) {
    census_row_impl(data, w, h, y, hw, hh, out, planes, padded)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn census_row_avx2(
    data: &[u8],
    w: usize,
    h: usize,
    y: usize,
    hw: usize,
    hh: usize,
    out: &mut [u64],
    planes: &mut [u8],
    padded: &mut [u8],
) {
    census_row_impl(data, w, h, y, hw, hh, out, planes, padded)
}

#[inline(always)]
fn census_row_impl(
    data: &[u8],
    w: usize,
    h: usize,
    y: usize,
    hw: usize,
    hh: usize,
    out: &mut [u64],
    planes: &mut [u8],
    padded: &mut [u8],
) {
    let centre = &data[y * w..(y + 1) * w];
    planes.fill(0);
    // Bits are gathered eight at a time into byte planes (64 u8 lanes per AVX-512 compare
    // instead of 8 u64 lanes), then interleaved into the u64 descriptors.
    let mut bit = 0usize;
    // A padded copy of the neighbour row (`padded`) lets the inner loop run branch-free.
    for dy in -(hh as isize)..=(hh as isize) {
        let yn = (y as isize + dy).clamp(0, h as isize - 1) as usize;
        let row = &data[yn * w..(yn + 1) * w];
        padded[hw..hw + w].copy_from_slice(row);
        for i in 0..hw {
            padded[i] = row[0];
            padded[hw + w + i] = row[w - 1];
        }
        for dx in -(hw as isize)..=(hw as isize) {
            if dx == 0 && dy == 0 {
                continue;
            }
            let start = (hw as isize + dx) as usize;
            let n = &padded[start..start + w];
            let plane = &mut planes[(bit / 8) * w..(bit / 8 + 1) * w];
            let b = (bit % 8) as u32;
            for ((o, &c), &v) in plane.iter_mut().zip(centre).zip(n) {
                *o |= ((v < c) as u8) << b;
            }
            bit += 1;
        }
    }
    out.fill(0);
    for k in 0..bit.div_ceil(8) {
        let plane = &planes[k * w..(k + 1) * w];
        for (o, &v) in out.iter_mut().zip(plane) {
            *o |= (v as u64) << (8 * k);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bits_count_darker_neighbours() {
        // A bright centre pixel in a dark image: every neighbour is darker → all bits set.
        let (w, h) = (11, 9);
        let mut img = vec![10u8; w * h];
        img[4 * w + 5] = 200;
        for win in [CensusWindow::W9x7, CensusWindow::W7x5, CensusWindow::W5x5] {
            let c = census(&img, w, h, win);
            assert_eq!(c[4 * w + 5].count_ones(), win.max_cost());
            // A dark pixel next to it sees exactly one brighter neighbour → no bit for it.
            assert_eq!(c[4 * w + 4].count_ones(), 0);
        }
    }
}
