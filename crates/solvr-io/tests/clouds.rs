//! Point-cloud files: writing by extension, and readers that refuse lying headers, short or
//! long bodies and hostile counts with a one-line error naming the file and the byte.

mod common;
use common::tmpdir;
use solvr_core::PointCloud;
use solvr_io::{MAX_COORD_M, read_cloud, write_cloud};
use std::path::{Path, PathBuf};

fn err(p: &Path) -> String {
    match read_cloud(p) {
        Ok(c) => panic!(
            "{}: expected an error, read {} points",
            p.display(),
            c.len()
        ),
        Err(e) => e.to_string(),
    }
}

fn one_line(e: &str, must: &[&str]) {
    assert_eq!(e.lines().count(), 1, "not one line: {e}");
    for m in must {
        assert!(e.contains(m), "`{e}` lacks `{m}`");
    }
}

fn cloud(n: usize) -> PointCloud {
    let pts = (0..n)
        .map(|k| {
            [
                k as f32 * 0.25 - 40.0,
                (k % 13) as f32,
                -1.5 + (k % 5) as f32 * 0.1,
            ]
        })
        .collect();
    PointCloud::with_intensity(pts, (0..n).map(|k| (k % 100) as f32 / 100.0).collect())
}

/// The KITTI raw scan of frame 0 when `SOLVR_DATA` is set (the 123 397 points), a
/// synthetic scan otherwise.
fn scan() -> PointCloud {
    match std::env::var_os("SOLVR_DATA") {
        Some(d) => {
            let p = PathBuf::from(d).join(
                "kitti-raw/2011_09_26/2011_09_26_drive_0005_sync/velodyne_points/data/0000000000.bin",
            );
            let c = solvr_io::bin::read_bin(&p).unwrap();
            assert_eq!(c.len(), 123_397);
            c
        }
        None => cloud(5000),
    }
}

fn replace_once(bytes: &[u8], from: &str, to: &str) -> Vec<u8> {
    let at = bytes
        .windows(from.len())
        .position(|w| w == from.as_bytes())
        .unwrap_or_else(|| panic!("no `{from}`"));
    [&bytes[..at], to.as_bytes(), &bytes[at + from.len()..]].concat()
}

#[test]
fn write_cloud_by_extension() {
    let dir = tmpdir("write-cloud");
    let c = cloud(300);
    for ext in ["ply", "pcd", "bin", "PLY"] {
        let p = dir.join(format!("c.{ext}"));
        write_cloud(&p, &c).unwrap();
        assert_eq!(read_cloud(&p).unwrap(), c, "{ext}");
    }
    let plain = PointCloud::new(c.points.clone());
    for ext in ["ply", "pcd"] {
        let p = dir.join(format!("plain.{ext}"));
        write_cloud(&p, &plain).unwrap();
        assert_eq!(read_cloud(&p).unwrap(), plain, "{ext}");
    }
    let p = dir.join("plain.bin");
    write_cloud(&p, &plain).unwrap();
    let back = read_cloud(&p).unwrap();
    assert_eq!(back.points, plain.points);
    assert_eq!(back.intensity, Some(vec![0.0; 300]));

    let head = std::fs::read(dir.join("plain.pcd")).unwrap();
    let head = String::from_utf8_lossy(&head[..200]);
    assert!(
        head.contains(
            "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 300\nHEIGHT 1\n\
             VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 300\nDATA binary\n"
        ),
        "{head}"
    );
    assert_eq!(
        std::fs::metadata(dir.join("c.bin")).unwrap().len(),
        300 * 16
    );

    for bad in ["c.xyz", "c.txt", "c"] {
        let p = dir.join(bad);
        let e = write_cloud(&p, &c).unwrap_err().to_string();
        one_line(&e, &[bad, ".ply", ".pcd", ".bin"]);
        assert!(!p.exists());
    }
    let e = write_cloud(&dir.join("nowhere/c.ply"), &c)
        .unwrap_err()
        .to_string();
    one_line(&e, &["nowhere/c.ply"]);
    // Atomic: the old file survives a refused write, and no temporary is left behind.
    let mut broken = c.clone();
    broken.intensity.as_mut().unwrap().pop();
    assert!(write_cloud(&dir.join("c.ply"), &broken).is_err());
    assert_eq!(read_cloud(&dir.join("c.ply")).unwrap(), c);
    let stray: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(stray.is_empty(), "{stray:?}");
}

