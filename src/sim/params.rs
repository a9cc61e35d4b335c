//! Model parameters: one flat `Copy` struct in physical units (um, s), whose
//! defaults are `calibration/model.toml` (compiled in, so the file is the one
//! source of truth) and whose every key has a unit and an allowed range here.
//!
//! Parameter files are TOML with sections; each key is either a plain number
//! or `{ value = .., unit = "..", origin = ".." }`. A user file overrides only
//! the keys it names. Unknown keys, wrong units, NaN and out-of-range values
//! are errors naming the file, the key and the value.

use crate::error::{Error, Result};
use std::path::Path;

/// The calibrated defaults, compiled from `calibration/model.toml`.
pub const DEFAULT_TOML: &str = include_str!("../../calibration/model.toml");

macro_rules! params {
    ($( $field:ident : $key:literal, $unit:literal, $min:expr, $max:expr, $int:literal, $doc:literal; )*) => {
        /// Every model parameter. Field docs give meaning; `calibration/model.toml`
        /// gives each default's value, unit and origin.
        #[derive(Debug, Clone, Copy, PartialEq)]
        pub struct Params {
            $( #[doc = $doc] pub $field: f64, )*
        }

        /// One parameter's key, unit and range.
        #[derive(Debug, Clone, Copy)]
        pub struct Spec {
            pub key: &'static str,
            pub unit: &'static str,
            pub min: f64,
            pub max: f64,
            pub integer: bool,
            pub doc: &'static str,
        }

        /// All parameters, in file order.
        pub const SPECS: &[Spec] = &[
            $( Spec { key: $key, unit: $unit, min: $min, max: $max, integer: $int, doc: $doc }, )*
        ];

        impl Params {
            fn slot(&mut self, key: &str) -> Option<&mut f64> {
                match key {
                    $( $key => Some(&mut self.$field), )*
                    _ => None,
                }
            }

            fn get(&self, key: &str) -> Option<f64> {
                match key {
                    $( $key => Some(self.$field), )*
                    _ => None,
                }
            }

            fn zero() -> Self {
                Params { $( $field: 0.0, )* }
            }
        }
    };
}

params! {
    a0_um: "lattice.a0_um", "um", 1.0, 100.0, false, "Lattice constant a0; a soma occupies one cell.";
    dt_s: "lattice.dt_s", "s", 0.01, 60.0, false, "Field time step (must keep D dt / a0^2 <= 0.3).";
    t_max_s: "lattice.t_max_s", "s", 1.0, 1.0e7, false, "Simulated time limit.";
    propagate_every: "lattice.propagate_every", "ticks", 1.0, 16.0, true, "With the tick propagator: propagate T and A once every this many walker ticks by the exact kernel of that many ticks, evaluating reads in between on the sites they need (the same values up to rounding).";
    max_sites: "lattice.max_sites", "sites", 1.0, 1.0e9, true, "Refuse lattices larger than this (memory guard).";
    tick_propagator: "lattice.tick_propagator", "0/1", 0.0, 1.0, true, "1: without barriers, advance T and A by the exact heat kernel of one walker tick; 0: explicit nine-point steps everywhere.";
    t_green: "lattice.t_green", "0/1", 0.0, 1.0, true, "1: without barriers, T is read at the somata as the sum of its quanta's Green's functions with mirror images for the no-flux edges (sim::green), and never stepped on the lattice; 0: T on the lattice everywhere.";

    d_r: "fields.d_r", "um^2/s", 1.0e-3, 1.0e4, false, "Diffusion coefficient of the chemo-repellent R.";
    d_a: "fields.d_a", "um^2/s", 1.0e-3, 1.0e4, false, "Diffusion coefficient of the chemo-attractant A.";
    d_t: "fields.d_t", "um^2/s", 1.0e-3, 1.0e4, false, "Diffusion coefficient of the triggering agent T.";
    lambda_r: "fields.lambda_r", "1/s", 1.0e-9, 10.0, false, "Decay rate of R.";
    lambda_a: "fields.lambda_a", "1/s", 1.0e-9, 10.0, false, "Decay rate of A.";
    lambda_t: "fields.lambda_t", "1/s", 1.0e-9, 10.0, false, "Decay rate of T.";
    gamma_r: "fields.gamma_r", "cu um^2/s", 0.0, 1.0e9, false, "R emission rate of every soma.";
    q_as: "fields.q_as", "cu um^2", 0.0, 1.0e12, false, "A quantum a soma emits when it senses T above threshold.";
    q_t: "fields.q_t", "cu um^2", 0.0, 1.0e12, false, "T quantum a walker emits.";
    q_agc: "fields.q_agc", "cu um^2", 0.0, 1.0e12, false, "A quantum a walker emits with each T quantum (0: off).";
    t_threshold: "fields.t_threshold", "cu", 0.0, 1.0e9, false, "T concentration above which a soma answers with A.";
    tau_a_s: "fields.tau_a_s", "s", 0.0, 1.0e6, false, "Shortest interval between two A quanta of one soma: while it senses T above the threshold, a soma answers once per tau_a_s.";
    cutoff: "fields.cutoff", "cu", 0.0, 1.0, false, "Transient concentrations below this are dropped (tile activity).";

    k_r: "receptor.k_r", "cu", 1.0e-12, 1.0e9, false, "Receptor constant K of R in S(C) = K/(K+C)^2.";
    k_a: "receptor.k_a", "cu", 1.0e-12, 1.0e9, false, "Receptor constant K of A.";

    step_um: "walker.step_um", "um", 0.01, 1000.0, false, "Step d of a walker move.";
    tick_s: "walker.tick_s", "s", 0.01, 1.0e5, false, "Interval between two direction draws (counter increments).";
    n_c: "walker.n_c", "draws", 1.0, 1000.0, true, "Counter threshold N_C: a move needs N_C draws of one direction.";
    p0_0: "walker.p0_0", "1", 0.0, 1.0, false, "P0 of moving straight on (n = 0).";
    p0_1: "walker.p0_1", "1", 0.0, 1.0, false, "P0 of turning by 30 degrees (each side).";
    p0_2: "walker.p0_2", "1", 0.0, 1.0, false, "P0 of turning by 60 degrees (each side).";
    p0_3: "walker.p0_3", "1", 0.0, 1.0, false, "P0 of turning by 90 degrees (each side).";
    p0_4: "walker.p0_4", "1", 0.0, 1.0, false, "P0 of turning by 120 degrees (each side).";
    p0_5: "walker.p0_5", "1", 0.0, 1.0, false, "P0 of turning by 150 degrees (each side).";
    p0_6: "walker.p0_6", "1", 0.0, 1.0, false, "P0 of moving backward (n = 6).";
    g_r: "walker.g_r", "um", 0.0, 1.0e9, false, "Largest repellent gain G_R, reached once dE/dt >= lambda g_r_ramp_um.";
    g_r_ramp_um: "walker.g_r_ramp_um", "um", 1.0e-3, 1.0e6, false, "G_R = g_r min(1, max(0, dE/dt) / (lambda g_r_ramp_um)): zero for dE/dt <= 0, linear up to this surplus length.";
    g_a: "walker.g_a", "um", 0.0, 1.0e9, false, "Largest attractant gain G_A (reached for dE/dt << 0).";
    gain_width_um: "walker.gain_width_um", "um", 1.0e-3, 1.0e6, false, "Width of the logistic G_A switch, as neurite length around L_c.";
    tau_t_s: "walker.tau_t_s", "s", 1.0, 1.0e6, false, "Interval tau_T between the T quanta of a walker whose dE/dt stays negative.";
    a_threshold: "walker.a_threshold", "cu", 0.0, 1.0e9, false, "A concentration at which a walker stops emitting further T quanta.";
    contact_um: "walker.contact_um", "um", 0.0, 100.0, false, "Contact distance to another cell's neurite.";
    soma_contact_um: "walker.soma_contact_um", "um", 0.0, 100.0, false, "Contact distance to another cell's soma, added to its radius (filopodia reach).";
    max_neurites: "walker.max_neurites", "neurites", 0.0, 1000.0, true, "Neurites a normal soma sends, one at a time.";
    start_jitter_s: "walker.start_jitter_s", "s", 0.0, 1.0e6, false, "First neurites start at uniform random times in [0, this].";
    chemotaxis: "walker.chemotaxis", "0/1", 0.0, 1.0, true, "1: chemotactic walkers; 0: plain random walkers (no gradients, no signalling).";

    lc_um: "energy.lc_um", "um", 0.0, 1.0e6, false, "Critical length L_c = (Gamma - Omega)/lambda of a soma's first neurite; sets Gamma.";
    lambda_e: "energy.lambda", "e/(um s)", 1.0e-12, 1.0e6, false, "Energy the neurite consumes per unit length per second.";
    omega: "energy.omega", "e/s", 0.0, 1.0e6, false, "Energy the growth cone consumes per second.";
    e0: "energy.e0", "e", 0.0, 1.0e12, false, "Internal energy every new walker starts with.";
    prime_s: "energy.prime_s", "s", 0.0, 1.0e7, false, "A soma charges a new walker for this long before it sprouts: E(0) = e0 + (Gamma(N) - Omega) prime_s.";
    k_abs: "energy.k_abs", "e/(s cu)", 0.0, 1.0e9, false, "Absorption coefficient K of chemo-attractant as energy: the uptake K A adds to dE/dt.";
    feeding_decay: "energy.feeding_decay", "1", 0.0, 100.0, false, "Gamma(N) - Omega = lambda L_c / (1 + feeding_decay N) after N neurites.";
    regulation_after: "energy.regulation_after", "connections", 0.0, 1000.0, true, "After this many connections feeding is multiplied (0: off).";
    regulation_factor: "energy.regulation_factor", "1", 0.0, 1000.0, false, "Factor on (Gamma - Omega) once regulation applies.";

    stripe_factor: "stripes.factor", "1", 0.0, 1000.0, false, "P0 multiplier for the along-stripe directions on a stripe; P0 is then renormalised to its own total.";
    off_stripe_factor: "stripes.off_stripe_factor", "1", 0.0, 1.0, false, "P0 multiplier for moves ending off the stripes (1: PLL everywhere; 0: stripes-only PLL), before the renormalisation.";

    burst_period_s: "activity.burst_period_s", "s", 1.0, 1.0e7, false, "Mean interval between bursts.";
    burst_duration_s: "activity.burst_duration_s", "s", 0.0, 1.0e6, false, "Duration of one burst.";
    burst_a_rate: "activity.burst_a_rate", "cu um^2/s", 0.0, 1.0e12, false, "A emission rate of a bursting soma.";
    burst_gain: "activity.burst_gain", "1", 0.0, 1000.0, false, "G_A multiplier while the walker's own soma bursts.";
}

impl Default for Params {
    fn default() -> Self {
        let mut p = Params::zero();
        // The compiled-in file is tested to parse; a failure here is a build defect.
        apply_toml(&mut p, DEFAULT_TOML, Path::new("calibration/model.toml"), true)
            .expect("calibration/model.toml is invalid");
        p
    }
}

fn parse_err(path: &Path, msg: String) -> Error {
    Error::Parse { path: path.to_path_buf(), msg }
}

/// Apply the keys of a TOML parameter document to `p`. With `complete`, every
/// key must be present (the defaults file).
fn apply_toml(p: &mut Params, text: &str, path: &Path, complete: bool) -> Result<()> {
    let doc: toml::Table = toml::from_str(text)
        .map_err(|e| parse_err(path, format!("invalid TOML: {}", crate::io::one_line(&e.to_string()))))?;
    let mut seen: Vec<&str> = Vec::new();
    let mut gamma0: Option<f64> = None;
    for (section, body) in &doc {
        let table = body
            .as_table()
            .ok_or_else(|| parse_err(path, format!("{section}: expected a [section] table")))?;
        for (name, entry) in table {
            let key = format!("{section}.{name}");
            let (value, unit) = entry_value(path, &key, entry)?;
            if key == "energy.gamma0" {
                // Feeding rate given directly: L_c is derived once all keys are read.
                gamma0 = Some(value);
                continue;
            }
            let spec = SPECS
                .iter()
                .find(|s| s.key == key)
                .ok_or_else(|| Error::invalid(path, &key, value, "unknown parameter"))?;
            if let Some(u) = unit {
                if u != spec.unit {
                    return Err(Error::invalid(path, &key, value, format!("unit is \"{}\", not \"{u}\"", spec.unit)));
                }
            }
            check(path, spec, value)?;
            *p.slot(spec.key).expect("spec keys have slots") = value;
            seen.push(spec.key);
        }
    }
    if let Some(g) = gamma0 {
        if seen.contains(&"energy.lc_um") {
            return Err(Error::invalid(path, "energy.gamma0", g, "give either energy.gamma0 or energy.lc_um, not both"));
        }
        let lc = (g - p.omega) / p.lambda_e;
        if !lc.is_finite() || lc < 0.0 {
            return Err(Error::invalid(path, "energy.gamma0", g, format!("must be >= energy.omega = {}", p.omega)));
        }
        p.lc_um = lc;
    }
    if complete {
        if let Some(s) = SPECS.iter().find(|s| !seen.contains(&s.key)) {
            return Err(parse_err(path, format!("missing parameter {}", s.key)));
        }
    }
    p.check_consistency(path)
}

fn entry_value<'a>(path: &Path, key: &str, entry: &'a toml::Value) -> Result<(f64, Option<&'a str>)> {
    let num = |v: &toml::Value| -> Option<f64> {
        match v {
            toml::Value::Float(f) => Some(*f),
            toml::Value::Integer(i) => Some(*i as f64),
            _ => None,
        }
    };
    if let Some(v) = num(entry) {
        return Ok((v, None));
    }
    let t = entry
        .as_table()
        .ok_or_else(|| parse_err(path, format!("{key}: expected a number or {{ value = .., unit = .., origin = .. }}")))?;
    for k in t.keys() {
        if !matches!(k.as_str(), "value" | "unit" | "origin") {
            return Err(parse_err(path, format!("{key}.{k}: unknown field (expected value, unit, origin)")));
        }
    }
    let v = t
        .get("value")
        .and_then(num)
        .ok_or_else(|| parse_err(path, format!("{key}: missing numeric `value`")))?;
    Ok((v, t.get("unit").and_then(|u| u.as_str())))
}

