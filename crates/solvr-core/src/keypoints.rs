//! Keypoints of one cloud with their descriptors: what a describer produces, the map database
//! stores and registration matches. One type for all three; the database lends a borrowed view
//! ([`KeypointsRef`]) of its memory-mapped arrays, so registering against a map entry copies
//! nothing.

/// Keypoints of one cloud, owned.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Keypoints {
    pub xyz: Vec<[f32; 3]>,
    /// Row-major N × `dim`.
    pub desc: Vec<f32>,
    pub dim: usize,
    /// Per-keypoint uncertainty (small = salient), when the extractor gives one.
    pub sigma: Option<Vec<f32>>,
}

/// Keypoints of one cloud, borrowed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KeypointsRef<'a> {
    pub xyz: &'a [[f32; 3]],
    /// Row-major N × `dim`.
    pub desc: &'a [f32],
    pub dim: usize,
    pub sigma: Option<&'a [f32]>,
}

impl Keypoints {
    pub fn len(&self) -> usize {
        self.xyz.len()
    }

    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }

    pub fn view(&self) -> KeypointsRef<'_> {
        KeypointsRef {
            xyz: &self.xyz,
            desc: &self.desc,
            dim: self.dim,
            sigma: self.sigma.as_deref(),
        }
    }

    /// True when the arrays agree in length.
    pub fn is_consistent(&self) -> bool {
        self.view().is_consistent()
    }

    pub fn row(&self, i: usize) -> &[f32] {
        &self.desc[i * self.dim..(i + 1) * self.dim]
    }

    /// The subset `idx`, in that order.
    pub fn select(&self, idx: &[usize]) -> Keypoints {
        self.view().select(idx)
    }
}

impl<'a> KeypointsRef<'a> {
    pub fn len(&self) -> usize {
        self.xyz.len()
    }

    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }

    /// True when the arrays agree in length.
    pub fn is_consistent(&self) -> bool {
        self.dim > 0
            && self.desc.len() == self.xyz.len() * self.dim
            && self.sigma.is_none_or(|s| s.len() == self.xyz.len())
    }

    pub fn row(&self, i: usize) -> &'a [f32] {
        &self.desc[i * self.dim..(i + 1) * self.dim]
    }

    /// The subset `idx`, in that order, owned.
    pub fn select(&self, idx: &[usize]) -> Keypoints {
        Keypoints {
            xyz: idx.iter().map(|&i| self.xyz[i]).collect(),
            desc: idx
                .iter()
                .flat_map(|&i| self.row(i).iter().copied())
                .collect(),
            dim: self.dim,
            sigma: self.sigma.map(|s| idx.iter().map(|&i| s[i]).collect()),
        }
    }

    pub fn to_keypoints(&self) -> Keypoints {
        Keypoints {
            xyz: self.xyz.to_vec(),
            desc: self.desc.to_vec(),
            dim: self.dim,
            sigma: self.sigma.map(<[f32]>::to_vec),
        }
    }
}

impl<'a> From<&'a Keypoints> for KeypointsRef<'a> {
    fn from(k: &'a Keypoints) -> Self {
        k.view()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_view_selects_and_copies_what_the_owner_holds() {
        let k = Keypoints {
            xyz: vec![[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]],
            desc: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            dim: 2,
            sigma: Some(vec![0.3, 0.1, 0.2]),
        };
        let v = k.view();
        assert!(v.is_consistent() && v.len() == 3);
        assert_eq!(v.row(1), &[3.0, 4.0]);
        assert_eq!(v.to_keypoints(), k);
        let s = k.select(&[2, 0]);
        assert_eq!(s.desc, vec![5.0, 6.0, 1.0, 2.0]);
        assert_eq!(s.sigma, Some(vec![0.2, 0.3]));
        let bad = Keypoints {
            desc: vec![1.0],
            ..k.clone()
        };
        assert!(!bad.is_consistent());
    }
}
