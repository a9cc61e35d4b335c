//! The `Culture` hub type (schema `selfwire.culture/1`): a field of somata,
//! optional stripe pattern, barriers, attractant sources and background, all in
//! micrometres. Segmentation writes it, the simulator reads it, synthesis
//! renders it. It may also carry what was observed in an image (`observed`) and
//! where it came from (`provenance`).
//!
//! Coordinates: x to the right, y down, origin at the top-left corner of the
//! field; angles in degrees from +x toward +y; stripe axes are axial (mod 180).

use crate::error::{Error, Result};
use crate::io::num;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Schema name written into and required from every culture file.
pub const CULTURE_SCHEMA: &str = "selfwire.culture/1";

/// Largest field edge accepted, in micrometres (10 cm: far beyond any dish
/// image; lattice-site limits in `sim` apply separately).
pub const MAX_FIELD_UM: f64 = 1.0e5;
/// Largest soma count accepted in a culture file.
pub const MAX_SOMATA: usize = 200_000;

/// A culture: the hub between segmentation, simulation and synthesis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Culture {
    /// Always `selfwire.culture/1`.
    pub schema: String,
    /// Tool version that wrote the file (absent in hand-written files).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub version: Option<String>,
    /// Field size `[width, height]` in um.
    pub size_um: [f64; 2],
    /// The somata.
    pub somata: Vec<Soma>,
    /// The stripe pattern, or null on a plain surface.
    #[serde(default)]
    pub stripes: Option<Stripes>,
    /// Obstacles that block diffusion and walkers.
    #[serde(default)]
    pub barriers: Vec<Barrier>,
    /// Fixed point sources ("micro-pipettes").
    #[serde(default)]
    pub sources: Vec<Source>,
    /// Uniform background concentrations ("saturated medium").
    #[serde(default)]
    pub background: Background,
    /// Optional electrical activity: groups of somata that burst together.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub activity: Option<Activity>,
    /// What segmentation observed in the image, if this culture came from one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observed: Option<Observed>,
    /// Where this culture came from (image, pixel size, parameters).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<Provenance>,
}

/// One soma.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Soma {
    /// Identifier, unique within the culture.
    pub id: u32,
    /// Centre x in um.
    pub x_um: f64,
    /// Centre y in um.
    pub y_um: f64,
    /// Radius in um.
    pub radius_um: f64,
    /// `normal` sends neurites; `variance` sends none (paper, section 4.1).
    #[serde(default)]
    pub kind: SomaKind,
}

/// Soma kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SomaKind {
    #[default]
    Normal,
    Variance,
}

/// A comb of parallel stripes. A point at signed distance `s` across the
/// stripes (along the unit normal of the axis) lies on a stripe when
/// `(s - phase_um) mod period_um < width_um`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stripes {
    /// Axis direction, degrees from +x toward +y, axial.
    pub angle_deg: f64,
    /// Centre-to-centre spacing of stripes, um.
    pub period_um: f64,
    /// Stripe width, um.
    pub width_um: f64,
    /// Offset of a stripe's leading edge from the origin along the normal, um.
    pub phase_um: f64,
}

impl Stripes {
    /// Unit normal to the stripe axis (axis rotated +90 degrees).
    pub fn normal(&self) -> [f64; 2] {
        let a = self.angle_deg.to_radians();
        [-a.sin(), a.cos()]
    }

    /// Whether the point `(x, y)` (um) lies on a stripe.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let n = self.normal();
        let s = x * n[0] + y * n[1] - self.phase_um;
        s.rem_euclid(self.period_um) < self.width_um
    }
}

/// A polygonal barrier.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Barrier {
    /// Vertices `[x, y]` in um, in order; the polygon closes itself.
    pub polygon_um: Vec<[f64; 2]>,
}

impl Barrier {
    /// Even-odd point-in-polygon test.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let p = &self.polygon_um;
        let mut inside = false;
        let mut j = p.len().wrapping_sub(1);
        for i in 0..p.len() {
            let (xi, yi) = (p[i][0], p[i][1]);
            let (xj, yj) = (p[j][0], p[j][1]);
            if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
                inside = !inside;
            }
            j = i;
        }
        inside
    }
}

/// Agents a fixed source can emit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Agent {
    /// Chemo-attractant.
    A,
}