#[test]
fn hostile_counts_fail_cleanly() {
    let dir = tmpdir("hostile");
    let ply = |fmt: &str, count: &str| {
        let mut b = format!(
            "ply\nformat {fmt} 1.0\nelement vertex {count}\nproperty float x\n\
             property float y\nproperty float z\nend_header\n"
        )
        .into_bytes();
        b.extend_from_slice(b"1 2 3\n456789");
        b
    };
    for (name, bytes) in [
        (
            "max.ply",
            ply("binary_little_endian", "18446744073709551615"),
        ),
        ("4e9.ply", ply("binary_little_endian", "4000000000")),
        ("4e9be.ply", ply("binary_big_endian", "4000000000")),
        ("4e9a.ply", ply("ascii", "4000000000")),
        ("max-a.ply", ply("ascii", "18446744073709551615")),
        ("over.ply", ply("ascii", "18446744073709551616")),
    ] {
        let p = dir.join(name);
        std::fs::write(&p, &bytes).unwrap();
        let e = err(&p);
        one_line(&e, &[name]);
        assert!(e.contains("byte") || e.contains("count"), "{e}");
    }
    let pcd = |data: &str, n: &str| {
        let mut b = format!(
            "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\n\
             HEIGHT 1\nPOINTS {n}\nDATA {data}\n"
        )
        .into_bytes();
        b.resize(b.len() + 24, b'1');
        b
    };
    for (name, bytes) in [
        ("4e9.pcd", pcd("binary", "4000000000")),
        ("4e9a.pcd", pcd("ascii", "4000000000")),
        ("4e9c.pcd", pcd("binary_compressed", "4000000000")),
        ("max.pcd", pcd("binary", "18446744073709551615")),
    ] {
        let p = dir.join(name);
        std::fs::write(&p, &bytes).unwrap();
        one_line(&err(&p), &[name, "byte"]);
    }
    // A field COUNT that would make rows of 2^64 values.
    let p = dir.join("count.pcd");
    let b = replace_once(
        &pcd("binary", "1"),
        "COUNT 1 1 1",
        "COUNT 1 1 18446744073709551615",
    );
    std::fs::write(&p, b).unwrap();
    one_line(&err(&p), &["count.pcd"]);
}

#[test]
fn miscounting_headers_are_errors() {
    let dir = tmpdir("miscount");
    let c = scan();
    let n = c.len();
    let (ply, pcd) = (dir.join("s.ply"), dir.join("s.pcd"));
    write_cloud(&ply, &c).unwrap();
    write_cloud(&pcd, &c).unwrap();
    let pb = std::fs::read(&ply).unwrap();
    let cb = std::fs::read(&pcd).unwrap();
    for k in [1000, n - 1] {
        std::fs::write(
            &ply,
            replace_once(&pb, &format!("vertex {n}\n"), &format!("vertex {k}\n")),
        )
        .unwrap();
        one_line(&err(&ply), &["s.ply", "byte", "under-count"]);
        let edited = replace_once(&cb, &format!("WIDTH {n}\n"), &format!("WIDTH {k}\n"));
        std::fs::write(
            &pcd,
            replace_once(&edited, &format!("POINTS {n}\n"), &format!("POINTS {k}\n")),
        )
        .unwrap();
        one_line(&err(&pcd), &["s.pcd", "byte", "under-count"]);
    }
    std::fs::write(
        &ply,
        replace_once(
            &pb,
            &format!("vertex {n}\n"),
            &format!("vertex {}\n", n + 1),
        ),
    )
    .unwrap();
    one_line(
        &err(&ply),
        &["s.ply", "file ends early", &format!("byte {}", pb.len())],
    );
    // POINTS alone edited disagrees with WIDTH × HEIGHT.
    std::fs::write(
        &pcd,
        replace_once(&cb, &format!("POINTS {n}\n"), "POINTS 1000\n"),
    )
    .unwrap();
    one_line(&err(&pcd), &["s.pcd:10:", "WIDTH × HEIGHT"]);

    // Short bodies and trailing bytes.
    std::fs::write(&ply, &pb[..pb.len() - 3]).unwrap();
    one_line(
        &err(&ply),
        &["file ends early", &format!("byte {}", pb.len() - 3)],
    );
    std::fs::write(&ply, [&pb[..], b"\n"].concat()).unwrap();
    one_line(
        &err(&ply),
        &[&format!("byte {}", pb.len()), "1 bytes after"],
    );
    std::fs::write(&pcd, &cb[..cb.len() - 1]).unwrap();
    one_line(&err(&pcd), &["file ends early"]);
    std::fs::write(&pcd, [&cb[..], &[0, 7]].concat()).unwrap();
    one_line(
        &err(&pcd),
        &[&format!("byte {}", cb.len()), "2 bytes after"],
    );
    // Old PCL wrote binary files a page longer than the data, zero-filled: that passes.
    std::fs::write(&pcd, [&cb[..], &[0; 4000]].concat()).unwrap();
    assert_eq!(read_cloud(&pcd).unwrap().len(), n);
}

