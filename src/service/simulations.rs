//! `/v1/simulations`: a simulation is the metadata its Gadget files do not carry (cosmology,
//! units, softening, where the Lagrangian positions come from, an optional analytic spectrum),
//! under a name unique to its owner. Snapshots are uploaded under it and jobs run on it.

use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use ttt_core::analysis::spec::{
    CosmologySpec, LagrangianSpec, SpecError, SpectrumSpec, check_softening,
};
use ttt_core::snapshot::{SnapshotUnits, VelocityConvention};

use super::AppState;
use super::auth::Caller;
use super::db::{self, Deleted, SimulationRow};
use super::error::{ApiError, AppJson, JsonBody};
use super::page::{Page, PageQuery};

/// The longest simulation name accepted, in characters.
pub const MAX_NAME_CHARS: usize = 200;

/// The body of `POST /v1/simulations`. Everything but the name has a default: Gadget's units,
/// no cosmology or spectrum (the analysis then takes them from the job spec or the headers),
/// the analysis' softening rule and the ID lattice.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewSimulation {
    /// Unique among the owner's simulations.
    pub name: String,
    /// The Friedmann model, if not the one the job spec or headers give.
    #[serde(default)]
    pub cosmology: Option<CosmologySpec>,
    /// The units of the Gadget files.
    #[serde(default)]
    pub units: UnitsInput,
    /// Comoving Plummer softening, Mpc/h.
    #[serde(default)]
    pub softening: Option<f64>,
    /// Where the Lagrangian positions q come from.
    #[serde(default)]
    pub lagrangian: LagrangianSpec,
    /// The analytic linear spectrum of the initial conditions, if known.
    #[serde(default)]
    pub spectrum: Option<SpectrumSpec>,
}

impl JsonBody for NewSimulation {
    const OBJECT_FIELDS: &'static [&'static str] =
        &["cosmology", "units", "lagrangian", "spectrum"];
}

/// The units of a simulation's Gadget files, field by field over Gadget's defaults (kpc/h,
/// 1e10 M☉/h, km/s, u = v_pec/√a). The names are those of the stored units, so a simulation's
/// `units` can be sent back as they are.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UnitsInput {
    /// One file length unit: `"kpc/h"`, `"mpc/h"`, or a number of Mpc/h.
    #[serde(default)]
    pub length_mpc_h: Option<LengthUnit>,
    /// One file mass unit, M☉/h.
    #[serde(default)]
    pub mass_msun_h: Option<f64>,
    /// One file velocity unit, km/s.
    #[serde(default)]
    pub velocity_kms: Option<f64>,
    /// `gadget_sqrt_a` (u = v_pec/√a) or `peculiar`.
    #[serde(default)]
    pub velocity: Option<VelocityConvention>,
}

/// A length unit by name or in Mpc/h.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum LengthUnit {
    /// Mpc/h.
    Mpc(f64),
    /// `kpc/h` or `mpc/h`.
    Named(String),
}

/// What is stored for a simulation (the `metadata` column) and returned beside its id.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationMetadata {
    /// The Friedmann model, or `null`.
    pub cosmology: Option<CosmologySpec>,
    /// The units of the files, resolved.
    pub units: SnapshotUnits,
    /// Comoving Plummer softening, Mpc/h, or `null`.
    pub softening: Option<f64>,
    /// The Lagrangian-position source.
    pub lagrangian: LagrangianSpec,
    /// The analytic spectrum, or `null`.
    pub spectrum: Option<SpectrumSpec>,
}

/// A simulation as the API shows it.
#[derive(Debug, Clone, Serialize)]
pub struct Simulation {
    /// Id (the `{id}` of its URL).
    pub id: i64,
    /// Name, unique per owner.
    pub name: String,
    /// The owning token's name.
    pub owner: String,
    /// RFC 3339, UTC.
    pub created_at: String,
    /// Everything else.
    #[serde(flatten)]
    pub metadata: SimulationMetadata,
}

impl TryFrom<SimulationRow> for Simulation {
    type Error = ApiError;

