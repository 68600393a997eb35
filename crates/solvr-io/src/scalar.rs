//! The numeric types PLY and PCD store, and their decoding.

use std::fmt;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    pub fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    pub fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }

    pub fn from_ply(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    /// PCD's `TYPE` letter and `SIZE`.
    pub fn from_pcd(ty: &str, size: usize) -> Option<Scalar> {
        Some(match (ty, size) {
            ("F", 4) => Scalar::F32,
            ("F", 8) => Scalar::F64,
            ("U", 1) => Scalar::U8,
            ("U", 2) => Scalar::U16,
            ("U", 4) => Scalar::U32,
            ("I", 1) => Scalar::I8,
            ("I", 2) => Scalar::I16,
            ("I", 4) => Scalar::I32,
            _ => return None,
        })
    }

    /// The value at `off`, or `None` when it would run past the end of `bytes`.
    pub fn read(self, bytes: &[u8], off: usize, little: bool) -> Option<f64> {
        let b = bytes.get(off..off.checked_add(self.size())?)?;
        macro_rules! num {
            ($t:ty) => {{
                let a = b.try_into().ok()?;
                if little {
                    <$t>::from_le_bytes(a) as f64
                } else {
                    <$t>::from_be_bytes(a) as f64
                }
            }};
        }
        Some(match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => num!(i16),
            Scalar::U16 => num!(u16),
            Scalar::I32 => num!(i32),
            Scalar::U32 => num!(u32),
            Scalar::F32 => num!(f32),
            Scalar::F64 => num!(f64),
        })
    }
}

impl fmt::Display for Scalar {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Scalar::I8 => "int8",
            Scalar::U8 => "uint8",
            Scalar::I16 => "int16",
            Scalar::U16 => "uint16",
            Scalar::I32 => "int32",
            Scalar::U32 => "uint32",
            Scalar::F32 => "float32",
            Scalar::F64 => "float64",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_within_bounds_only() {
        let b = [0x01, 0x02, 0xff, 0xff];
        assert_eq!(Scalar::U16.read(&b, 0, true), Some(513.0));
        assert_eq!(Scalar::U16.read(&b, 0, false), Some(258.0));
        assert_eq!(Scalar::I16.read(&b, 2, true), Some(-1.0));
        assert_eq!(Scalar::I8.read(&b, 3, true), Some(-1.0));
        assert_eq!(Scalar::U32.read(&b, 1, true), None);
        assert_eq!(Scalar::F64.read(&b, usize::MAX, true), None);
        assert_eq!(Scalar::from_pcd("F", 4), Some(Scalar::F32));
        assert_eq!(Scalar::from_pcd("F", 2), None);
    }
}
