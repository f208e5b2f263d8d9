//! Configuration for `model`: the vehicle TOML (mass, inertia, CG/CB, hydrostatics, added mass, damping)
//! parsed into raw structs and resolved into a checked [`VehicleParams`].
//!
//! File layout (see `config/bluerov2-heavy.toml`):
//!
//! ```toml
//! name = "…"
//! [rigid_body]     mass_kg, inertia_diag_kg_m2 = [3] | inertia_kg_m2 = [[3]; 3], r_g_m = [3]
//! [hydrostatics]   r_b_m = [3], and either gravity_m_s2 + water_density_kg_m3 + displaced_volume_m3
//!                  (W = m g, B = ρ g ∇) or weight_n + buoyancy_n
//! [added_mass]     diagonal = [6] | full = [[6]; 6]      (M_A, positive magnitudes)
//! [damping]        linear = [6], quadratic = [6]          (positive magnitudes)
//! ```
//!
//! Resolution checks every number (finite, within a stated range), matrix sizes, symmetry, that the
//! inertia is positive definite, that M_A is positive semi-definite and that M = M_RB + M_A is positive
//! definite; each error names the field and the allowed range.

use std::path::Path;

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};
use serde::Deserialize;

use super::{check_range, ConfigError, Document, Origin};
use crate::model::{Vehicle, VehicleParams};

/// The default vehicle: set A (von Benzon et al. 2022).
pub const DEFAULT: &str = "bluerov2-heavy.toml";
/// The alternative set B (Wu 2018).
pub const WU2018: &str = "bluerov2-heavy-wu2018.toml";

/// ArduSub SITL's physics as a vehicle (the bench grid's `sitl-like` point).
pub const SITL_LIKE: &str = "sitl-like.toml";

/// Shipped `config/` documents of this area, embedded in the binary.
pub const BUILTIN: &[(&str, &str)] = &[
    (DEFAULT, include_str!("../../config/bluerov2-heavy.toml")),
    (
        WU2018,
        include_str!("../../config/bluerov2-heavy-wu2018.toml"),
    ),
    (SITL_LIKE, include_str!("../../config/sitl-like.toml")),
];