fn check(path: &Path, s: &Spec, v: f64) -> Result<()> {
    if !v.is_finite() {
        return Err(Error::invalid(path, s.key, v, "must be a finite number"));
    }
    if v < s.min || v > s.max {
        return Err(Error::invalid(path, s.key, v, format!("out of range [{}, {}] {}", s.min, s.max, s.unit)));
    }
    if s.integer && v.fract() != 0.0 {
        return Err(Error::invalid(path, s.key, v, "must be a whole number"));
    }
    Ok(())
}

impl Params {
    /// Defaults overridden by the TOML file at `path`.
    pub fn load(path: &Path) -> Result<Params> {
        let bytes = crate::io::read_bytes(path)?;
        let text = std::str::from_utf8(&bytes).map_err(|_| parse_err(path, "not UTF-8 text".into()))?;
        let mut p = Params::default();
        apply_toml(&mut p, text, path, false)?;
        Ok(p)
    }

    /// Set one parameter by its dotted key (e.g. `energy.lc_um`), checked.
    pub fn set(&mut self, key: &str, value: f64) -> Result<()> {
        let spec = SPECS
            .iter()
            .find(|s| s.key == key)
            .ok_or_else(|| Error::invalid("", key, value, "unknown parameter"))?;
        check(Path::new(""), spec, value)?;
        let old = *self;
        *self.slot(key).expect("spec keys have slots") = value;
        if let Err(e) = self.check_consistency(Path::new("")) {
            *self = old;
            return Err(e);
        }
        Ok(())
    }

