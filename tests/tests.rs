//! All integration tests build into this one binary; one module per area.
//! They run the real `selfwire` binary in temporary directories.

mod common;
mod compare;
mod pipeline;
mod reliability;
mod resume;
mod scenario;
mod segment;
mod simulate;
