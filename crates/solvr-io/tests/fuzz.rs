//! Property tests: valid files of every format solvr-io reads (clouds, PNG, calib, times,
//! poses), then mutated (bytes flipped or set, cut, inserted, tokens replaced, header counts
//! edited). A reader must never panic and must return either a clean one-line error or a valid
//! result; a header whose count alone was changed must be refused.

mod common;
use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::Config;
use solvr_core::{Gray8, Iso3, PointCloud};
use solvr_io::{is_sane_point, read_cloud};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};

const CLOUD_CASES: u32 = 3000;
const TEXT_CASES: u32 = 1500;

fn config(cases: u32) -> Config {
    Config {
        cases,
        // No regression files beside the sources, and no warning that none can be found.
        failure_persistence: None,
        ..Config::default()
    }
}

#[derive(Clone, Debug)]
enum CountEdit {
    Delta(i8),
    Value(u64),
}

#[derive(Clone, Debug)]
enum Mutation {
    Flip(Index, u8),
    Set(Index, u8),
    Truncate(Index),
    Insert(Index, Vec<u8>),
    Token(Index, Index),
    Count(CountEdit),
}

const NASTY: [&str; 12] = [
    "nan",
    "inf",
    "-inf",
    "-0",
    "1e309",
    "-1",
    "",
    "x",
    "18446744073709551615",
    "18446744073709551616",
    "4000000000",
    "0",
];

fn count_edit() -> impl Strategy<Value = CountEdit> {
    prop_oneof![
        (-3i8..=3).prop_map(CountEdit::Delta),
        any::<u64>().prop_map(CountEdit::Value),
        prop_oneof![
            Just(0u64),
            Just(u64::MAX),
            Just(4_000_000_000),
            Just(1 << 32)
        ]
        .prop_map(CountEdit::Value),
    ]
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<Index>(), 0u8..8).prop_map(|(i, b)| Mutation::Flip(i, b)),
        (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Mutation::Set(i, b)),
        any::<Index>().prop_map(Mutation::Truncate),
        (any::<Index>(), prop::collection::vec(any::<u8>(), 1..24))
            .prop_map(|(i, b)| Mutation::Insert(i, b)),
        (any::<Index>(), any::<Index>()).prop_map(|(i, t)| Mutation::Token(i, t)),
        count_edit().prop_map(Mutation::Count),
    ]
}

fn mutations() -> impl Strategy<Value = Vec<Mutation>> {
    prop::collection::vec(mutation(), 1..4)
}

/// Replaces the number after each of `keys` (e.g. `element vertex `) with `to`.
fn set_count(bytes: &mut Vec<u8>, keys: &[&str], to: &str) {
    for key in keys {
        let Some(at) = bytes.windows(key.len()).position(|w| w == key.as_bytes()) else {
            continue;
        };
        let start = at + key.len();
        let end = start
            + bytes[start..]
                .iter()
                .take_while(|b| b.is_ascii_digit())
                .count();
        bytes.splice(start..end, to.bytes());
    }
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation, keys: &[&str], n: usize) {
    let len = bytes.len();
    match m {
        Mutation::Flip(i, b) if len > 0 => bytes[i.index(len)] ^= 1 << b,
        Mutation::Set(i, v) if len > 0 => bytes[i.index(len)] = *v,
        Mutation::Truncate(i) => bytes.truncate(i.index(len + 1)),
        Mutation::Insert(i, b) => {
            let at = i.index(len + 1);
            bytes.splice(at..at, b.iter().copied());
        }
        Mutation::Token(i, t) => {
            let spans: Vec<(usize, usize)> = token_spans(bytes);
            if !spans.is_empty() {
                let (s, e) = spans[i.index(spans.len())];
                bytes.splice(s..e, NASTY[t.index(NASTY.len())].bytes());
            }
        }
        Mutation::Count(c) => {
            let to = match c {
                CountEdit::Delta(d) => (n as i64 + *d as i64).max(0).to_string(),
                CountEdit::Value(v) => v.to_string(),
            };
            set_count(bytes, keys, &to);
        }
        _ => {}
    }
}