    /// Read one parameter by its dotted key.
    pub fn value(&self, key: &str) -> Option<f64> {
        self.get(key)
    }

    /// Relations between parameters that single ranges cannot express.
    fn check_consistency(&self, path: &Path) -> Result<()> {
        let dmax = self.d_r.max(self.d_a).max(self.d_t);
        let r = dmax * self.dt_s / (self.a0_um * self.a0_um);
        if r > 0.3 {
            return Err(Error::invalid(
                path,
                "lattice.dt_s",
                self.dt_s,
                format!("D dt / a0^2 = {r:.3} > 0.3: the explicit solver would lose positivity; lower dt_s to <= {:.3}", 0.3 * self.a0_um * self.a0_um / dmax),
            ));
        }
        let p0 = self.p0();
        let total: f64 = p0.iter().sum();
        if total <= 0.0 {
            return Err(Error::invalid(path, "walker.p0_0", self.p0_0, "P0 must not be all zero"));
        }
        if self.tick_s < self.dt_s {
            return Err(Error::invalid(path, "walker.tick_s", self.tick_s, format!("must be >= lattice.dt_s = {}", self.dt_s)));
        }
        Ok(())
    }

    /// P0(n) for the 12 directions n = 0..12 (relative to the last move), normalised.
    pub fn p0(&self) -> [f64; 12] {
        let half = [self.p0_0, self.p0_1, self.p0_2, self.p0_3, self.p0_4, self.p0_5, self.p0_6];
        let mut p = [0.0; 12];
        for (n, v) in p.iter_mut().enumerate() {
            *v = half[n.min(12 - n)];
        }
        let s: f64 = p.iter().sum();
        if s > 0.0 {
            p.iter_mut().for_each(|v| *v /= s);
        }
        p
    }

