//! The street network and the terrain: a jittered grid of streets (so intersections meet at
//! uneven angles), some inner edges removed (T-junctions, merged blocks), a ring road, and an outer
//! ring of blocks so the town does not end at the last street.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Size and character of a procedural town. `Default` is a town of 4×3 inner blocks
/// (about 400 m × 330 m with the outskirts).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default)]
pub struct TownConfig {
    /// Blocks between the ring-road's streets, along x and y.
    pub blocks_x: usize,
    pub blocks_y: usize,
    /// Block size range (m, kerb-line spacing before jitter).
    pub block_min: f64,
    pub block_max: f64,
    /// Node position jitter (m): skews the intersections.
    pub jitter: f64,
    /// Probability that an inner street edge is left out (T-junctions, merged blocks).
    pub remove_edge_prob: f64,
    /// Maximum overall road gradient (rise over run) of the terrain tilt.
    pub max_gradient: f64,
    /// Amplitude (m) of the terrain's rolling hills.
    pub hill_amplitude: f64,
    /// Terrain mesh cell (m).
    pub terrain_cell: f64,
}

impl Default for TownConfig {
    fn default() -> Self {
        Self {
            blocks_x: 4,
            blocks_y: 3,
            block_min: 50.0,
            block_max: 85.0,
            jitter: 6.0,
            remove_edge_prob: 0.2,
            max_gradient: 0.03,
            hill_amplitude: 1.5,
            terrain_cell: 2.5,
        }
    }
}

/// Smooth terrain: a tilt and two rolling waves. Gradients stay below ~5 %.
#[derive(Clone, Debug, Serialize)]
pub struct Terrain {
    tilt: [f64; 2],
    waves: [[f64; 4]; 2],
}

impl Terrain {
    fn random(rng: &mut ChaCha8Rng, cfg: &TownConfig) -> Terrain {
        let dir = rng.random_range(0.0..std::f64::consts::TAU);
        let g = rng.random_range(0.0..=cfg.max_gradient.max(0.0));
        let mut waves = [[0.0; 4]; 2];
        for w in &mut waves {
            let a = cfg.hill_amplitude * rng.random_range(0.3..1.0);
            let wl = rng.random_range(150.0..300.0);
            let th = rng.random_range(0.0..std::f64::consts::TAU);
            let k = std::f64::consts::TAU / wl;
            *w = [
                a,
                k * th.cos(),
                k * th.sin(),
                rng.random_range(0.0..std::f64::consts::TAU),
            ];
        }
        Terrain {
            tilt: [g * dir.cos(), g * dir.sin()],
            waves,
        }
    }

    /// Ground height (m) at (x, y) of the town frame.
    pub fn height(&self, x: f64, y: f64) -> f64 {
        let mut h = self.tilt[0] * x + self.tilt[1] * y;
        for w in &self.waves {
            h += w[0] * (w[1] * x + w[2] * y + w[3]).sin();
        }
        h
    }

    /// Gradient (dh/dx, dh/dy).
    pub fn gradient(&self, x: f64, y: f64) -> [f64; 2] {
        let mut g = self.tilt;
        for w in &self.waves {
            let c = w[0] * (w[1] * x + w[2] * y + w[3]).cos();
            g[0] += c * w[1];
            g[1] += c * w[2];
        }
        g
    }
}