fn token_spans(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut start = None;
    for (k, b) in bytes.iter().enumerate() {
        match (b.is_ascii_whitespace(), start) {
            (false, None) => start = Some(k),
            (true, Some(s)) => {
                out.push((s, k));
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push((s, bytes.len()));
    }
    out
}

/// The count the mutations leave in the header when they only edited it, if they did.
fn count_only(muts: &[Mutation], n: usize) -> Option<u64> {
    let mut k = None;
    for m in muts {
        let Mutation::Count(c) = m else { return None };
        k = Some(match c {
            CountEdit::Delta(d) => (n as i64 + *d as i64).max(0) as u64,
            CountEdit::Value(v) => *v,
        });
    }
    k
}

fn cloud() -> impl Strategy<Value = PointCloud> {
    // x ≥ 1 keeps every binary row non-zero, so cut-off rows never pass for zero padding.
    let point = (1f32..100.0, -100f32..100.0, -50f32..50.0, 0f32..1.0);
    (prop::collection::vec(point, 0..40), any::<bool>()).prop_map(|(v, with_i)| {
        let pts = v.iter().map(|p| [p.0, p.1, p.2]).collect();
        match with_i {
            true => PointCloud::with_intensity(pts, v.iter().map(|p| p.3).collect()),
            false => PointCloud::new(pts),
        }
    })
}

/// A file in this test's scratch folder (made once, not per case).
fn scratch(name: &str, file: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("solvr-io-it-fuzz-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(file)
}

/// Reads `bytes` through a new file, removed after. Rewriting one file in place would make
/// ext4 flush it to disk each time (its truncate-and-rewrite safeguard): most of a case's time.
fn via_file<T>(
    test: &str,
    file: &str,
    bytes: &[u8],
    read: impl FnOnce(&Path) -> T,
) -> (PathBuf, T) {
    static SEQ: AtomicUsize = AtomicUsize::new(0);
    let p = scratch(
        test,
        &format!("{}-{file}", SEQ.fetch_add(1, Ordering::Relaxed)),
    );
    std::fs::write(&p, bytes).unwrap();
    let r = read(&p);
    std::fs::remove_file(&p).unwrap();
    (p, r)
}

const POOL: usize = 24;

/// Files made by the crate's writers, once per test: they sync to disk, too slow per case.
fn pool<T: Send + Sync>(
    cell: &'static OnceLock<Vec<T>>,
    make: impl Fn(usize) -> T,
) -> &'static [T] {
    cell.get_or_init(|| (0..POOL).map(make).collect())
}

/// Cloud `k` of the pools: sizes 0 to 46, every other one with intensity.
fn pool_cloud(k: usize) -> PointCloud {
    let pts = (0..k * 2)
        .map(|j| {
            let f = (j * 7 + k) as f32;
            [1.0 + f * 0.37, (f * 1.3).sin() * 80.0, -f * 0.05]
        })
        .collect();
    match k % 2 {
        0 => PointCloud::new(pts),
        _ => PointCloud::with_intensity(pts, (0..k * 2).map(|j| j as f32 / 50.0).collect()),
    }
}

/// The bytes `write` leaves in `file`, for each pool index.
fn written(name: &str, k: usize, write: impl Fn(&Path)) -> Vec<u8> {
    let p = scratch(name, &format!("base{k}"));
    write(&p);
    let b = std::fs::read(&p).unwrap();
    std::fs::remove_file(&p).unwrap();
    b
}

/// A clean error is one line naming the file; a valid cloud has sane points only.
fn check_cloud(path: &Path, r: &solvr_core::Result<PointCloud>) -> Result<(), TestCaseError> {
    match r {
        Ok(c) => {
            prop_assert!(c.points.iter().all(is_sane_point));
            prop_assert!(c.intensity.as_ref().is_none_or(|i| i.len() == c.len()));
        }
        Err(e) => {
            let s = e.to_string();
            prop_assert_eq!(s.lines().count(), 1, "{}", s);
            let name = path.file_name().unwrap().to_string_lossy();
            prop_assert!(s.contains(name.as_ref()), "{}", s);
        }
    }
    Ok(())
}

/// A PLY with the vertices and a face element after them (list lengths from `faces`).
fn ply_bytes(c: &PointCloud, enc: usize, faces: &[u8]) -> Vec<u8> {
    let fmt = ["ascii", "binary_little_endian", "binary_big_endian"][enc];
    let mut b = format!(
        "ply\nformat {fmt} 1.0\ncomment fuzz\nelement vertex {}\nproperty float x\n\
         property double y\nproperty float z\n{}element face {}\n\
         property list uchar int vertex_indices\nend_header\n",
        c.len(),
        if c.intensity.is_some() {
            "property uchar intensity\n"
        } else {
            ""
        },
        faces.len()
    )
    .into_bytes();
    let num = |b: &mut Vec<u8>, v: f64, size: usize| match (enc, size) {
        (0, _) => b.extend(format!("{v} ").bytes()),
        (1, 1) | (2, 1) => b.push(v as u8),
        (1, 4) => b.extend((v as f32).to_le_bytes()),
        (2, 4) => b.extend((v as f32).to_be_bytes()),
        (1, _) => b.extend(v.to_le_bytes()),
        _ => b.extend(v.to_be_bytes()),
    };
    for (k, p) in c.points.iter().enumerate() {
        num(&mut b, p[0] as f64, 4);
        num(&mut b, p[1] as f64, 8);
        num(&mut b, p[2] as f64, 4);
        if let Some(i) = &c.intensity {
            num(&mut b, (i[k] * 255.0).round() as f64, 1);
        }
        if enc == 0 {
            b.push(b'\n');
        }
    }
    for &f in faces {
        let int = |b: &mut Vec<u8>, v: i32| match enc {
            0 => b.extend(format!("{v} ").bytes()),
            1 => b.extend(v.to_le_bytes()),
            _ => b.extend(v.to_be_bytes()),
        };
        num(&mut b, f as f64, 1);
        (0..f as i32).for_each(|v| int(&mut b, v));
        if enc == 0 {
            b.push(b'\n');
        }
    }
    b
}

/// What a PLY from `ply_bytes` reads back as (intensity quantised to a byte).
fn ply_expect(c: &PointCloud) -> PointCloud {
    let mut e = c.clone();
    if let Some(i) = &mut e.intensity {
        i.iter_mut().for_each(|v| *v = (*v * 255.0).round());
    }
    e
}

fn pcd_ascii(c: &PointCloud) -> Vec<u8> {
    let n = c.len();
    let mut s = format!(
        "# .PCD v0.7\nVERSION .7\nFIELDS x y z\nSIZE 4 4 8\nTYPE F F F\nCOUNT 1 1 1\n\
         WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n"
    );
    for p in &c.points {
        s.push_str(&format!("{} {} {}\n", p[0], p[1], p[2]));
    }
    s.into_bytes()
}

proptest! {
    #![proptest_config(config(CLOUD_CASES))]

    #[test]
    fn ply_survives_mutation(
        c in cloud(),
        enc in 0usize..3,
        faces in prop::collection::vec(0u8..5, 0..4),
        muts in mutations(),
    ) {
        let mut b = ply_bytes(&c, enc, &faces);
        let (_, r) = via_file("ply", "m.ply", &b, read_cloud);
        prop_assert_eq!(r.unwrap(), ply_expect(&c));
        for m in &muts {
            apply(&mut b, m, &["element vertex "], c.len());
        }
        let (p, r) = via_file("ply", "m.ply", &b, read_cloud);
        check_cloud(&p, &r)?;
        // Binary lists after the vertices could by chance absorb a shifted vertex count.
        if let Some(k) = count_only(&muts, c.len()).filter(|_| faces.is_empty() || enc == 0) {
            prop_assert_eq!(r.is_ok(), k == c.len() as u64, "count {} of {}", k, c.len());
        }
    }

    #[test]
    fn pcd_survives_mutation(
        c in cloud(),
        pick in any::<Index>(),
        data in 0usize..3,
        muts in mutations(),
    ) {
        static BIN: OnceLock<Vec<(PointCloud, Vec<u8>)>> = OnceLock::new();
        static LZF: OnceLock<Vec<(PointCloud, Vec<u8>)>> = OnceLock::new();
        let make = |compressed: bool| move |k| {
            let c = pool_cloud(k);
            let b = written("pcd", k, |p| match compressed {
                false => solvr_io::pcd::write_pcd(p, &c).unwrap(),
                true => solvr_io::pcd::write_pcd_compressed(p, &c).unwrap(),
            });
            (c, b)
        };
        let (c, mut b) = match data {
            0 => {
                let b = pcd_ascii(&c);
                (PointCloud::new(c.points), b)
            }
            1 => pool(&BIN, make(false))[pick.index(POOL)].clone(),
            _ => pool(&LZF, make(true))[pick.index(POOL)].clone(),
        };
        let (_, r) = via_file("pcd", "m.pcd", &b, read_cloud);
        prop_assert_eq!(&r.unwrap(), &c);
        for m in &muts {
            apply(&mut b, m, &["WIDTH ", "POINTS "], c.len());
        }
        let (p, r) = via_file("pcd", "m.pcd", &b, read_cloud);
        check_cloud(&p, &r)?;
        if let Some(k) = count_only(&muts, c.len()) {
            prop_assert_eq!(r.is_ok(), k == c.len() as u64, "count {} of {}", k, c.len());
        }
    }

    #[test]
    fn bin_survives_mutation(pick in any::<Index>(), muts in mutations()) {
        static BIN: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
        let base = pool(&BIN, |k| {
            written("bin", k, |p| solvr_io::bin::write_bin(p, &pool_cloud(k)).unwrap())
        });
        let mut b = base[pick.index(POOL)].clone();
        for m in &muts {
            apply(&mut b, m, &[], 0);
        }
        let (p, r) = via_file("bin", "m.bin", &b, read_cloud);
        check_cloud(&p, &r)?;
        let whole = !b.is_empty() && b.len() % 16 == 0;
        prop_assert_eq!(r.is_ok(), whole);
        if let Ok(back) = r {
            prop_assert!(back.len() <= b.len() / 16);
        }
    }
}

fn check_text<T>(path: &Path, r: &solvr_core::Result<T>) -> Result<(), TestCaseError> {
    if let Err(e) = r {
        let s = e.to_string();
        prop_assert_eq!(s.lines().count(), 1, "{}", s);
        let name = path.file_name().unwrap().to_string_lossy();
        prop_assert!(s.contains(name.as_ref()), "{}", s);
    }
    Ok(())
}

fn finite_pose(p: &Iso3) -> bool {
    p.to_homogeneous().iter().all(|v| v.is_finite())
}

fn pose(k: usize, a: f64) -> Iso3 {
    let f = k as f64;
    Iso3::new(
        nalgebra::Vector3::new(a * f, -2.0 * f, 0.1),
        nalgebra::Vector3::new(0.01 * f, a, -0.2),
    )
}

proptest! {
    #![proptest_config(config(TEXT_CASES))]

    #[test]
    fn calib_survives_mutation(pick in any::<Index>(), muts in mutations()) {
        static CALIB: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
        let base = pool(&CALIB, |k| {
            let mut c = common::calib();
            (c.fx, c.fy, c.baseline) = (300.0 + 50.0 * k as f64, 301.5, 0.1 + 0.03 * k as f64);
            written("calib", k, |p| solvr_io::kitti::write_calib(p, &c).unwrap())
        });
        let mut bytes = base[pick.index(POOL)].clone();
        for m in &muts {
            apply(&mut bytes, m, &["P0: "], 0);
        }
        let (p, r) = via_file("calib", "calib.txt", &bytes, solvr_io::kitti::read_calib);
        check_text(&p, &r)?;
        if let Ok((k, _)) = r {
            prop_assert!(k.fx > 0.0 && k.fy > 0.0 && k.cx.is_finite() && k.cy.is_finite());
            prop_assert!(k.baseline > 0.0 && k.baseline.is_finite());
            prop_assert!(finite_pose(&k.cam_from_velo));
        }
    }

    #[test]
    fn times_survive_mutation(pick in any::<Index>(), muts in mutations()) {
        static TIMES: OnceLock<Vec<(usize, Vec<u8>)>> = OnceLock::new();
        let base = pool(&TIMES, |k| {
            let t: Vec<f64> = (0..k).map(|j| j as f64 * 0.1037 + k as f64).collect();
            (k, written("times", k, |p| solvr_io::kitti::write_times(p, &t).unwrap()))
        });
        let (n, mut bytes) = base[pick.index(POOL)].clone();
        for m in &muts {
            apply(&mut bytes, m, &[], n);
        }
        let (p, r) = via_file("times", "times.txt", &bytes, solvr_io::kitti::read_times);
        check_text(&p, &r)?;
        if let Ok(v) = r {
            prop_assert!(v.iter().all(|x| x.is_finite()));
            prop_assert!(v.windows(2).all(|w| w[1] > w[0]));
        }
    }

    #[test]
    fn poses_survive_mutation(pick in any::<Index>(), muts in mutations()) {
        static POSES: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
        let base = pool(&POSES, |k| {
            let poses: Vec<Iso3> = (0..k / 2).map(|j| pose(j, k as f64 / 30.0 - 0.4)).collect();
            written("poses", k, |p| match k % 2 {
                0 => solvr_io::trajectory::write_kitti(p, &poses).unwrap(),
                _ => {
                    let stamped: Vec<(f64, Iso3)> =
                        poses.iter().enumerate().map(|(j, q)| (j as f64 * 0.1, *q)).collect();
                    solvr_io::trajectory::write_tum(p, &stamped).unwrap()
                }
            })
        });
        let mut bytes = base[pick.index(POOL)].clone();
        for m in &muts {
            apply(&mut bytes, m, &[], 0);
        }
        let (p, r) = via_file("poses", "poses.txt", &bytes, solvr_io::trajectory::read_trajectory);
        check_text(&p, &r)?;
        if let Ok(v) = r {
            prop_assert!(v.iter().all(|(t, q)| t.is_none_or(f64::is_finite) && finite_pose(q)));
        }
    }
}

/// PNG `k` of the pool: 8-bit grey, 16-bit grey or RGB, 1–7 × 1–8 pixels.
fn pool_png(p: &Path, k: usize) {
    let (w, h) = (1 + k % 7, 1 + k / 3);
    let v = |j: usize| (j * 37 + k) as u8;
    match k % 3 {
        0 => solvr_io::png::write_gray8(p, &Gray8::new(w, h, (0..w * h).map(v).collect())),
        1 => {
            let d: Vec<u16> = (0..w * h).map(|j| (j * 4099 + k) as u16).collect();
            solvr_io::png::write_gray16(p, w, h, &d)
        }
        _ => solvr_io::png::write_rgb8(p, w, h, &(0..3 * w * h).map(v).collect::<Vec<u8>>()),
    }
    .unwrap()
}

proptest! {
    #![proptest_config(config(CLOUD_CASES))]

    #[test]
    fn png_survives_mutation(pick in any::<Index>(), muts in mutations()) {
        static PNGS: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
        let base = pool(&PNGS, |k| written("png", k, |p| pool_png(p, k)));
        let mut bytes = base[pick.index(POOL)].clone();
        for m in &muts {
            apply(&mut bytes, m, &[], 0);
        }
        let (p, (r8, r16)) = via_file("png", "image.png", &bytes, |p| {
            (solvr_io::png::read_gray8(p), solvr_io::png::read_gray16(p))
        });
        check_text(&p, &r8)?;
        check_text(&p, &r16)?;
        if let Ok(g) = r8 {
            prop_assert_eq!(g.data.len(), g.width * g.height);
        }
        if let Ok((w, h, d)) = r16 {
            prop_assert_eq!(d.len(), w * h);
        }
    }
}

/// The CRC-32 of a PNG chunk (type and data).
fn png_crc(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 == 1 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A header that declares 60000 × 60000 pixels (7.2 GB at 16 bits), with a valid checksum, is
/// refused before it is allocated.
#[test]
fn a_png_declaring_a_huge_image_is_refused_not_allocated() {
    let mut bytes = written("png-huge", 0, |p| pool_png(p, 1));
    // IHDR: length (4) and type (4) after the 8-byte signature, then width and height.
    bytes[16..20].copy_from_slice(&60000u32.to_be_bytes());
    bytes[20..24].copy_from_slice(&60000u32.to_be_bytes());
    let crc = png_crc(&bytes[12..29]);
    bytes[29..33].copy_from_slice(&crc.to_be_bytes());
    let (p, (r8, r16)) = via_file("png-huge", "huge.png", &bytes, |p| {
        (solvr_io::png::read_gray8(p), solvr_io::png::read_gray16(p))
    });
    for e in [r8.err(), r16.err()] {
        let e = e.expect("refused").to_string();
        assert!(e.contains("huge.png") && e.lines().count() == 1, "{e}");
        // The decoder's memory limit refused it, not a checksum: the header was valid.
        assert!(e.contains("limit"), "{e}");
    }
    assert!(!p.exists(), "the scratch file is removed");
}
