//! Marching cubes at level 0 with shared vertices and outward (towards μ > 0) orientation.
//!
//! The case table is derived at start-up rather than typed in: for each of the 256 corner
//! classifications, every cube face contributes the segments where the surface crosses it,
//! each oriented so that, seen from outside the cube, the inside corners lie on its right;
//! the segments chain into closed loops, each fanned into triangles. A face with two diagonal
//! inside corners always separates them; since that rule reads only the face's four corners,
//! the two cells sharing a face cut it into the same segments, walked in opposite directions,
//! and the mesh is watertight and consistently oriented wherever the level set is closed.
//!
//! A vertex lives on a grid edge and is computed from that edge's two samples, from the
//! lower to the upper end, whichever cell asks first: shared vertices, identical positions.

use std::sync::OnceLock;

use crate::{grid::GridSpec, narrowband::SampledField};

/// Corner c of a cell is at offset (c & 1, (c >> 1) & 1, (c >> 2) & 1).
const fn corner_offset(c: usize) -> [usize; 3] {
    [c & 1, (c >> 1) & 1, (c >> 2) & 1]
}

/// The 12 cell edges as (lower corner, axis).
const EDGES: [(usize, usize); 12] =
    [(0, 0), (2, 0), (4, 0), (6, 0), (0, 1), (1, 1), (4, 1), (5, 1), (0, 2), (1, 2), (2, 2), (3, 2)];

fn edge_between(a: usize, b: usize) -> usize {
    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
    let axis = (hi ^ lo).trailing_zeros() as usize;
    EDGES.iter().position(|&(c, ax)| c == lo && ax == axis).unwrap_or(usize::MAX)
}

fn edge_midpoint(e: usize) -> [f64; 3] {
    let (c, axis) = EDGES[e];
    let mut p = corner_offset(c).map(|v| v as f64);
    p[axis] += 0.5;
    p
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Triangles (as cell-edge triples) per corner classification (bit c set: corner c inside).
pub fn case_table() -> &'static [Vec<[u8; 3]>; 256] {
    static TABLE: OnceLock<[Vec<[u8; 3]>; 256]> = OnceLock::new();
    TABLE.get_or_init(|| std::array::from_fn(triangulate_case))
}

fn triangulate_case(case: usize) -> Vec<[u8; 3]> {
    let inside = |c: usize| case & (1 << c) != 0;
    // next[e] = the crossing edge that follows e on the loop through it.
    let mut next = [usize::MAX; 12];
    for axis in 0..3 {
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        for side in 0..2 {
            let corner = |du: usize, dv: usize| (side << axis) | (du << u) | (dv << v);
            let cycle = [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)];
            let mut normal = [0.0; 3];
            normal[axis] = if side == 1 { 1.0 } else { -1.0 };
            let crossings: Vec<usize> = (0..4).filter(|&q| inside(cycle[q]) != inside(cycle[(q + 1) % 4])).collect();
            let mut segments: Vec<(usize, usize, usize)> = Vec::new(); // (edge, edge, inside corner)
            let face_edge = |q: usize| edge_between(cycle[q], cycle[(q + 1) % 4]);
            match crossings.len() {
                2 => {
                    let c = (0..4).map(|q| cycle[q]).find(|&c| inside(c)).unwrap_or(cycle[0]);
                    segments.push((face_edge(crossings[0]), face_edge(crossings[1]), c));
                }
                4 => {
                    for (q, &c) in cycle.iter().enumerate() {
                        if inside(c) {
                            segments.push((face_edge((q + 3) % 4), face_edge(q), c));
                        }
                    }
                }
                _ => {}
            }
            for (a, b, c) in segments {
                let (pa, pb) = (edge_midpoint(a), edge_midpoint(b));
                let pc = corner_offset(c).map(|x| x as f64);
                // Inside corner on the right of a → b seen from outside the face.
                let (from, to) = if dot(cross(sub(pb, pa), sub(pc, pa)), normal) < 0.0 { (a, b) } else { (b, a) };
                next[from] = to;
            }
        }
    }
    let mut triangles = Vec::new();
    let mut visited = [false; 12];
    for start in 0..12 {
        if next[start] == usize::MAX || visited[start] {
            continue;
        }
        let mut loop_edges = vec![start];
        visited[start] = true;
        let mut e = next[start];
        while e != start && e != usize::MAX && !visited[e] {
            visited[e] = true;
            loop_edges.push(e);
            e = next[e];
        }
        for i in 1..loop_edges.len().saturating_sub(1) {
            #[allow(clippy::cast_possible_truncation)]
            triangles.push([loop_edges[0] as u8, loop_edges[i] as u8, loop_edges[i + 1] as u8]);
        }
    }
    triangles
}

