//! Exporting a simulated network: a PNG file (drawn by the report module,
//! with axes in um) and SWC text.

use crate::error::Result;
use crate::network::{Fate, Network};
use std::path::Path;

/// Render replicate `rep` (axes in um, stripes shaded; see
/// [`crate::report::network_png`]) and write the PNG atomically.
pub fn network_png(net: &Network, rep: usize, path: &Path) -> Result<()> {
    let bytes = crate::report::network_png(net, rep)?;
    crate::io::write_atomic(path, &bytes)
}

/// Replicate `rep`'s somata and surviving neurites as SWC (um; soma nodes
/// type 1, neurite nodes type 3; each neurite hangs from its soma's node).
pub fn network_swc(net: &Network, rep: usize) -> String {
    let mut out = String::from("# selfwire simulated network (um)\n# id type x y z radius parent\n");
    let mut node = 0usize;
    let mut soma_node = std::collections::BTreeMap::new();
    for s in &net.culture.somata {
        node += 1;
        soma_node.insert(s.id, node);
        out.push_str(&format!("{node} 1 {:.2} {:.2} 0 {:.2} -1\n", s.x_um, s.y_um, s.radius_um));
    }
    if let Some(r) = net.replicates.get(rep) {
        for w in r.walkers.iter().filter(|w| w.fate != Fate::Degenerated) {
            let mut parent = soma_node.get(&w.soma).copied().unwrap_or(0);
            for p in w.path_um.iter().skip(1) {
                node += 1;
                out.push_str(&format!("{node} 3 {:.2} {:.2} 0 0.5 {parent}\n", p[0], p[1]));
                parent = node;
            }
        }
    }
    out
}
