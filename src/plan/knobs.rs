//! The one place where sweeps touch the simulator's parameter names, so a
//! renamed field in `sim::Params` is fixed here and nowhere else.

use crate::culture::Culture;
use crate::error::Result;
use crate::sim::Params;

/// Dotted key of the stripe anisotropy (P0 multiplier along stripes).
pub const ANISOTROPY_KEY: &str = "stripes.factor";
/// Dotted key of the critical length L_c, um.
pub const LC_KEY: &str = "energy.lc_um";

/// Lattice constant a0 of the simulation, um (bare spacings are in a0).
pub fn a0_um(p: &Params) -> f64 {
    p.a0_um
}

/// Set the critical length L_c, um.
pub fn set_lc_um(p: &mut Params, v: f64) {
    p.lc_um = v;
}

/// The critical length L_c, um.
pub fn lc_um(p: &Params) -> f64 {
    p.lc_um
}

/// Set the stripe anisotropy factor (checked by the simulator's ranges).
pub fn set_anisotropy(p: &mut Params, v: f64) -> Result<()> {
    p.set(ANISOTROPY_KEY, v)
}

/// The stripe anisotropy factor.
pub fn anisotropy(p: &Params) -> Option<f64> {
    p.value(ANISOTROPY_KEY)
}

/// The parameters as written into outputs.
pub fn params_json(p: &Params) -> serde_json::Value {
    p.to_json()
}

/// A scenario's culture and parameters (over the calibrated defaults).
pub fn scenario(name: &str, variant: &str, seed: u64) -> Result<(Culture, Params)> {
    crate::sim::scenario::setup(name, variant, seed, &Params::default())
}

/// Load a parameter file (TOML overrides over the defaults).
pub fn load_params(path: &std::path::Path) -> Result<Params> {
    Params::load(path)
}

/// Refuse sweep values (a grid given with `flag`) that the parameter `key`
/// would refuse in a `--params` file: its range is read from the simulator's
/// own table (`sim::params::SPECS`), so the two never disagree, and the
/// error names the flag rather than the parameter.
pub fn check_sweep_values(flag: &str, key: &str, values: &[f64]) -> Result<()> {
    let Some(spec) = crate::sim::params::SPECS.iter().find(|s| s.key == key) else {
        return Ok(());
    };
    if let Some(&v) = values.iter().find(|&&v| !(spec.min..=spec.max).contains(&v)) {
        return Err(crate::error::Error::invalid(
            "",
            flag,
            v,
            format!("out of range [{}, {}] {} (the range of {key} in --params)", spec.min, spec.max, spec.unit),
        ));
    }
    Ok(())
}

/// The walker step d, um: the shortest neurite growth there is.
pub fn step_um(p: &Params) -> f64 {
    p.step_um
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sweep_values_take_the_simulators_ranges_and_name_the_flag() {
        check_sweep_values("--lc-grid", LC_KEY, &[20.0, 1.0e6]).unwrap();
        let e = check_sweep_values("--anisotropy-grid", ANISOTROPY_KEY, &[1.0, 1.0e9]).unwrap_err().to_string();
        assert_eq!(e, "--anisotropy-grid = 1000000000: out of range [0, 1000] 1 (the range of stripes.factor in --params)");
        // The same range as a --params file.
        let spec = crate::sim::params::SPECS.iter().find(|s| s.key == LC_KEY).unwrap();
        assert!(check_sweep_values("--lc-grid", LC_KEY, &[spec.max * 1.5]).is_err());
        assert!(Params::default().set(LC_KEY, spec.max * 1.5).is_err());
    }
}