// Allowed ranges: generous bounds for a small ROV that still catch unit slips (g for kg, cm for m).
const MASS_MAX_KG: f64 = 1000.0;
const INERTIA_MAX_KG_M2: f64 = 100.0;
const OFFSET_MAX_M: f64 = 2.0;
const GRAVITY_RANGE_M_S2: (f64, f64) = (9.7, 9.9);
/// Fresh water (≈998) to dense sea water.
const DENSITY_RANGE_KG_M3: (f64, f64) = (990.0, 1050.0);
const VOLUME_MAX_M3: f64 = 10.0;
const FORCE_MAX_N: f64 = 1.0e4;
/// B / W: a vehicle further from neutral than this is a typo, not a ROV.
const BUOYANCY_RATIO_RANGE: (f64, f64) = (0.5, 2.0);
const ADDED_MASS_MAX: f64 = 1000.0;
const DAMPING_MAX: f64 = 1.0e4;
/// Relative tolerance for symmetry of full matrices and for semi-definiteness of M_A.
const MATRIX_RTOL: f64 = 1e-9;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVehicle {
    name: Option<String>,
    rigid_body: RawRigidBody,
    hydrostatics: RawHydrostatics,
    added_mass: RawAddedMass,
    damping: RawDamping,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRigidBody {
    mass_kg: f64,
    inertia_diag_kg_m2: Option<Vec<f64>>,
    inertia_kg_m2: Option<Vec<Vec<f64>>>,
    r_g_m: Vec<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHydrostatics {
    r_b_m: Vec<f64>,
    gravity_m_s2: Option<f64>,
    water_density_kg_m3: Option<f64>,
    displaced_volume_m3: Option<f64>,
    weight_n: Option<f64>,
    buoyancy_n: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAddedMass {
    diagonal: Option<Vec<f64>>,
    full: Option<Vec<Vec<f64>>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDamping {
    linear: Vec<f64>,
    quadratic: Vec<f64>,
}

/// Loads a vehicle file, or the embedded [`DEFAULT`] (set A) when `path` is `None`.
pub fn load(path: Option<&Path>) -> Result<VehicleParams, ConfigError> {
    from_document(&Document::load(path, DEFAULT)?)
}

/// Loads a vehicle file (or the embedded default) and builds the [`Vehicle`] from it; the parameters
/// were already checked to make one, so the only errors are configuration errors.
pub fn load_vehicle(path: Option<&Path>) -> Result<Vehicle, ConfigError> {
    let params = load(path)?;
    let origin = path.map_or(Origin::Builtin(DEFAULT), |p| Origin::File(p.to_owned()));
    Vehicle::new(params).map_err(|e| ConfigError::new(&origin, "-", e.to_string()))
}

/// Loads an embedded vehicle by name: `"bluerov2-heavy-wu2018.toml"` or `"bluerov2-heavy-wu2018"`.
pub fn load_builtin(name: &str) -> Result<VehicleParams, ConfigError> {
    let wanted = name.strip_suffix(".toml").unwrap_or(name);
    let Some(&(static_name, text)) = BUILTIN
        .iter()
        .find(|(n, _)| n.strip_suffix(".toml") == Some(wanted))
    else {
        let known: Vec<&str> = BUILTIN.iter().map(|(n, _)| *n).collect();
        return Err(ConfigError::new(
            &Origin::Builtin("vehicle"),
            "-",
            format!("no embedded vehicle `{name}`; known: {}", known.join(", ")),
        ));
    };
    from_document(&Document {
        origin: Origin::Builtin(static_name),
        text: text.to_owned(),
    })
}

/// Parses and resolves one vehicle document.
pub fn from_document(doc: &Document) -> Result<VehicleParams, ConfigError> {
    let raw: RawVehicle = doc.parse()?;
    resolve(&doc.origin, raw)
}

fn resolve(origin: &Origin, raw: RawVehicle) -> Result<VehicleParams, ConfigError> {
    let err = |field: &str, message: String| ConfigError::new(origin, field, message);
    let rb = &raw.rigid_body;
    let hs = &raw.hydrostatics;

    let mass_kg = positive(origin, "rigid_body.mass_kg", rb.mass_kg, MASS_MAX_KG, "kg")?;
    let inertia_kg_m2 = inertia(origin, rb)?;
    let r_g_m = offset(origin, "rigid_body.r_g_m", &rb.r_g_m)?;
    let r_b_m = offset(origin, "hydrostatics.r_b_m", &hs.r_b_m)?;
    let (weight_n, buoyancy_n) = weight_and_buoyancy(origin, hs, mass_kg)?;
    let added_mass = added_mass(origin, &raw.added_mass)?;
    let d_lin = vector6(origin, "damping.linear", &raw.damping.linear, DAMPING_MAX)?;
    let d_quad = vector6(
        origin,
        "damping.quadratic",
        &raw.damping.quadratic,
        DAMPING_MAX,
    )?;

    let name = raw.name.unwrap_or_else(|| origin.to_string());
    let params = VehicleParams {
        name,
        mass_kg,
        inertia_kg_m2,
        r_g_m,
        r_b_m,
        weight_n,
        buoyancy_n,
        added_mass,
        d_lin,
        d_quad,
    };
    // M_RB is positive definite iff the inertia about the CG, I_b − m Sᵀ(r_G) S(r_G), is.
    let s = crate::model::smtrx(&r_g_m);
    if (inertia_kg_m2 - s.transpose() * s * mass_kg)
        .cholesky()
        .is_none()
    {
        return Err(err(
            "rigid_body.r_g_m",
            "the inertia about the CG (I_CO − m S(r_g)ᵀS(r_g)) is not positive definite: r_g is too \
             far from the CO for this inertia"
                .to_owned(),
        ));
    }
    Vehicle::new(params.clone()).map_err(|e| err("-", e.to_string()))?;
    Ok(params)
}

/// `value` finite and in (0, max].
fn positive(
    origin: &Origin,
    field: &str,
    value: f64,
    max: f64,
    unit: &str,
) -> Result<f64, ConfigError> {
    if value.is_finite() && value > 0.0 && value <= max {
        Ok(value)
    } else {
        Err(ConfigError::new(
            origin,
            field,
            format!("{value} is outside the allowed range (0, {max}] {unit}"),
        ))
    }
}

fn length(origin: &Origin, field: &str, len: usize, want: usize) -> Result<(), ConfigError> {
    if len == want {
        Ok(())
    } else {
        Err(ConfigError::new(
            origin,
            field,
            format!("has {len} entries, expected {want}"),
        ))
    }
}

fn offset(origin: &Origin, field: &str, v: &[f64]) -> Result<Vector3<f64>, ConfigError> {
    length(origin, field, v.len(), 3)?;
    let mut out = Vector3::zeros();
    for (i, &x) in v.iter().enumerate() {
        out[i] = check_range(
            origin,
            &format!("{field}[{i}]"),
            x,
            -OFFSET_MAX_M,
            OFFSET_MAX_M,
            "m",
        )?;
    }
    Ok(out)
}

fn vector6(origin: &Origin, field: &str, v: &[f64], max: f64) -> Result<Vector6<f64>, ConfigError> {
    length(origin, field, v.len(), 6)?;
    let mut out = Vector6::zeros();
    for (i, &x) in v.iter().enumerate() {
        out[i] = check_range(origin, &format!("{field}[{i}]"), x, 0.0, max, "(SI)")?;
    }
    Ok(out)
}

/// A full N×N matrix: size, entries within ±max, symmetric; returned exactly symmetrised.
fn full_matrix<const N: usize>(
    origin: &Origin,
    field: &str,
    rows: &[Vec<f64>],
    max: f64,
) -> Result<nalgebra::SMatrix<f64, N, N>, ConfigError> {
    length(origin, field, rows.len(), N)?;
    let mut m = nalgebra::SMatrix::<f64, N, N>::zeros();
    for (i, row) in rows.iter().enumerate() {
        length(origin, &format!("{field}[{i}]"), row.len(), N)?;
        for (j, &x) in row.iter().enumerate() {
            m[(i, j)] = check_range(origin, &format!("{field}[{i}][{j}]"), x, -max, max, "(SI)")?;
        }
    }
    let scale = m.amax().max(f64::MIN_POSITIVE);
    for i in 0..N {
        for j in 0..i {
            if (m[(i, j)] - m[(j, i)]).abs() > MATRIX_RTOL * scale {
                return Err(ConfigError::new(
                    origin,
                    field,
                    format!(
                        "must be symmetric: [{i}][{j}] = {} but [{j}][{i}] = {}",
                        m[(i, j)],
                        m[(j, i)]
                    ),
                ));
            }
        }
    }
    Ok((m + m.transpose()) * 0.5)
}

fn one_of<'a, A, B>(
    origin: &Origin,
    field_a: &str,
    a: &'a Option<A>,
    field_b: &str,
    b: &'a Option<B>,
) -> Result<Result<&'a A, &'a B>, ConfigError> {
    match (a, b) {
        (Some(a), None) => Ok(Ok(a)),
        (None, Some(b)) => Ok(Err(b)),
        (Some(_), Some(_)) => Err(ConfigError::new(
            origin,
            field_b,
            format!("give either `{field_a}` or `{field_b}`, not both"),
        )),
        (None, None) => Err(ConfigError::new(
            origin,
            field_a,
            format!("missing: give `{field_a}` or `{field_b}`"),
        )),
    }
}

fn inertia(origin: &Origin, rb: &RawRigidBody) -> Result<Matrix3<f64>, ConfigError> {
    let diag_field = "rigid_body.inertia_diag_kg_m2";
    let full_field = "rigid_body.inertia_kg_m2";
    let m = match one_of(
        origin,
        diag_field,
        &rb.inertia_diag_kg_m2,
        full_field,
        &rb.inertia_kg_m2,
    )? {
        Ok(diag) => {
            length(origin, diag_field, diag.len(), 3)?;
            let mut d = Vector3::zeros();
            for (i, &x) in diag.iter().enumerate() {
                d[i] = positive(
                    origin,
                    &format!("{diag_field}[{i}]"),
                    x,
                    INERTIA_MAX_KG_M2,
                    "kg m²",
                )?;
            }
            Matrix3::from_diagonal(&d)
        }
        Err(rows) => {
            let m = full_matrix::<3>(origin, full_field, rows, INERTIA_MAX_KG_M2)?;
            if m.cholesky().is_none() {
                return Err(ConfigError::new(
                    origin,
                    full_field,
                    "must be positive definite (all principal moments > 0)",
                ));
            }
            m
        }
    };
    Ok(m)
}

fn added_mass(origin: &Origin, raw: &RawAddedMass) -> Result<Matrix6<f64>, ConfigError> {
    match one_of(
        origin,
        "added_mass.diagonal",
        &raw.diagonal,
        "added_mass.full",
        &raw.full,
    )? {
        Ok(diag) => Ok(Matrix6::from_diagonal(&vector6(
            origin,
            "added_mass.diagonal",
            diag,
            ADDED_MASS_MAX,
        )?)),
        Err(rows) => {
            let m = full_matrix::<6>(origin, "added_mass.full", rows, ADDED_MASS_MAX)?;
            let min_eig = m.symmetric_eigenvalues().min();
            if min_eig < -MATRIX_RTOL * m.amax() {
                return Err(ConfigError::new(
                    origin,
                    "added_mass.full",
                    format!(
                        "must be positive semi-definite (smallest eigenvalue {min_eig:.6e} < 0)"
                    ),
                ));
            }
            Ok(m)
        }
    }
}

/// (W, B) from either g, ρ and ∇ (W = m g, B = ρ g ∇) or W and B given directly.
fn weight_and_buoyancy(
    origin: &Origin,
    hs: &RawHydrostatics,
    mass_kg: f64,
) -> Result<(f64, f64), ConfigError> {
    let direct = hs.weight_n.is_some() || hs.buoyancy_n.is_some();
    let derived = [
        ("hydrostatics.gravity_m_s2", hs.gravity_m_s2),
        ("hydrostatics.water_density_kg_m3", hs.water_density_kg_m3),
        ("hydrostatics.displaced_volume_m3", hs.displaced_volume_m3),
    ];
    let (w, b) = if direct {
        if let Some((field, _)) = derived.iter().find(|(_, v)| v.is_some()) {
            return Err(ConfigError::new(
                origin,
                *field,
                "not used with weight_n/buoyancy_n: give either weight_n and buoyancy_n, or \
                 gravity_m_s2, water_density_kg_m3 and displaced_volume_m3",
            ));
        }
        let get = |field: &str, v: Option<f64>| {
            v.ok_or_else(|| {
                ConfigError::new(
                    origin,
                    field,
                    "missing (weight_n and buoyancy_n go together)",
                )
            })
            .and_then(|v| positive(origin, field, v, FORCE_MAX_N, "N"))
        };
        (
            get("hydrostatics.weight_n", hs.weight_n)?,
            get("hydrostatics.buoyancy_n", hs.buoyancy_n)?,
        )
    } else {
        if let Some((field, _)) = derived.iter().find(|(_, v)| v.is_none()) {
            return Err(ConfigError::new(
                origin,
                *field,
                "missing: give gravity_m_s2, water_density_kg_m3 and displaced_volume_m3, or \
                 weight_n and buoyancy_n",
            ));
        }
        let (g_lo, g_hi) = GRAVITY_RANGE_M_S2;
        let (rho_lo, rho_hi) = DENSITY_RANGE_KG_M3;
        let g = check_range(
            origin,
            derived[0].0,
            hs.gravity_m_s2.unwrap_or(f64::NAN),
            g_lo,
            g_hi,
            "m/s²",
        )?;
        let rho = check_range(
            origin,
            derived[1].0,
            hs.water_density_kg_m3.unwrap_or(f64::NAN),
            rho_lo,
            rho_hi,
            "kg/m³",
        )?;
        let vol = positive(
            origin,
            derived[2].0,
            hs.displaced_volume_m3.unwrap_or(f64::NAN),
            VOLUME_MAX_M3,
            "m³",
        )?;
        (mass_kg * g, rho * g * vol)
    };
    let ratio = b / w;
    let (lo, hi) = BUOYANCY_RATIO_RANGE;
    if !(lo..=hi).contains(&ratio) {
        return Err(ConfigError::new(
            origin,
            "hydrostatics",
            format!("buoyancy/weight = {ratio:.3} (B = {b:.2} N, W = {w:.2} N) is outside the allowed range [{lo}, {hi}]"),
        ));
    }
    Ok((w, b))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<VehicleParams, ConfigError> {
        from_document(&Document {
            origin: Origin::Builtin("test.toml"),
            text: text.to_owned(),
        })
    }

    fn default_text() -> &'static str {
        BUILTIN[0].1
    }

    #[test]
    fn set_a_resolves_to_the_published_figures() {
        let p = load(None).unwrap();
        assert_eq!(p.mass_kg, 13.5);
        // W = m g, B = ρ g ∇ with ρ = 1000 kg/m³, g = 9.81 m/s², ∇ = 0.0134 m³.
        assert!((p.weight_n - 13.5 * 9.81).abs() < 1e-12);
        assert!((p.buoyancy_n - 1000.0 * 9.81 * 0.0134).abs() < 1e-12);
        assert_eq!(p.added_mass[(2, 2)], 18.68);
        assert_eq!(p.inertia_kg_m2[(1, 1)], 0.23);
        assert_eq!(p.r_b_m, Vector3::new(0.0, 0.0, -0.01));
        assert_eq!(p.d_quad[0], 141.0);
    }

    #[test]
    fn set_b_by_name() {
        let p = load_builtin("bluerov2-heavy-wu2018").unwrap();
        assert_eq!((p.weight_n, p.buoyancy_n), (112.8, 114.8));
        assert_eq!(p.r_g_m, Vector3::new(0.0, 0.0, 0.02));
        assert_eq!(p.d_quad[0], 18.18);
        assert_eq!(load_builtin(WU2018).unwrap(), p);
        assert!(load_builtin("nope").is_err());
    }

    #[test]
    fn unknown_field_is_named() {
        let text = default_text().replace("mass_kg = 13.5", "mass_kg = 13.5\nmas_kg = 1.0");
        let e = parse(&text).unwrap_err();
        assert!(e.message.contains("mas_kg"), "{e}");
        assert!(e.field.starts_with("line "), "{e}");
    }

    #[test]
    fn negative_mass_names_field_and_range() {
        let e = parse(&default_text().replace("mass_kg = 13.5", "mass_kg = -13.5")).unwrap_err();
        assert_eq!(e.field, "rigid_body.mass_kg");
        assert!(e.message.contains("(0, 1000]"), "{e}");
    }

    #[test]
    fn negative_damping_and_nan_are_rejected() {
        let e = parse(&default_text().replace("linear = [13.7,", "linear = [-13.7,")).unwrap_err();
        assert_eq!(e.field, "damping.linear[0]");
        let e = parse(
            &default_text().replace("r_b_m = [0.0, 0.0, -0.01]", "r_b_m = [0.0, nan, -0.01]"),
        )
        .unwrap_err();
        assert_eq!(e.field, "hydrostatics.r_b_m[1]");
    }

    #[test]
    fn wrong_sizes_are_rejected() {
        let e = parse(&default_text().replace(
            "diagonal = [6.36, 7.12, 18.68, 0.189, 0.135, 0.222]",
            "diagonal = [6.36, 7.12, 18.68]",
        ))
        .unwrap_err();
        assert_eq!(e.field, "added_mass.diagonal");
        let e = parse(&default_text().replace(
            "inertia_diag_kg_m2 = [0.26, 0.23, 0.37]",
            "inertia_kg_m2 = [[0.26, 0.0, 0.0], [0.0, 0.23, 0.0]]",
        ))
        .unwrap_err();
        assert_eq!(e.field, "rigid_body.inertia_kg_m2");
    }

    #[test]
    fn full_matrices_are_checked() {
        let asym = default_text().replace(
            "inertia_diag_kg_m2 = [0.26, 0.23, 0.37]",
            "inertia_kg_m2 = [[0.26, 0.01, 0.0], [0.0, 0.23, 0.0], [0.0, 0.0, 0.37]]",
        );
        let e = parse(&asym).unwrap_err();
        assert!(e.message.contains("symmetric"), "{e}");
        let indefinite = default_text().replace(
            "inertia_diag_kg_m2 = [0.26, 0.23, 0.37]",
            "inertia_kg_m2 = [[0.26, 0.3, 0.0], [0.3, 0.23, 0.0], [0.0, 0.0, 0.37]]",
        );
        assert!(parse(&indefinite)
            .unwrap_err()
            .message
            .contains("positive definite"));
        // A full M_A with a negative eigenvalue (off-diagonal larger than the diagonal).
        let rows = "[[6.36, 10.0, 0, 0, 0, 0], [10.0, 7.12, 0, 0, 0, 0], [0, 0, 18.68, 0, 0, 0], \
                    [0, 0, 0, 0.189, 0, 0], [0, 0, 0, 0, 0.135, 0], [0, 0, 0, 0, 0, 0.222]]";
        let not_psd = default_text().replace(
            "diagonal = [6.36, 7.12, 18.68, 0.189, 0.135, 0.222]",
            &format!("full = {rows}"),
        );
        let e = parse(&not_psd).unwrap_err();
        assert_eq!(e.field, "added_mass.full");
        assert!(e.message.contains("semi-definite"), "{e}");
        // The same matrix as diagonal entries in full form is accepted and equals the diagonal set.
        let rows = "[[6.36, 0, 0, 0, 0, 0], [0, 7.12, 0, 0, 0, 0], [0, 0, 18.68, 0, 0, 0], \
                    [0, 0, 0, 0.189, 0, 0], [0, 0, 0, 0, 0.135, 0], [0, 0, 0, 0, 0, 0.222]]";
        let full = default_text().replace(
            "diagonal = [6.36, 7.12, 18.68, 0.189, 0.135, 0.222]",
            &format!("full = {rows}"),
        );
        assert_eq!(
            parse(&full).unwrap().added_mass,
            load(None).unwrap().added_mass
        );
    }

    #[test]
    fn hydrostatics_modes_do_not_mix() {
        let both = default_text().replace(
            "gravity_m_s2 = 9.81",
            "gravity_m_s2 = 9.81\nweight_n = 132.0",
        );
        let e = parse(&both).unwrap_err();
        assert_eq!(e.field, "hydrostatics.gravity_m_s2");
        let missing = default_text().replace("displaced_volume_m3 = 0.0134", "");
        assert_eq!(
            parse(&missing).unwrap_err().field,
            "hydrostatics.displaced_volume_m3"
        );
        let tenfold = default_text().replace(
            "displaced_volume_m3 = 0.0134",
            "displaced_volume_m3 = 0.134",
        );
        assert_eq!(parse(&tenfold).unwrap_err().field, "hydrostatics");
        let density =
            default_text().replace("water_density_kg_m3 = 1000.0", "water_density_kg_m3 = 1.0");
        let e = parse(&density).unwrap_err();
        assert_eq!(e.field, "hydrostatics.water_density_kg_m3");
        assert!(e.message.contains("[990, 1050]"), "{e}");
    }

    #[test]
    fn cg_far_from_co_is_rejected() {
        let text = default_text().replace("r_g_m = [0.0, 0.0, 0.0]", "r_g_m = [0.0, 0.0, 0.5]");
        assert_eq!(parse(&text).unwrap_err().field, "rigid_body.r_g_m");
    }
}