/// One street between two nodes. Width and lanes belong to the grid line it lies on, so a
/// street keeps its cross-section from end to end.
#[derive(Clone, Debug, Serialize)]
pub struct Edge {
    pub a: usize,
    pub b: usize,
    /// Centre line to kerb (m).
    pub half_width: f64,
    pub lanes: usize,
    pub lane_width: f64,
    /// Width of the parking strip on each side (0 = none).
    pub parking: f64,
    pub street_trees: bool,
    pub lamps: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum BlockStyle {
    Downtown,
    Residential,
    Industrial,
    Park,
}

/// A block: a convex quad of grid nodes; for each side the street edge along it, if any.
#[derive(Clone, Debug, Serialize)]
pub struct Block {
    pub corners: [[f64; 2]; 4],
    pub nodes: [usize; 4],
    pub streets: [Option<usize>; 4],
    pub style: BlockStyle,
    pub sidewalk: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Layout {
    pub nodes: Vec<[f64; 2]>,
    pub edges: Vec<Edge>,
    /// Edge ids at each node.
    pub adjacency: Vec<Vec<usize>>,
    pub blocks: Vec<Block>,
    pub terrain: Terrain,
    /// Town extent (min x, min y, max x, max y) including the outskirts.
    pub extent: [f64; 4],
}

impl Layout {
    pub fn generate(rng: &mut ChaCha8Rng, cfg: &TownConfig) -> Layout {
        let (nx, ny) = (cfg.blocks_x.max(1), cfg.blocks_y.max(1));
        let xs = grid_lines(nx, cfg, rng);
        let ys = grid_lines(ny, cfg, rng);
        let grid = Grid {
            nx,
            ny,
            gx: xs.len(),
            gy: ys.len(),
        };
        let nodes = jittered_nodes(&grid, &xs, &ys, cfg, rng);
        let rows: Vec<_> = (0..grid.gy).map(|_| CrossSection::random(rng)).collect();
        let columns: Vec<_> = (0..grid.gx).map(|_| CrossSection::random(rng)).collect();
        let (candidates, index) = grid_streets(&grid, &rows, &columns);
        let alive = prune_streets(&grid, &candidates, nodes.len(), cfg, rng);
        let (edges, remap) = keep_alive(candidates, &alive);
        let adjacency = adjacency(&edges, nodes.len());
        let blocks = grid_blocks(&grid, &nodes, &index, &remap, rng);
        let terrain = Terrain::random(rng, cfg);
        let extent = [xs[0], ys[0], xs[grid.gx - 1], ys[grid.gy - 1]];
        Layout {
            nodes,
            edges,
            adjacency,
            blocks,
            terrain,
            extent,
        }
    }

    /// Radius around a node inside which the intersection is (no lane markings, no parking).
    pub fn node_radius(&self, n: usize) -> f64 {
        self.adjacency[n]
            .iter()
            .map(|&e| self.edges[e].half_width)
            .fold(0.0, f64::max)
            + 1.5
    }

    /// The other end of edge `e` seen from node `n`.
    pub fn other(&self, e: usize, n: usize) -> usize {
        let x = &self.edges[e];
        if x.a == n { x.b } else { x.a }
    }

    pub fn edge_length(&self, e: usize) -> f64 {
        let x = &self.edges[e];
        dist(self.nodes[x.a], self.nodes[x.b])
    }

    /// Nearest edge to (x, y) and the distance to its centre line.
    pub fn nearest_edge(&self, p: [f64; 2]) -> (usize, f64) {
        let mut best = (0, f64::INFINITY);
        for (k, e) in self.edges.iter().enumerate() {
            let d = seg_dist(p, self.nodes[e.a], self.nodes[e.b]);
            if d < best.1 {
                best = (k, d);
            }
        }
        best
    }
}

/// The node grid: lines `0..gx` along x and `0..gy` along y. Streets run on lines `1..=nx + 1`
/// and `1..=ny + 1`; the first and last cells are outskirts blocks, so the town does not end at
/// the last street.
struct Grid {
    nx: usize,
    ny: usize,
    gx: usize,
    gy: usize,
}

impl Grid {
    fn id(&self, i: usize, j: usize) -> usize {
        j * self.gx + i
    }

    fn on_ring(&self, n: usize) -> bool {
        let (i, j) = (n % self.gx, n / self.gx);
        i == 1 || i == self.nx + 1 || j == 1 || j == self.ny + 1
    }
}

/// Positions of the `n + 3` grid lines along one axis, centred on 0.
fn grid_lines(n: usize, cfg: &TownConfig, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let mut v = vec![0.0];
    for _ in 0..n + 2 {
        let last = *v.last().unwrap();
        v.push(last + rng.random_range(cfg.block_min..=cfg.block_max.max(cfg.block_min)));
    }
    let mid = 0.5 * (v[0] + v[v.len() - 1]);
    v.iter().map(|x| x - mid).collect::<Vec<f64>>()
}

fn jittered_nodes(
    grid: &Grid,
    xs: &[f64],
    ys: &[f64],
    cfg: &TownConfig,
    rng: &mut ChaCha8Rng,
) -> Vec<[f64; 2]> {
    let mut nodes = vec![[0.0; 2]; grid.gx * grid.gy];
    let jit = cfg.jitter.max(0.0);
    for j in 0..grid.gy {
        for i in 0..grid.gx {
            let (dx, dy) = if jit > 0.0 {
                (rng.random_range(-jit..=jit), rng.random_range(-jit..=jit))
            } else {
                (0.0, 0.0)
            };
            nodes[grid.id(i, j)] = [xs[i] + dx, ys[j] + dy];
        }
    }
    nodes
}

/// The cross-section shared by all streets of one grid line.
#[derive(Clone, Copy)]
struct CrossSection {
    lanes: usize,
    lane_width: f64,
    parking: f64,
    street_trees: bool,
    lamps: bool,
}

impl CrossSection {
    fn random(rng: &mut ChaCha8Rng) -> CrossSection {
        let lanes = if rng.random_bool(0.25) { 2 } else { 1 };
        let lane_width = rng.random_range(2.9..3.5);
        let parking = if rng.random_bool(0.8) { 2.2 } else { 0.0 };
        let street_trees = rng.random_bool(0.5);
        let lamps = rng.random_bool(0.6);
        CrossSection {
            lanes,
            lane_width,
            parking,
            street_trees,
            lamps,
        }
    }