/// A fixed point source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Source {
    pub x_um: f64,
    pub y_um: f64,
    pub agent: Agent,
    /// Emission rate in concentration units x um^2 per second.
    pub rate: f64,
}

/// Uniform background concentrations maintained by the medium.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Background {
    /// Chemo-attractant concentration (concentration units).
    #[serde(rename = "A", default)]
    pub a: f64,
}

/// Electrical activity (the paper's outlook): the somata of one group burst
/// together; all other somata burst at random times.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Activity {
    /// Groups of soma ids that fire simultaneously.
    pub groups: Vec<Vec<u32>>,
}

/// What segmentation measured in an image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Observed {
    /// Soma pairs joined through the neurite graph.
    pub connections: Vec<ObservedConnection>,
    /// Which contacts `connections` holds (absent: `soma`, all that
    /// segmentation reported before this field existed).
    #[serde(default)]
    pub contacts: Contacts,
    /// Histogram of connection lengths.
    pub connection_length_histogram: Histogram,
    /// Neurite alignment with the stripe axis, or null without stripes.
    pub alignment: Option<Alignment>,
    /// Total traced neurite length, um.
    pub neurite_length_um: f64,
    /// Number of somata detected.
    pub soma_count: usize,
}

/// Which contacts a list of connections holds. In the model a growth cone
/// makes a synapse when it reaches another cell's soma or another cell's
/// neurite; in an image the first is a neurite running from soma to soma,
/// the second a neurite ending on the side of another, whose owner the image
/// does not show. A comparison counts the simulated synapses the
/// observation could have seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Contacts {
    /// Neurites that reach another cell's soma (segmentation's default).
    #[default]
    Soma,
    /// Those and neurites that end on another cell's neurite.
    All,
}

impl Contacts {
    /// Whether a simulated synapse of this kind is counted.
    pub fn counts(self, c: crate::network::Contact) -> bool {
        self == Contacts::All || c == crate::network::Contact::Soma
    }

    pub fn name(self) -> &'static str {
        match self {
            Contacts::Soma => "soma",
            Contacts::All => "all",
        }
    }
}

/// An observed connection between somata `a` and `b` (ids).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservedConnection {
    pub a: u32,
    pub b: u32,
    /// Straight-line distance between the two somata, um.
    pub length_um: f64,
    /// What the neurite reached, where known (synthetic truth of a
    /// simulated network: `neurite` when every synapse between the pair
    /// is on a neurite); segmentation leaves it out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contact: Option<crate::network::Contact>,
}

/// A histogram with uniform bins starting at 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Histogram {
    /// Bin width, um.
    pub bin_um: f64,
    /// Counts per bin; bin `i` covers `[i*bin_um, (i+1)*bin_um)`.
    pub counts: Vec<u64>,
}

/// Alignment of neurites with the stripe axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Alignment {
    /// Length-weighted <cos 2(theta - axis)>, in [-1, 1].
    pub order_parameter: f64,
    /// Fraction of neurite length within 10 degrees of the axis.
    pub fraction_within_10deg: f64,
}

/// Where a segmented culture came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// Image path as given.
    pub image: String,
    /// SHA-256 of the image file, hex.
    pub image_sha256: String,
    /// Pixel size used, um per pixel.
    pub um_per_px: f64,
    /// Where the pixel size came from: `tiff-imagej`, `tiff-ome`,
    /// `tiff-resolution`, `microscope:NAME` or `cli`.
    pub pixel_size_source: String,
    /// Every segmentation parameter used.
    pub params: serde_json::Value,
}

fn finite(path: &Path, field: &str, v: f64) -> Result<()> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(Error::invalid(path, field, num(v), "must be a finite number"))
    }
}

fn positive(path: &Path, field: &str, v: f64) -> Result<()> {
    finite(path, field, v)?;
    if v > 0.0 {
        Ok(())
    } else {
        Err(Error::invalid(path, field, num(v), "must be > 0"))
    }
}

/// A finite value within `[lo, hi]` (order parameters and fractions get a
/// rounding allowance of 1e-9).
fn within(path: &Path, field: &str, v: f64, lo: f64, hi: f64) -> Result<()> {
    finite(path, field, v)?;
    if v >= lo - 1e-9 && v <= hi + 1e-9 {
        Ok(())
    } else {
        Err(Error::invalid(path, field, num(v), format!("must be in [{}, {}]", num(lo), num(hi))))
    }
}

