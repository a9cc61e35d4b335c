//! SWC export of the traced neurites in micrometres. Each soma is a root
//! (type 1); segments are attached to the tree of the geodesically nearest
//! soma (breadth-first over the graph from every soma at once), as type 3
//! points every few pixels. Segments that reach no soma form their own trees.

use super::graph::Graph;
use super::Segmentation;
use std::collections::VecDeque;
use std::fmt::Write;

struct Out {
    text: String,
    next_id: usize,
}

impl Out {
    fn line(&mut self, t: u8, x: f64, y: f64, r: f64, parent: i64) -> usize {
        let id = self.next_id;
        self.next_id += 1;
        let _ = writeln!(self.text, "{id} {t} {x:.3} {y:.3} 0.000 {r:.3} {parent}");
        id
    }
}

/// Breadth-first from the queued nodes, writing each segment once.
fn run(g: &Graph, um: f64, inc: &[Vec<usize>], q: &mut VecDeque<usize>, node_id: &mut [usize], edge_done: &mut [bool], out: &mut Out) {
    const STEP: usize = 3;
    while let Some(n) = q.pop_front() {
        for &e in &inc[n] {
            if edge_done[e] {
                continue;
            }
            edge_done[e] = true;
            let ed = &g.edges[e];
            let pts: Vec<[f32; 2]> = if ed.a == n { ed.pts.clone() } else { ed.pts.iter().rev().copied().collect() };
            let far = if ed.a == n { ed.b } else { ed.a };
            let mut parent = node_id[n];
            for p in pts.iter().skip(STEP).step_by(STEP) {
                parent = out.line(3, p[0] as f64 * um, p[1] as f64 * um, 0.5, parent as i64);
            }
            if node_id[far] == 0 {
                let nd = &g.nodes[far];
                node_id[far] = out.line(3, nd.x as f64 * um, nd.y as f64 * um, 0.5, parent as i64);
                q.push_back(far);
            }
        }
    }
}

/// The SWC text of a segmentation.
pub fn write(s: &Segmentation) -> String {
    let g: &Graph = &s.graph;
    let um = s.um_per_px;
    let mut out = Out { text: String::new(), next_id: 1 };
    let _ = writeln!(out.text, "# selfwire {} neurite tracing; units: micrometres; origin top-left corner, y down", crate::VERSION);
    if let Some(p) = &s.culture.provenance {
        let _ = writeln!(out.text, "# image {} sha256 {} um_per_px {}", p.image, p.image_sha256, p.um_per_px);
    }
    let mut soma_id = vec![0usize; s.culture.somata.len() + 1];
    for (k, so) in s.culture.somata.iter().enumerate() {
        soma_id[k + 1] = out.line(1, so.x_um, so.y_um, so.radius_um, -1);
    }
    let mut inc: Vec<Vec<usize>> = vec![Vec::new(); g.nodes.len()];
    for (i, e) in g.edges.iter().enumerate() {
        inc[e.a].push(i);
        inc[e.b].push(i);
    }
    let mut node_id = vec![0usize; g.nodes.len()];
    let mut edge_done = vec![false; g.edges.len()];
    let mut q = VecDeque::new();
    for (n, nd) in g.nodes.iter().enumerate() {
        if let Some(l) = nd.soma {
            node_id[n] = out.line(3, nd.x as f64 * um, nd.y as f64 * um, 0.5, soma_id[l as usize] as i64);
            q.push_back(n);
        }
    }
    run(g, um, &inc, &mut q, &mut node_id, &mut edge_done, &mut out);
    for n in 0..g.nodes.len() {
        if node_id[n] == 0 && !inc[n].is_empty() {
            let nd = &g.nodes[n];
            node_id[n] = out.line(3, nd.x as f64 * um, nd.y as f64 * um, 0.5, -1);
            q.push_back(n);
            run(g, um, &inc, &mut q, &mut node_id, &mut edge_done, &mut out);
        }
    }
    out.text
}
