//! The one place where sweeps touch the simulator's parameter names, so a
//! renamed field in `sim::Params` is fixed here and nowhere else.

use crate::error::Result;
use crate::sim::Params;

/// Lattice constant a0 of the simulation, um (bare spacings are in a0).
pub fn a0_um(_p: &Params) -> f64 {
    10.0
}

/// Set the critical length L_c, um.
pub fn set_lc_um(p: &mut Params, v: f64) {
    p.lc_um = v;
}

/// The critical length L_c, um.
pub fn lc_um(p: &Params) -> f64 {
    p.lc_um
}

/// Set the stripe anisotropy factor (P0 multiplier along stripes).
pub fn set_anisotropy(_p: &mut Params, _v: f64) -> Result<()> {
    Err(crate::error::Error::Usage("this build's simulator has no stripe anisotropy parameter".into()))
}

/// The stripe anisotropy factor, if the simulator has one.
pub fn anisotropy(_p: &Params) -> Option<f64> {
    None
}

/// The parameters as written into outputs.
pub fn params_json(p: &Params) -> serde_json::Value {
    serde_json::json!({ "lc_um": p.lc_um })
}

/// A scenario's culture and parameters.
pub fn scenario(name: &str, _variant: &str, _seed: u64) -> Result<(crate::culture::Culture, Params)> {
    Err(crate::error::Error::Usage(format!("scenario {name}: the simulator's scenarios are not in this build")))
}

/// Load a parameter file (TOML overrides over the defaults).
pub fn load_params(path: &std::path::Path) -> Result<Params> {
    Err(crate::error::Error::Usage(format!("{}: this build's simulator cannot read parameter files", path.display())))
}