/// Largest stripe angle accepted, degrees either way. Angles are axial, so
/// one turn either way writes every pattern; a value beyond it is a unit or
/// typing error (and 1e300 degrees has no usable remainder).
pub const MAX_STRIPE_ANGLE_DEG: f64 = 360.0;

/// Largest stripe period accepted, as a multiple of the field's diagonal:
/// beyond twice the diagonal the field holds at most one stripe edge and
/// the pattern says nothing more.
pub const MAX_PERIOD_PER_DIAGONAL: f64 = 2.0;

impl Culture {
    /// An empty culture of the given size.
    pub fn new(width_um: f64, height_um: f64) -> Self {
        Culture {
            schema: CULTURE_SCHEMA.into(),
            version: Some(crate::VERSION.into()),
            size_um: [width_um, height_um],
            somata: Vec::new(),
            stripes: None,
            barriers: Vec::new(),
            sources: Vec::new(),
            background: Background::default(),
            activity: None,
            observed: None,
            provenance: None,
        }
    }

    /// Read and validate a culture file.
    pub fn load(path: &Path) -> Result<Self> {
        let c: Culture = crate::io::read_json(path)?;
        c.validate(path)?;
        Ok(c)
    }

    /// Check every value; `path` names the file in errors.
    pub fn validate(&self, path: &Path) -> Result<()> {
        if self.schema != CULTURE_SCHEMA {
            return Err(Error::invalid(
                path,
                "schema",
                &self.schema,
                format!("expected \"{CULTURE_SCHEMA}\""),
            ));
        }
        let [w, h] = self.size_um;
        for (i, v) in [w, h].into_iter().enumerate() {
            let f = format!("size_um[{i}]");
            positive(path, &f, v)?;
            if v > MAX_FIELD_UM {
                return Err(Error::invalid(path, f, num(v), format!("must be <= {MAX_FIELD_UM}")));
            }
        }
        if self.somata.len() > MAX_SOMATA {
            return Err(Error::invalid(
                path,
                "somata",
                format!("{} entries", self.somata.len()),
                format!("at most {MAX_SOMATA} somata"),
            ));
        }
        let mut ids: Vec<u32> = Vec::with_capacity(self.somata.len());
        for (i, s) in self.somata.iter().enumerate() {
            let f = |n: &str| format!("somata[{i}].{n}");
            finite(path, &f("x_um"), s.x_um)?;
            finite(path, &f("y_um"), s.y_um)?;
            positive(path, &f("radius_um"), s.radius_um)?;
            // A soma is a cell body a few um across; one wider than the
            // field is a unit error, and would swamp the lattice.
            if s.radius_um > w.min(h) / 2.0 {
                let m = format!("larger than the field ({} x {} um) allows (at most half its shorter edge)", num(w), num(h));
                return Err(Error::invalid(path, f("radius_um"), num(s.radius_um), m));
            }
            if !(0.0..=w).contains(&s.x_um) {
                return Err(Error::invalid(path, f("x_um"), num(s.x_um), format!("outside the field [0, {}]", num(w))));
            }
            if !(0.0..=h).contains(&s.y_um) {
                return Err(Error::invalid(path, f("y_um"), num(s.y_um), format!("outside the field [0, {}]", num(h))));
            }
            ids.push(s.id);
        }
        ids.sort_unstable();
        if let Some(d) = ids.windows(2).find(|p| p[0] == p[1]) {
            return Err(Error::invalid(path, "somata[].id", d[0], "duplicate id"));
        }
        if let Some(st) = &self.stripes {
            within(path, "stripes.angle_deg", st.angle_deg, -MAX_STRIPE_ANGLE_DEG, MAX_STRIPE_ANGLE_DEG)?;
            positive(path, "stripes.period_um", st.period_um)?;
            let max_period = MAX_PERIOD_PER_DIAGONAL * w.hypot(h);
            if st.period_um > max_period {
                let m = format!("must be at most twice the field's diagonal ({:.0} um)", max_period.floor());
                return Err(Error::invalid(path, "stripes.period_um", num(st.period_um), m));
            }
            positive(path, "stripes.width_um", st.width_um)?;
            within(path, "stripes.phase_um", st.phase_um, -10.0 * MAX_FIELD_UM, 10.0 * MAX_FIELD_UM)?;
            if st.width_um > st.period_um {
                return Err(Error::invalid(path, "stripes.width_um", num(st.width_um), "must not exceed period_um"));
            }
        }
        for (i, b) in self.barriers.iter().enumerate() {
            if b.polygon_um.len() < 3 {
                return Err(Error::invalid(
                    path,
                    format!("barriers[{i}].polygon_um"),
                    format!("{} points", b.polygon_um.len()),
                    "needs at least 3 points",
                ));
            }
            for (k, p) in b.polygon_um.iter().enumerate() {
                finite(path, &format!("barriers[{i}].polygon_um[{k}][0]"), p[0])?;
                finite(path, &format!("barriers[{i}].polygon_um[{k}][1]"), p[1])?;
            }
        }
        for (i, s) in self.sources.iter().enumerate() {
            let f = |n: &str| format!("sources[{i}].{n}");
            finite(path, &f("x_um"), s.x_um)?;
            finite(path, &f("y_um"), s.y_um)?;
            finite(path, &f("rate"), s.rate)?;
            if !(0.0..=w).contains(&s.x_um) || !(0.0..=h).contains(&s.y_um) {
                return Err(Error::invalid(path, f("x_um"), format!("({}, {})", s.x_um, s.y_um), "outside the field"));
            }
            if s.rate < 0.0 {
                return Err(Error::invalid(path, f("rate"), num(s.rate), "must be >= 0"));
            }
        }
        finite(path, "background.A", self.background.a)?;
        if self.background.a < 0.0 {
            return Err(Error::invalid(path, "background.A", num(self.background.a), "must be >= 0"));
        }
        if let Some(o) = &self.observed {
            for (k, oc) in o.connections.iter().enumerate() {
                for (name, id) in [("a", oc.a), ("b", oc.b)] {
                    if ids.binary_search(&id).is_err() {
                        return Err(Error::invalid(path, format!("observed.connections[{k}].{name}"), id, "no soma has this id"));
                    }
                }
                if !(oc.length_um.is_finite() && oc.length_um >= 0.0) {
                    let f = format!("observed.connections[{k}].length_um");
                    return Err(Error::invalid(path, f, num(oc.length_um), "must be a finite number >= 0"));
                }
            }
            if let Some(a) = &o.alignment {
                within(path, "observed.alignment.order_parameter", a.order_parameter, -1.0, 1.0)?;
                within(path, "observed.alignment.fraction_within_10deg", a.fraction_within_10deg, 0.0, 1.0)?;
            }
            within(path, "observed.neurite_length_um", o.neurite_length_um, 0.0, f64::MAX)?;
            let bin = o.connection_length_histogram.bin_um;
            if !(bin.is_finite() && bin > 0.0) {
                return Err(Error::invalid(path, "observed.connection_length_histogram.bin_um", num(bin), "must be > 0"));
            }
        }
        if let Some(act) = &self.activity {
            for (g, grp) in act.groups.iter().enumerate() {
                for id in grp {
                    if ids.binary_search(id).is_err() {
                        return Err(Error::invalid(path, format!("activity.groups[{g}]"), id, "no soma has this id"));
                    }
                }
            }
        }
        Ok(())
    }

