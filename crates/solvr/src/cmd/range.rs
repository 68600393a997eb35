//! Argument parsers that refuse a value outside its accepted range before any work starts: a
//! voxel of 1e-6 m would allocate without bound, a depth cut of 0 m yields an empty cloud, and
//! both used to run to the end and exit 0.

/// A finite number in `lo..=hi`.
pub fn within<T>(lo: T, hi: T) -> impl Fn(&str) -> Result<T, String> + Clone + Send + Sync
where
    T: std::str::FromStr + PartialOrd + std::fmt::Display + Copy + Send + Sync + 'static,
{
    move |s: &str| {
        let v: T = s
            .trim()
            .parse()
            .map_err(|_| format!("`{s}` is not a number"))?;
        // NaN compares false both ways, so it is refused here too.
        if v >= lo && v <= hi {
            Ok(v)
        } else {
            Err(format!("{s} is outside the accepted range {lo}..={hi}"))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_out_of_range_non_finite_and_garbage() {
        let voxel = within(0.02f32, 2.0);
        assert_eq!(voxel("0.1"), Ok(0.1));
        assert_eq!(voxel("2"), Ok(2.0));
        for bad in ["1e-6", "1e9", "nan", "inf", "-0.1", "x"] {
            assert!(voxel(bad).is_err(), "{bad}");
        }
        let count = within(1usize, 10_000);
        assert!(count("0").is_err() && count("-1").is_err());
        assert_eq!(count("128"), Ok(128));
    }
}