    fn edge(self, a: usize, b: usize) -> Edge {
        Edge {
            a,
            b,
            half_width: self.lanes as f64 * self.lane_width + self.parking,
            lanes: self.lanes,
            lane_width: self.lane_width,
            parking: self.parking,
            street_trees: self.street_trees,
            lamps: self.lamps,
        }
    }
}

/// Candidate streets keyed by the grid position of their first node, so blocks can find the
/// street along each side.
struct StreetIndex {
    along_x: Vec<Option<usize>>,
    along_y: Vec<Option<usize>>,
}

/// Every candidate street of the grid.
fn grid_streets(
    grid: &Grid,
    rows: &[CrossSection],
    columns: &[CrossSection],
) -> (Vec<Edge>, StreetIndex) {
    let (nx, ny) = (grid.nx, grid.ny);
    let id = |i: usize, j: usize| grid.id(i, j);
    let mut along_x = vec![None; grid.gx * grid.gy];
    let mut along_y = vec![None; grid.gx * grid.gy];
    let mut edges = Vec::new();
    for j in 1..=ny + 1 {
        for i in 1..=nx {
            along_x[id(i, j)] = Some(edges.len());
            edges.push(rows[j].edge(id(i, j), id(i + 1, j)));
        }
    }
    for i in 1..=nx + 1 {
        for j in 1..=ny {
            along_y[id(i, j)] = Some(edges.len());
            edges.push(columns[i].edge(id(i, j), id(i, j + 1)));
        }
    }
    (edges, StreetIndex { along_x, along_y })
}

/// Which candidate streets survive: some inner ones are removed, keeping every node at degree
/// ≥ 3 (or 2 on the ring) and the network connected.
fn prune_streets(
    grid: &Grid,
    edges: &[Edge],
    n_nodes: usize,
    cfg: &TownConfig,
    rng: &mut ChaCha8Rng,
) -> Vec<bool> {
    let mut alive = vec![true; edges.len()];
    let mut order: Vec<usize> = (0..edges.len()).collect();
    for k in (1..order.len()).rev() {
        order.swap(k, rng.random_range(0..=k));
    }
    for &e in &order {
        let on_ring = grid.on_ring(edges[e].a) && grid.on_ring(edges[e].b);
        if on_ring || !rng.random_bool(cfg.remove_edge_prob.clamp(0.0, 1.0)) {
            continue;
        }
        alive[e] = false;
        if degree(edges, &alive, edges[e].a) < 3
            || degree(edges, &alive, edges[e].b) < 3
            || !connected(edges, &alive, n_nodes)
        {
            alive[e] = true;
        }
    }
    alive
}

fn degree(edges: &[Edge], alive: &[bool], n: usize) -> usize {
    edges
        .iter()
        .enumerate()
        .filter(|(k, x)| alive[*k] && (x.a == n || x.b == n))
        .count()
}

/// The surviving edges, and for each candidate its index among them.
fn keep_alive(edges: Vec<Edge>, alive: &[bool]) -> (Vec<Edge>, Vec<Option<usize>>) {
    let mut remap = vec![None; edges.len()];
    let mut kept = Vec::new();
    for (k, e) in edges.into_iter().enumerate() {
        if alive[k] {
            remap[k] = Some(kept.len());
            kept.push(e);
        }
    }
    (kept, remap)
}

fn adjacency(edges: &[Edge], n_nodes: usize) -> Vec<Vec<usize>> {
    let mut adjacency = vec![Vec::new(); n_nodes];
    for (k, e) in edges.iter().enumerate() {
        adjacency[e.a].push(k);
        adjacency[e.b].push(k);
    }
    adjacency
}

fn grid_blocks(
    grid: &Grid,
    nodes: &[[f64; 2]],
    index: &StreetIndex,
    remap: &[Option<usize>],
    rng: &mut ChaCha8Rng,
) -> Vec<Block> {
    let id = |i: usize, j: usize| grid.id(i, j);
    let look = |v: &[Option<usize>], n: usize| v[n].and_then(|k| remap[k]);
    let mut blocks = Vec::new();
    for j in 0..grid.gy - 1 {
        for i in 0..grid.gx - 1 {
            let c = [id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)];
            let sides = [
                look(&index.along_x, id(i, j)),
                look(&index.along_y, id(i + 1, j)),
                look(&index.along_x, id(i, j + 1)),
                look(&index.along_y, id(i, j)),
            ];
            let inner = (1..=grid.nx).contains(&i) && (1..=grid.ny).contains(&j);
            let style = random_style(inner, rng);
            blocks.push(Block {
                corners: c.map(|n| nodes[n]),
                nodes: c,
                streets: sides,
                style,
                sidewalk: rng.random_range(2.5..4.0),
            });
        }
    }
    blocks
}

/// Parks only inside the ring road.
fn random_style(inner: bool, rng: &mut ChaCha8Rng) -> BlockStyle {
    let r = rng.random_range(0.0..1.0);
    if inner && r < 0.12 {
        BlockStyle::Park
    } else if r < 0.42 {
        BlockStyle::Downtown
    } else if r < 0.8 {
        BlockStyle::Residential
    } else {
        BlockStyle::Industrial
    }
}

fn connected(edges: &[Edge], alive: &[bool], n_nodes: usize) -> bool {
    let mut seen = vec![false; n_nodes];
    let mut has = vec![false; n_nodes];
    for (k, e) in edges.iter().enumerate() {
        if alive[k] {
            has[e.a] = true;
            has[e.b] = true;
        }
    }
    let Some(start) = has.iter().position(|&h| h) else {
        return true;
    };
    let mut stack = vec![start];
    seen[start] = true;
    while let Some(n) = stack.pop() {
        for (k, e) in edges.iter().enumerate() {
            if !alive[k] {
                continue;
            }
            let m = if e.a == n {
                e.b
            } else if e.b == n {
                e.a
            } else {
                continue;
            };
            if !seen[m] {
                seen[m] = true;
                stack.push(m);
            }
        }
    }
    (0..n_nodes).all(|n| !has[n] || seen[n])
}

pub fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

pub fn seg_dist(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l2 = dx * dx + dy * dy;
    let t = if l2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    dist(p, [a[0] + t * dx, a[1] + t * dy])
}

/// Seeded generator for one purpose of one town, so adding a consumer does not shift the others.
pub fn rng_for(seed: u64, purpose: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(crate::geom::hash64(
        seed ^ purpose.wrapping_mul(0xA076_1D64_78BD_642F),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn network_is_connected_and_varied() {
        for seed in 0..6 {
            let mut rng = rng_for(seed, 1);
            let l = Layout::generate(&mut rng, &TownConfig::default());
            let alive = vec![true; l.edges.len()];
            assert!(connected(&l.edges, &alive, l.nodes.len()));
            let degrees: Vec<usize> = l
                .adjacency
                .iter()
                .map(Vec::len)
                .filter(|&d| d > 0)
                .collect();
            assert!(degrees.iter().all(|&d| d >= 2));
            assert!(degrees.contains(&2), "ring corners are L-junctions");
            assert!(degrees.contains(&4));
        }
    }

    #[test]
    fn terrain_is_gentle() {
        let mut rng = rng_for(3, 1);
        let l = Layout::generate(&mut rng, &TownConfig::default());
        for i in 0..100 {
            let g = l
                .terrain
                .gradient(i as f64 * 7.0 - 300.0, i as f64 * 3.0 - 150.0);
            assert!(g[0].hypot(g[1]) < 0.08);
        }
    }
}