    fn try_from(row: SimulationRow) -> Result<Self, ApiError> {
        let metadata = serde_json::from_str(&row.metadata).map_err(|e| {
            anyhow::anyhow!("simulation {}: stored metadata unreadable: {e}", row.id)
        })?;
        Ok(Self {
            id: row.id,
            name: row.name,
            owner: row.owner,
            created_at: db::rfc3339(row.created_at),
            metadata,
        })
    }
}

impl NewSimulation {
    /// Checks every field and resolves the units.
    ///
    /// # Errors
    /// 422 naming the first invalid field.
    pub fn validate(self) -> Result<(String, SimulationMetadata), ApiError> {
        // The limit is on the name as sent, as the API document states it (`maxLength`).
        if self.name.chars().count() > MAX_NAME_CHARS {
            return Err(ApiError::invalid(
                "name",
                format!("longer than {MAX_NAME_CHARS} characters"),
            ));
        }
        let name = self.name.trim().to_string();
        if name.is_empty() {
            return Err(ApiError::invalid("name", "must not be empty"));
        }
        if name.chars().any(char::is_control) {
            return Err(ApiError::invalid("name", "contains control characters"));
        }
        // The job spec's own rules, so that the metadata is what a job accepts.
        let spec_error = |e: SpecError| ApiError::invalid(e.field, e.detail);
        if let Some(cosmology) = &self.cosmology {
            cosmology.validate("cosmology").map_err(spec_error)?;
        }
        let units = self.units.resolve()?;
        if let Some(eps) = self.softening {
            check_softening("softening", eps).map_err(spec_error)?;
        }
        if let LagrangianSpec::Snapshot { label } = &self.lagrangian {
            check_label(label).map_err(|d| ApiError::invalid("lagrangian.label", d))?;
        }
        // Ranges only: they bound the normalization, which the job does (a handler does no
        // numerical work).
        if let Some(p) = &self.spectrum {
            p.validate("spectrum").map_err(spec_error)?;
        }
        Ok((
            name,
            SimulationMetadata {
                cosmology: self.cosmology,
                units,
                softening: self.softening,
                lagrangian: self.lagrangian,
                spectrum: self.spectrum,
            },
        ))
    }
}

impl UnitsInput {
    fn resolve(&self) -> Result<SnapshotUnits, ApiError> {
        let base = SnapshotUnits::default();
        let length = match &self.length_mpc_h {
            None => base.length_mpc_h,
            Some(LengthUnit::Mpc(v)) => *v,
            Some(LengthUnit::Named(s)) => match s.to_ascii_lowercase().as_str() {
                "kpc/h" => 1e-3,
                "mpc/h" => 1.0,
                _ => {
                    return Err(ApiError::invalid(
                        "units.length_mpc_h",
                        format!("must be \"kpc/h\", \"mpc/h\" or a number of Mpc/h, not {s:?}"),
                    ));
                }
            },
        };
        let units = SnapshotUnits {
            length_mpc_h: length,
            mass_msun_h: self.mass_msun_h.unwrap_or(base.mass_msun_h),
            velocity_kms: self.velocity_kms.unwrap_or(base.velocity_kms),
            velocity: self.velocity.unwrap_or(base.velocity),
        };
        for (field, v) in [
            ("length_mpc_h", units.length_mpc_h),
            ("mass_msun_h", units.mass_msun_h),
            ("velocity_kms", units.velocity_kms),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ApiError::invalid(
                    format!("units.{field}"),
                    format!("{v} is not a positive number"),
                ));
            }
        }
        Ok(units)
    }
}

/// Snapshot labels become URL path segments: 1–100 letters, digits, `.`, `_` or `-`, not
/// only dots (`.` and `..` are path segments of their own to every URL parser).
///
/// # Errors
/// What is wrong with the label.
pub fn check_label(label: &str) -> Result<(), String> {
    if label.is_empty() || label.len() > 100 {
        return Err("a snapshot label has 1 to 100 characters".into());
    }
    if !label
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
    {
        return Err(format!(
            "{label:?}: a snapshot label holds only letters, digits, '.', '_' and '-'"
        ));
    }
    if label.bytes().all(|b| b == b'.') {
        return Err(format!(
            "{label:?}: a snapshot label needs a letter, digit, '_' or '-' besides dots"
        ));
    }
    Ok(())
}

