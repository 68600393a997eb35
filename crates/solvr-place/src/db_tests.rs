use super::*;
use nalgebra::Vector3;
use safetensors::{Dtype, tensor::TensorView};
use solvr_core::PointCloud;

fn entry(i: usize, kind: DescriptorKind) -> MapEntry {
    let cfg = ScanContextConfig::default();
    // A pole whose position depends on i makes every ScanContext different.
    // (ScanContext ignores yaw, so the entries differ in range and height.)
    let pts: Vec<[f32; 3]> = (0..10 + 5 * i)
        .map(|k| {
            [
                5.0 + 5.0 * i as f32,
                (i as f32) - 2.0,
                -1.7 + 0.2 * k as f32,
            ]
        })
        .collect();
    let sc = ScanContext::new(&PointCloud::new(pts), &cfg);
    let n_kp = i + 1;
    MapEntry {
        frame: 10 + i,
        timestamp: 0.1 * i as f64,
        world_from_velo: Iso3::new(
            Vector3::new(i as f64, 2.0 * i as f64, 0.5),
            Vector3::new(0.0, 0.0, 0.3 * i as f64),
        ),
        global: match kind {
            DescriptorKind::ScanContext => sc.ring_key(),
            DescriptorKind::Learned => vec![i as f32, 1.0, -(i as f32), 0.5],
        },
        scancontext: (kind == DescriptorKind::ScanContext).then_some(sc),
        keypoints: Keypoints {
            xyz: (0..n_kp).map(|k| [k as f32, i as f32, 1.0]).collect(),
            desc: (0..n_kp * 3).map(|v| (v + i) as f32).collect(),
            dim: 3,
            sigma: Some((0..n_kp).map(|k| k as f32 * 0.5).collect()),
        },
        structure: (0..2 * i).map(|k| [k as f32, -(i as f32), 0.5]).collect(),
    }
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = tempfile::tempdir().unwrap().keep();
    d.join(name)
}

fn build(kind: DescriptorKind, n: usize) -> MapDb {
    let mut db = MapDb::new(kind, "test/seq", &ScanContextConfig::default());
    for i in 0..n {
        db.push(entry(i, kind)).unwrap();
    }
    db
}

#[test]
fn round_trip_both_kinds() {
    for kind in [DescriptorKind::ScanContext, DescriptorKind::Learned] {
        let mut db = build(kind, 4);
        db.meta.insert("model".into(), "w.safetensors".into());
        if kind == DescriptorKind::Learned {
            db.describer.model = Some("weights/w.safetensors".into());
            db.describer.keypoints = Some(64);
        }
        let p = tmp("map.db");
        db.save(&p).unwrap();
        let back = MapDb::load(&p).unwrap();
        assert_eq!(back.describer, db.describer);
        assert_eq!(back.name, "test/seq");
        assert_eq!(back.len(), 4);
        assert_eq!(
            back.meta.get("model").map(String::as_str),
            Some("w.safetensors")
        );
        for i in 0..4 {
            let e = entry(i, kind);
            assert_eq!(back.frame(i), e.frame);
            assert_eq!(back.timestamp(i), e.timestamp);
            let d = back.world_from_velo(i).to_homogeneous() - e.world_from_velo.to_homogeneous();
            assert!(d.abs().max() < 1e-12);
            assert_eq!(back.global(i), &e.global[..]);
            assert_eq!(back.keypoints(i), e.keypoints.view());
            assert_eq!(back.structure(i), &e.structure[..]);
            assert_eq!(back.scancontext(i), e.scancontext);
        }
    }
}

