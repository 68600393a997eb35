use super::*;
use candle_core::{Device, Var};
use nalgebra::{Translation3, UnitQuaternion, Vector3};

fn t64(v: &[f64], shape: (usize, usize)) -> Tensor {
    Tensor::from_vec(v.to_vec(), shape, &Device::Cpu).unwrap()
}

fn scalar(t: &Tensor) -> f64 {
    t.to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap()
}

/// Central finite differences of `f` at `x` against its autograd gradient.
fn check_grad(x: &Tensor, f: &dyn Fn(&Tensor) -> Tensor) {
    let var = Var::from_tensor(x).unwrap();
    let loss = f(var.as_tensor());
    let grads = loss.backward().unwrap();
    let g: Vec<f64> = grads
        .get(var.as_tensor())
        .expect("gradient reaches the input")
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let base: Vec<f64> = x.flatten_all().unwrap().to_vec1().unwrap();
    let h = 1e-6;
    let mut max_err: f64 = 0.0;
    let mut max_g: f64 = 0.0;
    for k in 0..base.len() {
        let mut p = base.clone();
        p[k] += h;
        let mut m = base.clone();
        m[k] -= h;
        let fp = scalar(&f(&Tensor::from_vec(p, x.shape(), &Device::Cpu).unwrap()));
        let fm = scalar(&f(&Tensor::from_vec(m, x.shape(), &Device::Cpu).unwrap()));
        let fd = (fp - fm) / (2.0 * h);
        max_err = max_err.max((fd - g[k]).abs());
        max_g = max_g.max(g[k].abs());
    }
    assert!(max_g > 1e-3, "gradient is trivially zero");
    assert!(
        max_err < 1e-5 * (1.0 + max_g),
        "max |fd − autograd| = {max_err}"
    );
}

fn iso(yaw: f64, t: [f64; 3]) -> Iso3 {
    Iso3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    )
}

fn rel(
    pos: &'static [(usize, usize)],
    neg: &'static [(usize, usize)],
) -> impl Fn(usize, usize) -> Relation {
    move |a, c| {
        if pos.contains(&(a, c)) {
            Relation::Positive
        } else if neg.contains(&(a, c)) {
            Relation::Negative
        } else {
            Relation::Neither
        }
    }
}

#[test]
fn triplet_hand_computed() {
    // a0 = (0,0): positive c0 at 1, negatives c1 at 0.5 (hardest) and c2 at 3 → 1 − 0.5 + 0.2 = 0.7.
    // a1 = (3,0): positive c2 at 0, negative c0 at 2 → max(0, −1.8) = 0, not averaged in.
    let a = t64(&[0.0, 0.0, 3.0, 0.0], (2, 2));
    let c = t64(&[1.0, 0.0, 0.0, 0.5, 3.0, 0.0], (3, 2));
    let r = rel(&[(0, 0), (1, 2)], &[(0, 1), (0, 2), (1, 0)]);
    let (l, s) = triplet_loss(&a, &c, &r, 0.2).unwrap();
    assert!((scalar(&l) - 0.7).abs() < 1e-9, "{}", scalar(&l));
    assert_eq!(
        s,
        TripletStats {
            triplets: 2,
            nonzero: 1
        }
    );
    // No negatives at all: no triplets, a zero loss that still back-propagates.
    let (l, s) = triplet_loss(&a, &c, &rel(&[(0, 0)], &[]), 0.2).unwrap();
    assert_eq!(scalar(&l), 0.0);
    assert_eq!(s.triplets, 0);
    l.backward().unwrap();
}

#[test]
fn triplet_finite_differences() {
    let c = t64(&[1.0, 0.2, 0.1, 0.6, 2.5, -0.4, 0.3, 0.9], (4, 2));
    let a = t64(&[0.1, 0.05, 2.9, 0.1], (2, 2));
    let r = rel(&[(0, 0), (0, 3), (1, 2)], &[(0, 1), (1, 0), (1, 1)]);
    check_grad(&a, &|x| triplet_loss(x, &c, &r, 0.2).unwrap().0);
    check_grad(&c, &|x| triplet_loss(&a, x, &r, 0.2).unwrap().0);
}

