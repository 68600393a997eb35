//! A minimal 8-bit greyscale image, so that stages exchange pixels without an image-crate type.

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Gray8 {
    pub width: usize,
    pub height: usize,
    /// Row-major, `width * height` bytes.
    pub data: Vec<u8>,
}

impl Gray8 {
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Self {
        assert_eq!(
            data.len(),
            width * height,
            "Gray8: data length must be width·height"
        );
        Self {
            width,
            height,
            data,
        }
    }

    pub fn zeros(width: usize, height: usize) -> Self {
        Self::new(width, height, vec![0; width * height])
    }

    #[inline]
    pub fn at(&self, u: usize, v: usize) -> u8 {
        self.data[v * self.width + u]
    }
}