#[test]
fn ascii_files_count_their_rows() {
    let dir = tmpdir("ascii");
    let p = dir.join("a.ply");
    let head = |nv: usize, nf: usize| {
        format!(
            "ply\nformat ascii 1.0\nelement vertex {nv}\nproperty float x\nproperty float y\n\
             property float z\nelement face {nf}\nproperty list uchar int vertex_indices\n\
             end_header\n"
        )
    };
    let body = "1 2 3\n4 5 6\n\n3 0 1 0\n";
    std::fs::write(&p, head(2, 1) + body).unwrap();
    assert_eq!(
        read_cloud(&p).unwrap().points,
        vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]
    );
    // Header lines 1-9; rows at lines 10, 11 and 13 (bytes 154, 160, 167).
    std::fs::write(&p, head(1, 1) + body).unwrap();
    one_line(&err(&p), &["a.ply: byte 167:", "line 13", "under-count"]);
    std::fs::write(&p, head(2, 2) + body).unwrap();
    one_line(
        &err(&p),
        &["a.ply: byte 175:", "file ends after 1 of the 2 `face` rows"],
    );
    std::fs::write(&p, head(3, 1) + body).unwrap();
    one_line(&err(&p), &["a.ply:13:", "expected 3 values"]);
    std::fs::write(&p, head(2, 1) + "1 2 3 4\n4 5 6\n3 0 1 0\n").unwrap();
    one_line(&err(&p), &["a.ply:10:", "expected 3 values"]);

    let p = dir.join("a.pcd");
    let head = |n: usize| {
        format!(
            "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\n\
             HEIGHT 1\nPOINTS {n}\nDATA ascii\n"
        )
    };
    std::fs::write(&p, head(2) + "1 2 3\n4 5 6\n").unwrap();
    assert_eq!(read_cloud(&p).unwrap().len(), 2);
    std::fs::write(&p, head(1) + "1 2 3\n4 5 6\n").unwrap();
    one_line(&err(&p), &["a.pcd: byte", "line 11", "under-count"]);
    std::fs::write(&p, head(3) + "1.00 2.00 3.00\n4.00 5.00 6.00\n").unwrap();
    one_line(
        &err(&p),
        &["a.pcd: byte", "file ends after 2 of the 3 points"],
    );
    // Rows that cannot fit in what follows the header are refused before reading any.
    std::fs::write(&p, head(3) + "1 2 3\n4 5 6\n").unwrap();
    one_line(
        &err(&p),
        &["a.pcd: byte 95:", "3 points of 3 values", "cannot hold"],
    );
}

