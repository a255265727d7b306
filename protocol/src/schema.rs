//! The OpenAPI schemas of the `dem` types inside the protocol's bodies, which do not derive
//! utoipa's `ToSchema` (the physics library knows nothing of HTTP).

use utoipa::openapi::schema::{ObjectBuilder, OneOfBuilder, Schema, Type};
use utoipa::openapi::RefOr;
use utoipa::{PartialSchema, ToSchema};

use crate::Work;

fn object(description: &str) -> ObjectBuilder {
    ObjectBuilder::new()
        .schema_type(Type::Object)
        .description(Some(description))
}

/// `dem::Scene`: every field optional, the paper's defaults.
pub fn scene() -> Schema {
    object(
        "dem::Scene: the parameters of one uplift test in reduced units (GET /api/fields lists \
         every field with its unit, default and range).",
    )
    .build()
    .into()
}

/// `dem::PackingParams`: the scene fields a packing depends on.
pub fn packing_params() -> Schema {
    let names: Vec<&str> = dem::fields::SCENE_FIELDS
        .iter()
        .filter(|f| f.packing)
        .map(|f| f.name)
        .collect();
    object(&format!(
        "dem::PackingParams: the scene fields the packing depends on ({}), all required.",
        names.join(", ")
    ))
    .build()
    .into()
}

/// `dem::UpliftResult`, or null for a packing job.
pub fn uplift_result() -> Schema {
    object(
        "dem::UpliftResult, the whole result of the uplift test (f0, t_peak, f_post, ..., \
         series, warnings, snapshot when asked); null or absent for packing jobs.",
    )
    .build()
    .into()
}

/// One variant of [`Work`]: `{kind: KIND, payload: PAYLOAD}`.
fn variant(kind: &str, payload: Schema) -> Schema {
    ObjectBuilder::new()
        .schema_type(Type::Object)
        .property(
            "kind",
            ObjectBuilder::new()
                .schema_type(Type::String)
                .enum_values(Some([kind])),
        )
        .required("kind")
        .property("payload", payload)
        .required("payload")
        .into()
}

impl PartialSchema for Work {
    fn schema() -> RefOr<Schema> {
        OneOfBuilder::new()
            .item(variant("packing", packing_params()))
            .item(variant("uplift", scene()))
            .description(Some(
                "The job's kind and its input: PackingParams for a packing job, a Scene for an \
                 uplift job.",
            ))
            .into()
    }
}

impl ToSchema for Work {}