#[test]
fn descriptor_hand_computed() {
    // Anchor keypoint 0 lands 0.1 m from scan keypoint 0 (matched); anchor 1 is 5 m from any.
    let kp_a = t64(&[0.0, 0.0, 0.0, 10.0, 0.0, 0.0], (2, 3));
    let kp_p = t64(&[0.1, 0.0, 0.0, 5.0, 0.0, 0.0], (2, 3));
    let la = t64(&[0.6, 0.8, 1.0, 0.0], (2, 2));
    let lp = t64(&[1.0, 0.0, 0.0, 1.0], (2, 2));
    let (l, n) = descriptor_loss(&kp_a, &la, &kp_p, &lp, &Iso3::identity(), 0.5, 4.0).unwrap();
    assert_eq!(n, 1);
    let s = 4f64.exp();
    let (z0, z1) = (0.6 * s, 0.8 * s);
    let want = -(z0 - (z0.exp() + z1.exp()).ln());
    assert!((scalar(&l) - want).abs() < 1e-9, "{} vs {want}", scalar(&l));
    // The transform decides the matching: moving the submap by +5 m in x pairs anchor 0 with
    // scan keypoint 1 (the "wrong" descriptor, lower loss since l_a·l_p1 = 0.8).
    let (l, n) =
        descriptor_loss(&kp_a, &la, &kp_p, &lp, &iso(0.0, [5.0, 0.0, 0.0]), 0.5, 4.0).unwrap();
    assert_eq!(n, 1);
    let want = -(z1 - (z0.exp() + z1.exp()).ln());
    assert!((scalar(&l) - want).abs() < 1e-9);
}

#[test]
fn descriptor_finite_differences() {
    let kp_a = t64(&[0.0, 0.0, 0.0, 3.0, 1.0, 0.0, -2.0, 0.5, 0.2], (3, 3));
    let t = iso(0.3, [1.0, -0.5, 0.0]);
    let moved: Vec<f64> = transform_points(&kp_a, &t)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let mut kp_p = moved.clone();
    kp_p[0] += 0.1;
    kp_p.extend([9.0, 9.0, 0.0]);
    let kp_p = t64(&kp_p, (4, 3));
    let la = t64(&[0.2, 0.3, -0.1, 0.5, 0.1, 0.4, -0.3, 0.2, 0.25], (3, 3));
    let lp = t64(
        &[
            0.3, -0.2, 0.1, 0.1, 0.4, 0.2, 0.2, 0.1, -0.3, 0.05, 0.05, 0.3,
        ],
        (4, 3),
    );
    // β = 1 keeps the softmax away from saturation so the differences are informative.
    check_grad(&la, &|x| {
        descriptor_loss(&kp_a, x, &kp_p, &lp, &t, 0.5, 1.0)
            .unwrap()
            .0
    });
    check_grad(&lp, &|x| {
        descriptor_loss(&kp_a, &la, &kp_p, x, &t, 0.5, 1.0)
            .unwrap()
            .0
    });
}

#[test]
fn chamfer_hand_computed() {
    // a: (0,0,0) σ 1, (4,0,0) σ 0.5; p: (0,1,0) σ 3, (4,0,2) σ 1.5 (identity transform).
    // a→p: d = 1, σ̄ = 2; d = 2, σ̄ = 1. p→a: d = 1, σ̄ = 2; d = 2, σ̄ = 1.
    let kp_a = t64(&[0.0, 0.0, 0.0, 4.0, 0.0, 0.0], (2, 3));
    let kp_p = t64(&[0.0, 1.0, 0.0, 4.0, 0.0, 2.0], (2, 3));
    let sa = Tensor::new(&[1.0f64, 0.5], &Device::Cpu).unwrap();
    let sp = Tensor::new(&[3.0f64, 1.5], &Device::Cpu).unwrap();
    let l = chamfer_loss(&kp_a, &sa, &kp_p, &sp, &Iso3::identity()).unwrap();
    let one_way = ((2f64.ln() + 0.5) + (0.0 + 2.0)) / 2.0;
    assert!((scalar(&l) - one_way).abs() < 1e-6, "{}", scalar(&l));
    // The same pair expressed with the submap moved away and T bringing it back: same loss.
    let t = iso(1.0, [3.0, -2.0, 0.5]);
    let kp_a_far = transform_points(&kp_a, &t.inverse()).unwrap();
    let l2 = chamfer_loss(&kp_a_far, &sa, &kp_p, &sp, &t).unwrap();
    assert!((scalar(&l2) - one_way).abs() < 1e-6);
}