    /// Feeding rate Gamma(N) of a soma that has sent `sent` neurites and made
    /// `connections` connections, e/s.
    pub fn feeding(&self, sent: u32, connections: u32) -> f64 {
        let mut surplus = self.lambda_e * self.lc_um / (1.0 + self.feeding_decay * sent as f64);
        if self.regulation_after > 0.0 && connections as f64 >= self.regulation_after {
            surplus *= self.regulation_factor;
        }
        self.omega + surplus
    }

    /// All parameters as a JSON object keyed by section, plus the derived
    /// feeding rate `energy.gamma0`.
    pub fn to_json(&self) -> serde_json::Value {
        let mut root = serde_json::Map::new();
        for s in SPECS {
            let (sec, name) = s.key.split_once('.').expect("keys are dotted");
            let entry = root
                .entry(sec.to_string())
                .or_insert_with(|| serde_json::Value::Object(Default::default()));
            entry[name] = serde_json::json!(self.get(s.key).expect("spec keys have values"));
        }
        root.get_mut("energy").expect("energy section")["gamma0"] = serde_json::json!(self.feeding(0, 0));
        serde_json::Value::Object(root)
    }

    /// Parameters from the JSON written by [`Params::to_json`].
    pub fn from_json(v: &serde_json::Value) -> Result<Params> {
        let mut p = Params::default();
        // Range-check each key, but relations only once all are in: a set
        // such as a larger dt with a smaller D is valid only as a whole.
        for s in SPECS {
            let (sec, name) = s.key.split_once('.').expect("keys are dotted");
            if let Some(x) = v.get(sec).and_then(|t| t.get(name)).and_then(|x| x.as_f64()) {
                check(Path::new(""), s, x)?;
                *p.slot(s.key).expect("spec keys have slots") = x;
            }
        }
        p.check_consistency(Path::new(""))?;
        Ok(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_parse_and_every_entry_documents_unit_and_origin() {
        let p = Params::default();
        assert_eq!(p.a0_um, 10.0);
        let doc: toml::Table = toml::from_str(DEFAULT_TOML).unwrap();
        for s in SPECS {
            let (sec, name) = s.key.split_once('.').unwrap();
            let e = &doc[sec][name];
            assert_eq!(e["unit"].as_str(), Some(s.unit), "{}", s.key);
            let origin = e["origin"].as_str().unwrap_or("");
            assert!(origin.len() > 10, "{} needs an origin", s.key);
        }
    }

    #[test]
    fn overrides_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("p.toml");
        std::fs::write(&f, "[energy]\nlc_um = 250\n").unwrap();
        assert_eq!(Params::load(&f).unwrap().lc_um, 250.0);
        std::fs::write(&f, "[energy]\ngamma0 = 0.03\nomega = 0.01\nlambda = 0.0001\n").unwrap();
        assert!((Params::load(&f).unwrap().lc_um - 200.0).abs() < 1e-9);
        for (text, needle) in [
            ("[energy]\nlc = 3\n", "energy.lc = 3: unknown parameter"),
            ("[energy]\nlc_um = nan\n", "energy.lc_um = NaN: must be a finite number"),
            ("[walker]\nn_c = 2.5\n", "whole number"),
            ("[walker]\nstep_um = -1\n", "out of range"),
            ("[lattice]\ndt_s = 50\n", "positivity"),
            ("[energy]\nlc_um = { value = 3, unit = \"a0\" }\n", "unit is \"um\""),
            ("[energy\n", "invalid TOML"),
        ] {
            std::fs::write(&f, text).unwrap();
            let e = Params::load(&f).unwrap_err().to_string();
            assert!(e.contains(needle), "{text:?}: {e}");
            assert!(e.starts_with(&f.display().to_string()), "{e}");
            assert!(!e.contains('\n'), "{e}");
        }
    }

    #[test]
    fn json_roundtrip() {
        let mut p = Params::default();
        p.set("energy.lc_um", 123.0).unwrap();
        let back = Params::from_json(&p.to_json()).unwrap();
        assert_eq!(p, back);
        // Valid only as a whole: dt raised with D lowered (per-key setting in
        // default order would reject dt first).
        let mut q = Params::default();
        q.d_r = 1.0;
        q.d_a = 1.0;
        q.d_t = 1.0;
        q.dt_s = 20.0;
        q.tick_s = 40.0;
        assert_eq!(Params::from_json(&q.to_json()).unwrap(), q);
        assert!(p.set("energy.nope", 1.0).is_err());
    }
}
