//! # selfwire
//!
//! From a culture photo to a model of how the culture wired itself, and back.
//!
//! ## Bird's-eye view
//!
//! Data flows one way through stages, each a function from checked
//! parameters plus data to a serde value:
//!
//! ```text
//! image --segment--> Culture --sim--> Network --compare/plan/calibrate--> reports
//!   ^                   |                |
//!   +------synth--------+----------------+   (synthetic micrographs with truth)
//! ```
//!
//! ## Code map
//!
//! - [`culture`]: the `Culture` hub (somata, stripes, barriers, sources), in um.
//! - [`network`]: the `Network` hub (connections, walkers, alignment per replicate).
//! - [`sim`]: the Segev & Ben-Jacob communicating-walkers model: fields on a
//!   lattice, walkers off-lattice, scenarios of the paper's figures.
//! - [`io`]: JSON/TOML reading with file-naming errors; atomic writes.
//! - [`error`]: the library's one error type.
//! - [`simd`]: which vector paths the hot loops may take (`SELFWIRE_SIMD`).
//! - `src/cli/` (binary only): clap flags, turned into checked configs, dispatch.
//!
//! ## Invariants
//!
//! - Files speak micrometres and seconds; lattice units stay inside `sim`.
//! - `sim` does no I/O; randomness enters as a `u64` seed, one ChaCha8 stream
//!   per unit of work (replicate), so parallel runs equal serial runs byte for byte.
//! - Only the binary knows clap and anyhow; the library returns [`error::Error`].
//! - Every JSON output carries `schema`, `version`, the seed and the parameters.

pub mod culture;
pub mod error;
pub mod io;
pub mod network;
pub mod sim;
pub mod segment;
pub mod synth;
pub mod compare;
pub mod plan;
pub mod render;
pub mod report;
pub mod simd;

/// The tool's version, written into every output.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

pub use culture::Culture;
pub use error::{Error, Result};
pub use network::Network;
