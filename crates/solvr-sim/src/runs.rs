//! The two drives through the town: a mapping run, and a query run that revisits parts of it in
//! the same direction (with lateral offsets), in reverse on the other side of the street, and
//! crosses it from side streets — so revisits happen at 0–5 m, 5–20 m and beyond.

use crate::layout::{Layout, rng_for};
use crate::town::Town;
use nalgebra::{Matrix3, Vector3};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use solvr_core::{Iso3, Result, invalid};

/// LiDAR height above the road (m), as on KITTI's car.
pub const VELO_HEIGHT: f64 = 1.73;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct RunConfig {
    pub frames_mapping: usize,
    pub frames_query: usize,
    /// Mean distance between frames (m); KITTI drives ~0.8–1.2 m per frame at 10 Hz.
    pub spacing: f64,
    pub rate_hz: f64,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            frames_mapping: 400,
            frames_query: 400,
            spacing: 1.0,
            rate_hz: 10.0,
        }
    }
}

/// One drive: poses in the town frame (z up).
#[derive(Clone, Debug)]
pub struct Run {
    pub town_from_velo: Vec<Iso3>,
    pub town_from_cam: Vec<Iso3>,
    pub times: Vec<f64>,
}

impl Run {
    pub fn len(&self) -> usize {
        self.times.len()
    }
    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }
}

/// Both drives. The dataset's world frame is the mapping run's first camera (KITTI's
/// convention), shared by both runs: `world_from_cam = town_from_world⁻¹ · town_from_cam`.
#[derive(Clone, Debug)]
pub struct Runs {
    pub mapping: Run,
    pub query: Run,
    pub town_from_world: Iso3,
}

impl Runs {
    pub fn world_from_cam(&self, run: &Run) -> Vec<Iso3> {
        let w = self.town_from_world.inverse();
        run.town_from_cam.iter().map(|p| w * p).collect()
    }
}

/// A traversal of one street: from node `from`, at a lateral offset to the right of the travel
/// direction that ramps from `offset.0` to `offset.1`.
#[derive(Clone, Copy, Debug)]
struct Leg {
    edge: usize,
    from: usize,
    offset: (f64, f64),
}

impl Leg {
    /// Along `edge` from node `from` in the inner lane.
    fn inner(l: &Layout, edge: usize, from: usize) -> Leg {
        Leg {
            edge,
            from,
            offset: (inner_lane(l, edge), inner_lane(l, edge)),
        }
    }
}

pub fn plan_runs(town: &Town, cfg: &RunConfig, cam_from_velo: &Iso3) -> Result<Runs> {
    if cfg.frames_mapping == 0 {
        invalid!("the mapping run needs at least one frame");
    }
    if !(cfg.spacing > 0.0 && cfg.rate_hz > 0.0) {
        invalid!("frame spacing and rate must be positive");
    }
    let l = &town.layout;
    let mut rng = rng_for(town.seed, 10);
    // Margin for the speed variation and for the corners the curves cut.
    let need = |frames: usize| frames as f64 * cfg.spacing * 1.25 + 60.0;
    let need_m = need(cfg.frames_mapping);
    let start = pick_start(l, &mut rng);
    let mapping = walk(l, start, need_m, &mut rng, &[], |e| inner_lane(l, e));
    let mapping_run = sample(
        town,
        &mapping,
        cfg,
        cfg.frames_mapping,
        cam_from_velo,
        &mut rng,
    );
    let query_run = if cfg.frames_query > 0 {
        let q = plan_query(l, &mapping, need(cfg.frames_query), &mut rng);
        sample(town, &q, cfg, cfg.frames_query, cam_from_velo, &mut rng)
    } else {
        Run {
            town_from_velo: vec![],
            town_from_cam: vec![],
            times: vec![],
        }
    };
    let town_from_world = mapping_run.town_from_cam[0];
    Ok(Runs {
        mapping: mapping_run,
        query: query_run,
        town_from_world,
    })
}

fn inner_lane(l: &Layout, e: usize) -> f64 {
    0.5 * l.edges[e].lane_width
}

/// Offset of the centre of the outermost lane.
fn outer_lane(l: &Layout, e: usize) -> f64 {
    let e = &l.edges[e];
    (e.lanes as f64 - 0.5) * e.lane_width
}

fn pick_start(l: &Layout, rng: &mut ChaCha8Rng) -> Leg {
    let e = rng.random_range(0..l.edges.len());
    let from = if rng.random_bool(0.5) {
        l.edges[e].a
    } else {
        l.edges[e].b
    };
    Leg {
        edge: e,
        from,
        offset: (inner_lane(l, e), inner_lane(l, e)),
    }
}

fn leg_len(l: &Layout, legs: &[Leg]) -> f64 {
    legs.iter().map(|g| l.edge_length(g.edge)).sum()
}