    /// Index of the soma with id `id`.
    pub fn soma_index(&self, id: u32) -> Option<usize> {
        self.somata.iter().position(|s| s.id == id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_cells() -> Culture {
        let mut c = Culture::new(500.0, 300.0);
        for (i, x) in [100.0, 400.0].into_iter().enumerate() {
            c.somata.push(Soma { id: i as u32, x_um: x, y_um: 150.0, radius_um: 6.0, kind: SomaKind::Normal });
        }
        c
    }

    #[test]
    fn roundtrip_json() {
        let mut c = two_cells();
        c.stripes = Some(Stripes { angle_deg: 30.0, period_um: 50.0, width_um: 10.0, phase_um: 3.0 });
        let s = serde_json::to_string(&c).unwrap();
        let back: Culture = serde_json::from_str(&s).unwrap();
        assert_eq!(c, back);
        back.validate(Path::new("x.json")).unwrap();
    }

    #[test]
    fn unknown_field_is_rejected() {
        let s = r#"{"schema":"selfwire.culture/1","size_um":[10,10],"somata":[],"colour":1}"#;
        let e = serde_json::from_str::<Culture>(s).unwrap_err().to_string();
        assert!(e.contains("colour"), "{e}");
    }

    #[test]
    fn validation_names_field_and_value() {
        let mut c = two_cells();
        c.somata[1].x_um = 900.0;
        let e = c.validate(Path::new("c.json")).unwrap_err().to_string();
        assert_eq!(e, "c.json: somata[1].x_um = 900: outside the field [0, 500]");
        let mut c = two_cells();
        c.somata[0].radius_um = f64::NAN;
        let e = c.validate(Path::new("c.json")).unwrap_err().to_string();
        assert!(e.contains("somata[0].radius_um = NaN"), "{e}");
        let mut c = two_cells();
        c.stripes = Some(Stripes { angle_deg: 0.0, period_um: 0.0, width_um: 1.0, phase_um: 0.0 });
        assert!(c.validate(Path::new("c")).unwrap_err().to_string().contains("period_um"));
        let mut c = two_cells();
        c.somata[1].id = 0;
        assert!(c.validate(Path::new("c")).unwrap_err().to_string().contains("duplicate"));
    }

    #[test]
    fn out_of_range_values_are_refused_with_file_field_and_value() {
        let check = |f: &dyn Fn(&mut Culture), needle: &str| {
            let mut c = two_cells();
            f(&mut c);
            let e = c.validate(Path::new("c.json")).unwrap_err().to_string();
            assert!(e.starts_with("c.json: ") && e.contains(needle), "{e}");
            assert!(e.len() < 200, "{e}");
        };
        check(&|c| c.somata[0].radius_um = 1e6, "somata[0].radius_um = 1e6: larger than the field");
        let st = Stripes { angle_deg: 0.0, period_um: 50.0, width_um: 10.0, phase_um: 0.0 };
        check(&|c| c.stripes = Some(Stripes { period_um: 1e300, ..st }), "stripes.period_um = 1e300: must be at most twice");
        check(&|c| c.stripes = Some(Stripes { angle_deg: 1e300, ..st }), "stripes.angle_deg = 1e300: must be in [-360, 360]");
        check(&|c| c.somata[0].x_um = 1e308, "somata[0].x_um = 1e308: outside");
        let obs = Observed {
            connections: vec![],
            contacts: Contacts::Soma,
            connection_length_histogram: Histogram { bin_um: 25.0, counts: vec![] },
            alignment: Some(Alignment { order_parameter: 7.0, fraction_within_10deg: 0.2 }),
            neurite_length_um: 1.0,
            soma_count: 2,
        };
        check(&|c| c.observed = Some(obs.clone()), "observed.alignment.order_parameter = 7: must be in [-1, 1]");
        let bad_id = Observed { alignment: None, connections: vec![ObservedConnection { a: 0, b: 9, length_um: 3.0, contact: None }], ..obs.clone() };
        check(&|c| c.observed = Some(bad_id.clone()), "observed.connections[0].b = 9: no soma has this id");
        // In range: accepted.
        let mut c = two_cells();
        c.stripes = Some(Stripes { angle_deg: -170.0, ..st });
        c.observed = Some(Observed { alignment: Some(Alignment { order_parameter: -1.0, fraction_within_10deg: 1.0 }), ..obs });
        c.validate(Path::new("c.json")).unwrap();
    }

    #[test]
    fn stripes_membership_follows_normal_and_phase() {
        // Horizontal stripes (axis along +x): the normal is +y.
        let s = Stripes { angle_deg: 0.0, period_um: 20.0, width_um: 5.0, phase_um: 2.0 };
        assert!(s.contains(123.0, 3.0));
        assert!(!s.contains(123.0, 8.0));
        assert!(s.contains(0.0, 22.5));
        // Axial: 180 degrees is the same pattern up to the sign of the normal.
        let v = Stripes { angle_deg: 90.0, period_um: 20.0, width_um: 5.0, phase_um: 0.0 };
        // Axis along +y, normal is -x.
        assert!(v.contains(-1.0, 50.0));
        assert!(!v.contains(1.0, 50.0));
    }

    #[test]
    fn polygon_contains() {
        let b = Barrier { polygon_um: vec![[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]] };
        assert!(b.contains(5.0, 5.0));
        assert!(!b.contains(15.0, 5.0));
    }
}