#[test]
fn truncated_and_corrupt_refused() {
    let db = build(DescriptorKind::ScanContext, 3);
    let p = tmp("map.db");
    db.save(&p).unwrap();
    let bytes = std::fs::read(&p).unwrap();
    for cut in [0, 5, 20, bytes.len() / 2, bytes.len() - 1] {
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let e = MapDb::load(&p).unwrap_err().to_string();
        assert!(
            e.contains("map.db") && e.contains("not a solvr map database"),
            "cut {cut}: {e}"
        );
    }
    // A flipped byte in the JSON header.
    let mut bad = bytes.clone();
    bad[12] = b'#';
    std::fs::write(&p, &bad).unwrap();
    let e = MapDb::load(&p).unwrap_err().to_string();
    assert!(e.contains("map.db"), "{e}");
    // Another file that happens to be safetensors (no solvr metadata).
    let other = safetensors::serialize(
        vec![(
            "x",
            TensorView::new(Dtype::F32, vec![1], &[0u8; 4]).unwrap(),
        )],
        None,
    )
    .unwrap();
    std::fs::write(&p, &other).unwrap();
    let e = MapDb::load(&p).unwrap_err().to_string();
    assert!(e.contains("lacks \"format\""), "{e}");
    // A future version.
    let needle = format!("\"version\":\"{VERSION}\"");
    let needle = needle.as_bytes();
    let at = bytes
        .windows(needle.len())
        .position(|w| w == needle)
        .unwrap();
    let mut future = bytes.clone();
    future[at + needle.len() - 2] = b'7';
    std::fs::write(&p, &future).unwrap();
    let e = MapDb::load(&p).unwrap_err().to_string();
    assert!(e.contains("version 7"), "{e}");
}

#[test]
fn every_flipped_byte_is_refused() {
    for kind in [DescriptorKind::ScanContext, DescriptorKind::Learned] {
        let db = build(kind, 2);
        let p = tmp("map.db");
        db.save(&p).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let mut data_flips_caught = 0;
        for at in 0..bytes.len() {
            let mut bad = bytes.clone();
            bad[at] ^= 0x01;
            std::fs::write(&p, &bad).unwrap();
            let e = match MapDb::load(&p) {
                Ok(_) => panic!(
                    "{kind}: byte {at} of {} flipped, and the map loaded",
                    bytes.len()
                ),
                Err(e) => e.to_string(),
            };
            assert!(e.contains("map.db") && e.lines().count() == 1, "{e}");
            // The tensor bytes end the file; only the checksum tells a flip among them.
            data_flips_caught += (at >= bytes.len() - 64 && e.contains("checksum")) as usize;
        }
        assert_eq!(data_flips_caught, 64);
    }
}

#[test]
fn push_refuses_mismatch() {
    let mut db = build(DescriptorKind::Learned, 1);
    let mut e = entry(1, DescriptorKind::Learned);
    e.global.push(0.0);
    assert!(db.push(e).is_err());
    let mut e = entry(1, DescriptorKind::Learned);
    e.keypoints.desc.pop();
    assert!(db.push(e).is_err());
    let mut e = entry(1, DescriptorKind::Learned);
    e.structure[0][1] = f32::NAN;
    assert!(db.push(e).is_err());
    let mut sc = build(DescriptorKind::ScanContext, 1);
    assert!(
        sc.push(entry(1, DescriptorKind::Learned)).is_err(),
        "no ScanContext"
    );
}

#[test]
fn retrieve_learned_and_scancontext() {
    let db = build(DescriptorKind::Learned, 5);
    let q = Query {
        global: entry(3, DescriptorKind::Learned).global,
        scancontext: None,
    };
    let r = db.retrieve(&q, 3);
    assert_eq!(r[0], (3, 0.0));
    assert_eq!(r.len(), 3);
    let sc = build(DescriptorKind::ScanContext, 5);
    let e = entry(2, DescriptorKind::ScanContext);
    let q = Query {
        global: e.global,
        scancontext: e.scancontext,
    };
    let r = sc.retrieve(&q, 5);
    assert_eq!(r[0].0, 2);
    assert!(r[0].1 < 1e-5);
    assert!(r.windows(2).all(|w| w[0].1 <= w[1].1));
}