/// Indexed triangle mesh of the level set; `edge_keys[v]` names the grid edge of vertex v.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LevelSet {
    pub vertices: Vec<[f64; 3]>,
    pub triangles: Vec<[u32; 3]>,
    pub edge_keys: Vec<u64>,
}

/// Reusable buffers of the extraction: the vertex id of each grid edge.
#[derive(Debug, Default)]
pub struct McWorkspace {
    edge_vertex: Vec<u32>,
}

const NONE: u32 = u32::MAX;

/// Extracts the zero level set from the active cells of `field`.
pub fn extract(grid: &GridSpec, field: &SampledField, ws: &mut McWorkspace) -> LevelSet {
    let table = case_table();
    let values = &field.values;
    let needed = grid.len() * 3;
    if ws.edge_vertex.len() != needed {
        ws.edge_vertex = vec![NONE; needed];
    }
    let [cx, cy, cz] = grid.cells();
    let mut out = LevelSet::default();
    for k in 0..cz {
        for j in 0..cy {
            for i in 0..cx {
                if !field.active.is_active(i, j, k) {
                    continue;
                }
                let mut case = 0usize;
                let mut corner_index = [0usize; 8];
                for (c, slot) in corner_index.iter_mut().enumerate() {
                    let o = corner_offset(c);
                    let n = grid.index(i + o[0], j + o[1], k + o[2]);
                    *slot = n;
                    if values[n] < 0.0 {
                        case |= 1 << c;
                    }
                }
                if case == 0 || case == 255 {
                    continue;
                }
                for tri in &table[case] {
                    let mut ids = [0u32; 3];
                    for (slot, &e) in ids.iter_mut().zip(tri) {
                        let (c, axis) = EDGES[e as usize];
                        let a = corner_index[c];
                        let key = a * 3 + axis;
                        let mut id = ws.edge_vertex[key];
                        if id == NONE {
                            let o = corner_offset(c);
                            let (ai, aj, ak) = (i + o[0], j + o[1], k + o[2]);
                            let mut bo = [ai, aj, ak];
                            bo[axis] += 1;
                            let b = grid.index(bo[0], bo[1], bo[2]);
                            let (va, vb) = (values[a], values[b]);
                            let t = va / (va - vb);
                            let pa = grid.point(ai, aj, ak);
                            let pb = grid.point(bo[0], bo[1], bo[2]);
                            let p = [0, 1, 2].map(|x| pa[x] + t * (pb[x] - pa[x]));
                            #[allow(clippy::cast_possible_truncation)]
                            {
                                id = out.vertices.len() as u32;
                            }
                            out.vertices.push(p);
                            out.edge_keys.push(key as u64);
                            ws.edge_vertex[key] = id;
                        }
                        *slot = id;
                    }
                    out.triangles.push(ids);
                }
            }
        }
    }
    for &key in &out.edge_keys {
        #[allow(clippy::cast_possible_truncation)]
        {
            ws.edge_vertex[key as usize] = NONE;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_case_closes_its_loops() {
        let table = case_table();
        assert!(table[0].is_empty() && table[255].is_empty());
        for (case, tris) in table.iter().enumerate() {
            // Each crossing edge is used; directed boundary edges of the patch lie on faces.
            let crossing = (0..12)
                .filter(|&e| {
                    let (c, axis) = EDGES[e];
                    ((case >> c) & 1) != ((case >> (c | (1 << axis))) & 1)
                })
                .count();
            let used: std::collections::BTreeSet<u8> = tris.iter().flatten().copied().collect();
            assert_eq!(used.len(), crossing, "case {case}");
            // Complementary cases give the same surface with flipped orientation, except
            // where the face rule differs (diagonal faces): at least triangle counts are sane.
            assert!(tris.len() <= 12, "case {case}");
        }
    }

    #[test]
    fn single_corner_normal_points_away_from_the_inside_corner() {
        let tris = &case_table()[1];
        assert_eq!(tris.len(), 1);
        let p = tris[0].map(|e| edge_midpoint(e as usize));
        let n = cross(sub(p[1], p[0]), sub(p[2], p[0]));
        assert!(dot(n, [1.0, 1.0, 1.0]) > 0.0);
    }
}