/// A drive from `first` onwards until `need` metres: no U-turns, unvisited streets preferred,
/// streets in `avoid` avoided where possible.
fn walk(
    l: &Layout,
    first: Leg,
    need: f64,
    rng: &mut ChaCha8Rng,
    avoid: &[usize],
    offset: impl Fn(usize) -> f64,
) -> Vec<Leg> {
    let mut legs = vec![first];
    let mut used = vec![0usize; l.edges.len()];
    used[first.edge] += 1;
    while leg_len(l, &legs) < need {
        let last = *legs.last().unwrap();
        let node = l.other(last.edge, last.from);
        let next = choose_next(l, node, last.edge, &used, avoid, rng);
        used[next] += 1;
        let o = offset(next);
        legs.push(Leg {
            edge: next,
            from: node,
            offset: (o, o),
        });
    }
    legs
}

fn choose_next(
    l: &Layout,
    node: usize,
    came: usize,
    used: &[usize],
    avoid: &[usize],
    rng: &mut ChaCha8Rng,
) -> usize {
    let options: Vec<usize> = l.adjacency[node]
        .iter()
        .copied()
        .filter(|&e| e != came)
        .collect();
    if options.is_empty() {
        return came;
    }
    let score = |e: usize| used[e] * 2 + usize::from(avoid.contains(&e));
    let best = options.iter().map(|&e| score(e)).min().unwrap();
    let pool: Vec<usize> = options.into_iter().filter(|&e| score(e) == best).collect();
    pool[rng.random_range(0..pool.len())]
}

fn plan_query(l: &Layout, m: &[Leg], need: f64, rng: &mut ChaCha8Rng) -> Vec<Leg> {
    let m_edges: Vec<usize> = m.iter().map(|g| g.edge).collect();
    // The distance the frames actually cover (`need` carries a safety margin).
    let budget = ((need - 60.0) / 1.25).max(10.0);
    let (mut q, end) = drift_along(l, m, budget, rng);
    // Diverge into streets the mapping run did not take, then come back to a mapping node from
    // which the route can be driven backwards.
    let part_a = q.len();
    let mut used = vec![0usize; l.edges.len()];
    let here = detour(l, &m_edges, &mut q, &mut used);
    let dist = dijkstra(l, here);
    match return_node(l, m, &dist, end, budget) {
        Some(j) => {
            let here = drive_to(l, &mut q, here, m[j].from, &dist);
            drive_back(l, m, &mut q, here, j, budget);
        }
        None => {
            q.truncate(part_a);
            reverse_legs(l, &mut q);
        }
    }
    // Then anywhere, preferring streets the mapping run has not seen.
    if leg_len(l, &q) < need {
        let last = *q.last().unwrap();
        let node = l.other(last.edge, last.from);
        let next = choose_next(l, node, last.edge, &used, &m_edges, rng);
        let first = Leg::inner(l, next, node);
        let rest = walk(l, first, need - leg_len(l, &q), rng, &m_edges, |e| {
            inner_lane(l, e)
        });
        q.extend(rest);
    }
    q
}

/// Part A of the query: a stretch of the mapping route in the same direction, drifting across
/// the lane. Also returns the index of the first mapping leg after it.
fn drift_along(l: &Layout, m: &[Leg], budget: f64, rng: &mut ChaCha8Rng) -> (Vec<Leg>, usize) {
    let mut q: Vec<Leg> = Vec::new();
    let start = rng.random_range(0..m.len().div_ceil(3).max(1));
    let mut i = start;
    while i < m.len() && leg_len(l, &q) < 0.3 * budget {
        let e = &l.edges[m[i].edge];
        let hi = (e.lanes as f64 - 0.5) * e.lane_width + 0.4;
        let lo = (0.5 * e.lane_width - 0.8).max(0.3);
        q.push(Leg {
            offset: (rng.random_range(lo..hi), rng.random_range(lo..hi)),
            ..m[i]
        });
        i += 1;
    }
    (q, i)
}

/// Turns into a street off the mapping route at the end of `q`, if there is one; returns the
/// node where the query then is.
fn detour(l: &Layout, m_edges: &[usize], q: &mut Vec<Leg>, used: &mut [usize]) -> usize {
    let last = *q.last().unwrap();
    let node = l.other(last.edge, last.from);
    let detour = l.adjacency[node]
        .iter()
        .copied()
        .find(|e| !m_edges.contains(e) && *e != last.edge);
    let Some(e) = detour else {
        return node;
    };
    used[e] += 1;
    q.push(Leg::inner(l, e, node));
    l.other(e, node)
}