/// `POST /v1/simulations` → 201 with the simulation and its `Location`.
pub async fn create(
    caller: Caller,
    State(state): State<AppState>,
    AppJson(body): AppJson<NewSimulation>,
) -> Result<Response, ApiError> {
    let (name, metadata) = body.validate()?;
    let text = serde_json::to_string(&metadata).map_err(anyhow::Error::from)?;
    let Some(id) = state.db.insert_simulation(caller.id, &name, &text).await? else {
        return Err(ApiError::Conflict(format!(
            "you already have a simulation named {name:?}"
        )));
    };
    let row = state
        .db
        .get_simulation(caller.scope(), id)
        .await?
        .ok_or_else(|| anyhow::anyhow!("simulation {id} vanished after its insert"))?;
    let simulation = Simulation::try_from(row)?;
    let location =
        HeaderValue::from_str(&format!("/v1/simulations/{id}")).map_err(anyhow::Error::from)?;
    Ok((
        StatusCode::CREATED,
        [(header::LOCATION, location)],
        axum::Json(simulation),
    )
        .into_response())
}

/// The query string of `GET /v1/simulations`.
#[derive(Debug, Clone, Default, Deserialize)]
pub struct SimulationQuery {
    /// The page.
    #[serde(flatten)]
    pub page: PageQuery,
}

/// `GET /v1/simulations?cursor=&limit=`: the caller's simulations (an admin's: everyone's).
pub async fn list(
    caller: Caller,
    State(state): State<AppState>,
    Query(query): Query<SimulationQuery>,
) -> Result<axum::Json<Page<Simulation>>, ApiError> {
    let (after, limit) = query.page.resolve()?;
    let rows = state
        .db
        .list_simulations(caller.scope(), after, i64::from(limit) + 1)
        .await?;
    let page = Page::from_overfetched(rows, limit, |r| r.id);
    let items = page
        .items
        .into_iter()
        .map(Simulation::try_from)
        .collect::<Result<_, _>>()?;
    Ok(axum::Json(Page {
        items,
        next_cursor: page.next_cursor,
    }))
}

/// `GET /v1/simulations/{id}`.
pub async fn get(
    caller: Caller,
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> Result<axum::Json<Simulation>, ApiError> {
    let row = state
        .db
        .get_simulation(caller.scope(), id)
        .await?
        .ok_or_else(|| not_found(id))?;
    Ok(axum::Json(Simulation::try_from(row)?))
}

/// `DELETE /v1/simulations/{id}` → 204; 409 while a queued or running job uses it.
pub async fn delete(
    caller: Caller,
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> Result<StatusCode, ApiError> {
    // The objects only this simulation's snapshots referred to go with it.
    let deleted = state
        .uploads
        .delete_with_objects(
            &state.db,
            id,
            async { Ok(state.db.delete_simulation(caller.scope(), id).await?) },
            |d| *d == Deleted::Deleted,
        )
        .await?;
    match deleted {
        Deleted::Deleted => Ok(StatusCode::NO_CONTENT),
        Deleted::NotFound => Err(not_found(id)),
        Deleted::InUse => Err(ApiError::Conflict(format!(
            "simulation {id} is used by a queued or running job; cancel it or wait for it to finish"
        ))),
    }
}

fn not_found(id: i64) -> ApiError {
    ApiError::NotFound(format!("no simulation {id}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn named(name: &str) -> Result<(String, SimulationMetadata), ApiError> {
        let body: NewSimulation =
            serde_json::from_value(serde_json::json!({ "name": name })).unwrap();
        body.validate()
    }

    #[test]
    fn a_name_is_held_to_its_length_as_sent_then_trimmed() {
        let longest = "å".repeat(MAX_NAME_CHARS);
        assert_eq!(named(&longest).unwrap().0, longest);
        // One more character, even a space that trimming would drop, is over the limit the
        // API document states.
        assert!(named(&format!(" {longest}")).is_err());
        assert!(named(&format!("{longest}x")).is_err());
        assert_eq!(named("  run 7 ").unwrap().0, "run 7");
        assert!(named("   ").is_err());
    }
}