#[test]
fn chamfer_finite_differences() {
    let t = iso(-0.4, [0.5, 0.2, 0.1]);
    let kp_a = t64(&[0.0, 0.1, 0.0, 2.0, 1.0, 0.3, -1.5, 0.5, 0.2], (3, 3));
    let kp_p = t64(
        &[0.3, 0.5, 0.0, 2.5, 0.2, 0.1, -1.0, -1.0, 0.4, 4.0, 3.0, 0.0],
        (4, 3),
    );
    let sa = Tensor::new(&[0.5f64, 1.2, 0.8], &Device::Cpu).unwrap();
    let sp = Tensor::new(&[0.7f64, 0.3, 1.1, 0.9], &Device::Cpu).unwrap();
    check_grad(&kp_a, &|x| chamfer_loss(x, &sa, &kp_p, &sp, &t).unwrap());
    check_grad(&kp_p, &|x| chamfer_loss(&kp_a, &sa, x, &sp, &t).unwrap());
    check_grad(&sa, &|x| chamfer_loss(&kp_a, x, &kp_p, &sp, &t).unwrap());
    check_grad(&sp, &|x| chamfer_loss(&kp_a, &sa, &kp_p, x, &t).unwrap());
}

#[test]
fn point_to_point_hand_computed_and_gradient() {
    let inputs = [[3.0f32, 4.0, 0.0], [10.0, 0.0, 0.0], [0.0, 0.0, 7.0]];
    // (0,0,0) → nearest (3,4,0) at 5; (10,0,1) → (10,0,0) at 1; mean 3.
    let kp = t64(&[0.0, 0.0, 0.0, 10.0, 0.0, 1.0], (2, 3));
    let l = point_to_point_loss(&kp, &inputs).unwrap();
    assert!((scalar(&l) - 3.0).abs() < 1e-6);
    let kp = t64(&[0.5, 1.0, 0.2, 9.0, 0.3, 1.0, 0.2, 0.1, 5.0], (3, 3));
    check_grad(&kp, &|x| point_to_point_loss(x, &inputs).unwrap());
    assert_eq!(scalar(&point_to_point_loss(&kp, &[]).unwrap()), 0.0);
}

#[test]
fn info_nce_is_low_when_pairs_match_masks_non_negatives_and_has_gradients() {
    // Three anchors, three scans on the unit circle; anchor i's pair is scan i.
    let unit = |a: f64| [a.cos(), a.sin()];
    let a: Vec<f64> = [0.0, 2.0, 4.0].iter().flat_map(|&t| unit(t)).collect();
    let c_same: Vec<f64> = [0.0, 2.0, 4.0].iter().flat_map(|&t| unit(t)).collect();
    let c_swapped: Vec<f64> = [2.0, 0.0, 4.0].iter().flat_map(|&t| unit(t)).collect();
    let all = |_: usize, _: usize| true;
    let l = |c: &[f64], neg: &dyn Fn(usize, usize) -> bool| {
        scalar(
            &info_nce_loss(
                &t64(&a, (3, 2)),
                &t64(c, (3, 2)),
                None,
                &[0, 1, 2],
                neg,
                0.1,
            )
            .unwrap(),
        )
    };
    let (good, bad) = (l(&c_same, &all), l(&c_swapped, &all));
    assert!(good < 0.05 && bad > 5.0, "{good} {bad}");
    // With every other scan masked out, nothing is left to confuse: the loss is 0.
    let none = |_: usize, _: usize| false;
    assert!(l(&c_swapped, &none).abs() < 1e-9);
    // A memory of descriptors adds negatives: a memory entry equal to anchor 0 raises its loss.
    let mem = t64(&unit(0.0), (1, 2));
    let with = scalar(
        &info_nce_loss(
            &t64(&a, (3, 2)),
            &t64(&c_same, (3, 2)),
            Some(&mem),
            &[0, 1, 2],
            &all,
            0.1,
        )
        .unwrap(),
    );
    assert!(with > good + 0.1, "{with} vs {good}");
    check_grad(&t64(&a, (3, 2)), &|x| {
        info_nce_loss(x, &t64(&c_swapped, (3, 2)), None, &[0, 1, 2], &all, 0.5).unwrap()
    });
    check_grad(&t64(&c_swapped, (3, 2)), &|x| {
        info_nce_loss(&t64(&a, (3, 2)), x, None, &[0, 1, 2], &all, 0.5).unwrap()
    });
}