/// The mapping node to rejoin the route at (`m[j].from` for the returned `j`; the route reaches
/// it via legs `0..j`), given the distances `dist` from where the query is: close, with enough
/// of the route behind it to drive backwards. None if the nearest such node is far away.
fn return_node(l: &Layout, m: &[Leg], dist: &[f64], end: usize, budget: f64) -> Option<usize> {
    let nodes: Vec<usize> = m.iter().map(|g| g.from).collect();
    let reverse_len = |j: usize| leg_len(l, &m[..j]);
    let target = (1..nodes.len())
        .filter(|&j| dist[nodes[j]].is_finite() && j > end.min(nodes.len() - 1) / 2)
        .min_by(|&a, &b| {
            let score = |j: usize| dist[nodes[j]] + 3.0 * (0.35 * budget - reverse_len(j)).max(0.0);
            score(a).total_cmp(&score(b))
        });
    // A mapping node far away would spend the query's frames getting there.
    target.filter(|&j| dist[nodes[j]] <= 0.2 * budget && reverse_len(j) >= 0.1 * budget)
}

/// Follows the shortest path from `here` to `target` (`dist`: the distances from `here`);
/// returns the node reached.
fn drive_to(l: &Layout, q: &mut Vec<Leg>, here: usize, target: usize, dist: &[f64]) -> usize {
    let mut here = here;
    for e in path(l, here, target, dist) {
        q.push(Leg::inner(l, e, here));
        here = l.other(e, here);
    }
    here
}

/// Part B: the mapping route backwards from its node `j`, on the other side of the street (the
/// outer lane of wide streets, so some reverse revisits are 5–10 m away).
fn drive_back(l: &Layout, m: &[Leg], q: &mut Vec<Leg>, here: usize, j: usize, budget: f64) {
    let mut here = here;
    let mut k = j;
    let stop = leg_len(l, q) + 0.35 * budget;
    while k > 0 && leg_len(l, q) < stop {
        k -= 1;
        let o = outer_lane(l, m[k].edge);
        q.push(Leg {
            edge: m[k].edge,
            from: here,
            offset: (o, o),
        });
        here = l.other(m[k].edge, here);
    }
}

/// Turns round at the end of `q` and drives all of it backwards in the outer lane.
fn reverse_legs(l: &Layout, q: &mut Vec<Leg>) {
    for k in (0..q.len()).rev() {
        let g = q[k];
        let o = outer_lane(l, g.edge);
        q.push(Leg {
            edge: g.edge,
            from: l.other(g.edge, g.from),
            offset: (o, o),
        });
    }
}

fn dijkstra(l: &Layout, src: usize) -> Vec<f64> {
    let mut d = vec![f64::INFINITY; l.nodes.len()];
    let mut done = vec![false; l.nodes.len()];
    d[src] = 0.0;
    while let Some(n) = (0..l.nodes.len())
        .filter(|&n| !done[n] && d[n].is_finite())
        .min_by(|&a, &b| d[a].total_cmp(&d[b]))
    {
        done[n] = true;
        for &e in &l.adjacency[n] {
            let m = l.other(e, n);
            let nd = d[n] + l.edge_length(e);
            if nd < d[m] {
                d[m] = nd;
            }
        }
    }
    d
}

/// Edges of a shortest path `src → dst` given the distances from `src`.
fn path(l: &Layout, src: usize, dst: usize, d: &[f64]) -> Vec<usize> {
    let mut out = Vec::new();
    let mut n = dst;
    while n != src {
        let Some(&e) = l.adjacency[n]
            .iter()
            .find(|&&e| (d[l.other(e, n)] + l.edge_length(e) - d[n]).abs() < 1e-6)
        else {
            break;
        };
        out.push(e);
        n = l.other(e, n);
    }
    out.reverse();
    out
}