#[test]
fn binary_ply_with_faces_is_walked() {
    let dir = tmpdir("faces");
    let p = dir.join("m.ply");
    let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\n\
                  property float y\nproperty float z\nelement face 2\n\
                  property list uchar int vertex_indices\nend_header\n"
        .to_vec();
    for v in [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    for face in [[0i32, 1, 0], [1, 0, 1]] {
        b.push(3);
        for i in face {
            b.extend_from_slice(&i.to_le_bytes());
        }
    }
    std::fs::write(&p, &b).unwrap();
    assert_eq!(read_cloud(&p).unwrap().len(), 2);
    std::fs::write(&p, &b[..b.len() - 1]).unwrap();
    one_line(&err(&p), &["m.ply: byte", "`face` row 1", "vertex_indices"]);
    let huge = replace_once(&b, "face 2", "face 4000000000");
    std::fs::write(&p, huge).unwrap();
    one_line(&err(&p), &["m.ply: byte", "4000000000 `face` rows"]);
    let mut b2 = b.clone();
    let list = b2.len() - 13;
    b2[list] = 200;
    std::fs::write(&p, b2).unwrap();
    one_line(&err(&p), &["m.ply: byte", "`face` row 1"]);
}

/// One rule in every reader: non-finite points and points beyond `MAX_COORD_M` are dropped.
#[test]
fn every_reader_drops_the_same_points() {
    let dir = tmpdir("drop");
    let good = [[1.0, 2.0, 3.0], [-MAX_COORD_M, 0.5, MAX_COORD_M]];
    let bad = [
        [f32::NAN, 0.0, 0.0],
        [0.0, f32::INFINITY, 0.0],
        [0.0, 0.0, f32::NEG_INFINITY],
        [MAX_COORD_M * 1.01, 0.0, 0.0],
        [0.0, -1e30, 0.0],
    ];
    let all: Vec<[f32; 3]> = [good[0], bad[0], bad[1], good[1], bad[2], bad[3], bad[4]].to_vec();
    let mixed = PointCloud::with_intensity(all.clone(), (0..7).map(|k| k as f32).collect());
    let expect = PointCloud::with_intensity(good.to_vec(), vec![0.0, 3.0]);
    for ext in ["ply", "pcd", "bin"] {
        let p = dir.join(format!("m.{ext}"));
        write_cloud(&p, &mixed).unwrap();
        assert_eq!(read_cloud(&p).unwrap(), expect, "{ext}");
    }
    let p = dir.join("z.pcd");
    solvr_io::pcd::write_pcd_compressed(&p, &mixed).unwrap();
    assert_eq!(read_cloud(&p).unwrap(), expect);
    let rows: String = all
        .iter()
        .enumerate()
        .map(|(k, q)| format!("{} {} {} {k}\n", q[0], q[1], q[2]))
        .collect();
    let p = dir.join("a.ply");
    std::fs::write(
        &p,
        format!(
            "ply\nformat ascii 1.0\nelement vertex 7\nproperty float x\nproperty float y\n\
             property float z\nproperty float intensity\nend_header\n{rows}"
        ),
    )
    .unwrap();
    assert_eq!(read_cloud(&p).unwrap(), expect);
    let p = dir.join("a.pcd");
    std::fs::write(
        &p,
        format!(
            "VERSION .7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n\
             WIDTH 7\nHEIGHT 1\nPOINTS 7\nDATA ascii\n{rows}"
        ),
    )
    .unwrap();
    assert_eq!(read_cloud(&p).unwrap(), expect);
}

/// `crates/solvr-lab/bench/io/pcd_interop.py`'s reference cloud, rebuilt from its formula.
fn interop_reference() -> PointCloud {
    let (pts, intensity) = (0..1500)
        .map(|k| {
            let i = k as f64;
            let p = [
                ((i * 0.37).sin() * 20.0 + i * 0.01) as f32,
                ((i * 0.11).cos() * 15.0) as f32,
                ((k % 17) as f64 * 0.25 - 1.0) as f32,
            ];
            (p, ((k % 101) as f64 / 100.0) as f32)
        })
        .unzip();
    PointCloud::with_intensity(pts, intensity)
}

/// A `binary_compressed` PCD written by Open3D 0.20
/// (`crates/solvr-lab/bench/io/pcd_interop.py write`): PCL's layout as a real build writes it, not
/// as this crate's writer understands it.
#[test]
fn reads_binary_compressed_pcd_written_by_open3d() {
    let fixture =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/open3d-binary-compressed.pcd");
    let got = read_cloud(&fixture).unwrap();
    let want = interop_reference();
    assert_eq!(got.len(), want.len());
    let worst = got
        .points
        .iter()
        .zip(&want.points)
        .flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs()))
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-5, "worst coordinate error {worst}");
    let gi = got.intensity.as_ref().expect("intensity field read");
    let wi = want.intensity.as_ref().unwrap();
    assert!(gi.iter().zip(wi).all(|(a, b)| (a - b).abs() < 1e-6));
    // Round trip through this crate's writer gives the same cloud back.
    let again = tmpdir("open3d-pcd").join("again.pcd");
    solvr_io::pcd::write_pcd_compressed(&again, &got).unwrap();
    assert_eq!(read_cloud(&again).unwrap().points, got.points);
}