/// The legs as a smooth 2-D polyline (0.25 m steps): straight along each street at its offset,
/// cubic Bézier curves through the intersections (and U-turns).
fn polyline(l: &Layout, legs: &[Leg]) -> Vec<[f64; 2]> {
    let mut pts: Vec<[f64; 2]> = Vec::new();
    let seg = |g: &Leg| {
        let a = l.nodes[g.from];
        let b = l.nodes[l.other(g.edge, g.from)];
        let len = crate::layout::dist(a, b);
        let u = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        (a, u, len)
    };
    let at = |g: &Leg, s: f64| {
        let (a, u, len) = seg(g);
        let f = (s / len).clamp(0.0, 1.0);
        let o = g.offset.0 + (g.offset.1 - g.offset.0) * f;
        // Right of the travel direction: (u_y, −u_x).
        [a[0] + u[0] * s + u[1] * o, a[1] + u[1] * s - u[0] * o]
    };
    for (k, g) in legs.iter().enumerate() {
        let (_, u, len) = seg(g);
        let trim = (len / 3.0).min(9.0);
        let s0 = if k == 0 { 0.0 } else { trim };
        let s1 = if k + 1 == legs.len() { len } else { len - trim };
        let n = ((s1 - s0) / 0.25).ceil().max(1.0) as usize;
        for i in 0..=n {
            pts.push(at(g, s0 + (s1 - s0) * i as f64 / n as f64));
        }
        if let Some(h) = legs.get(k + 1) {
            let (_, v, len2) = seg(h);
            let p0 = at(g, s1);
            let p3 = at(h, (len2 / 3.0).min(9.0));
            let c = crate::layout::dist(p0, p3).max(3.0) * 0.5;
            let p1 = [p0[0] + u[0] * c, p0[1] + u[1] * c];
            let p2 = [p3[0] - v[0] * c, p3[1] - v[1] * c];
            let steps = 40;
            for i in 1..steps {
                let t = i as f64 / steps as f64;
                let b = |a: f64, b: f64, c: f64, d: f64| {
                    let s = 1.0 - t;
                    s * s * s * a + 3.0 * s * s * t * b + 3.0 * s * t * t * c + t * t * t * d
                };
                pts.push([b(p0[0], p1[0], p2[0], p3[0]), b(p0[1], p1[1], p2[1], p3[1])]);
            }
        }
    }
    pts
}

fn sample(
    town: &Town,
    legs: &[Leg],
    cfg: &RunConfig,
    frames: usize,
    cam_from_velo: &Iso3,
    rng: &mut ChaCha8Rng,
) -> Run {
    let pts = polyline(&town.layout, legs);
    let mut cum = vec![0.0];
    for w in pts.windows(2) {
        let d = crate::layout::dist(w[0], w[1]);
        cum.push(cum.last().unwrap() + d);
    }
    let total = *cum.last().unwrap();
    let at = |s: f64| {
        let s = s.clamp(0.0, total);
        let k = cum.partition_point(|&c| c < s).clamp(1, cum.len() - 1);
        let f = ((s - cum[k - 1]) / (cum[k] - cum[k - 1]).max(1e-9)).clamp(0.0, 1.0);
        crate::scene::lerp2(pts[k - 1], pts[k], f)
    };
    // Speed varies slowly, as a driver's does.
    let phase = rng.random_range(0.0..std::f64::consts::TAU);
    let velo_from_cam = cam_from_velo.inverse();
    let mut run = Run {
        town_from_velo: Vec::with_capacity(frames),
        town_from_cam: Vec::with_capacity(frames),
        times: Vec::with_capacity(frames),
    };
    let mut s = 2.0;
    let terrain = &town.layout.terrain;
    for i in 0..frames {
        let p = at(s);
        let (a, b) = (at(s - 1.0), at(s + 1.0));
        let yaw = (b[1] - a[1]).atan2(b[0] - a[0]);
        let g = terrain.gradient(p[0], p[1]);
        let fwd =
            Vector3::new(yaw.cos(), yaw.sin(), g[0] * yaw.cos() + g[1] * yaw.sin()).normalize();
        let left0 = Vector3::new(-yaw.sin(), yaw.cos(), -g[0] * yaw.sin() + g[1] * yaw.cos());
        let up = fwd.cross(&left0).normalize();
        let left = up.cross(&fwd);
        let r = Matrix3::from_columns(&[fwd, left, up]);
        let road = Vector3::new(p[0], p[1], terrain.height(p[0], p[1]));
        let t = road + up * VELO_HEIGHT;
        let town_from_velo =
            solvr_core::se3::iso_from_rt(&r, &t).expect("an orthonormal frame is a rotation");
        run.town_from_cam.push(town_from_velo * velo_from_cam);
        run.town_from_velo.push(town_from_velo);
        run.times.push(i as f64 / cfg.rate_hz);
        s += cfg.spacing * (1.0 + 0.15 * (phase + i as f64 * 0.05).sin());
    }
    run
}

/// For each query frame: the ground-plane distance to the nearest mapping frame and the heading
/// difference to it (rad, 0..π).
pub fn revisit_distances(runs: &Runs) -> Vec<(f64, f64)> {
    let m = &runs.mapping.town_from_velo;
    runs.query
        .town_from_velo
        .iter()
        .map(|q| {
            let (k, d) = m
                .iter()
                .enumerate()
                .map(|(k, p)| {
                    let dv = q.translation.vector - p.translation.vector;
                    (k, dv.x.hypot(dv.y))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap_or((0, f64::INFINITY));
            let dh = m.get(k).map_or(0.0, |p| {
                let a = solvr_core::se3::yaw(q) - solvr_core::se3::yaw(p);
                a.sin().atan2(a.cos()).abs()
            });
            (d, dh)
        })
        .collect()
}
