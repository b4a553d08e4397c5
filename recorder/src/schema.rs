//! `jsonschema` schemas of the log's channels.
//!
//! The project's own records get a schema built from their field table
//! ([`LogRecord::FIELDS`]). The Foxglove well-known types use the official JSON schemas of
//! the npm package `@foxglove/schemas` 2.1.0, copied verbatim into `recorder/schemas/` and
//! embedded here. Foxglove drops a topic whose schema has an object without `properties`
//! (docs/PLATFORM.md); every object here has one.

use serde_json::{Map, Value, json};

use crate::messages::{FieldKind, LogRecord};

/// Official JSON schema of `foxglove.FrameTransforms` (`@foxglove/schemas` 2.1.0).
pub const FOXGLOVE_FRAME_TRANSFORMS: &str =
    include_str!("../schemas/foxglove.FrameTransforms.json");
/// Official JSON schema of `foxglove.SceneUpdate` (`@foxglove/schemas` 2.1.0).
pub const FOXGLOVE_SCENE_UPDATE: &str = include_str!("../schemas/foxglove.SceneUpdate.json");
/// Official JSON schema of `foxglove.Log` (`@foxglove/schemas` 2.1.0).
pub const FOXGLOVE_LOG: &str = include_str!("../schemas/foxglove.Log.json");

/// The schema of a record type: an object with one property per field, all required.
pub fn record_schema<R: LogRecord>() -> Value {
    let mut props = Map::new();
    let mut required = Vec::with_capacity(R::FIELDS.len());
    for field in R::FIELDS {
        let mut prop = match field.kind {
            FieldKind::Integer => json!({"type": "integer", "minimum": 0}),
            // serde_json writes a non-finite number as `null`; the schema still says
            // "number" (Foxglove's schema parser wants one type per field), so such a value
            // is visible as a schema violation, which is what it is.
            FieldKind::Number => json!({"type": "number"}),
            FieldKind::Vec3 => json!({
                "type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3
            }),
            FieldKind::Bool => json!({"type": "boolean"}),
            FieldKind::Text => json!({"type": "string"}),
            FieldKind::IntegerArray => {
                json!({"type": "array", "items": {"type": "integer", "minimum": 0}})
            }
            FieldKind::TextArray => json!({"type": "array", "items": {"type": "string"}}),
        };
        if let Value::Object(m) = &mut prop {
            m.insert("description".into(), Value::from(field.description));
        }
        props.insert(field.name.into(), prop);
        required.push(Value::from(field.name));
    }
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": R::SCHEMA_NAME,
        "description": R::DESCRIPTION,
        "type": "object",
        "properties": props,
        "required": required,
    })
}

/// The schema of a record type as the bytes stored in the MCAP schema record.
pub fn record_schema_bytes<R: LogRecord>() -> Vec<u8> {
    // Serialising a `Value` cannot fail.
    serde_json::to_vec_pretty(&record_schema::<R>()).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::*;

    fn keys_match<R: LogRecord + Default>() {
        let value = serde_json::to_value(R::default()).unwrap();
        let mut keys: Vec<_> = value.as_object().unwrap().keys().cloned().collect();
        keys.sort();
        let schema = record_schema::<R>();
        let mut props: Vec<_> = schema["properties"]
            .as_object()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        props.sort();
        assert_eq!(keys, props, "{}", R::SCHEMA_NAME);
    }

    #[test]
    fn when_record_is_serialised_expect_keys_equal_schema_properties() {
        keys_match::<SensorRecord>();
        keys_match::<TorqueCmdRecord>();
        keys_match::<GatedTorqueRecord>();
        keys_match::<ControllerStateRecord>();
        keys_match::<SupervisorStateRecord>();
        keys_match::<EventRecord>();
        keys_match::<RecorderStatsRecord>();
    }

    #[test]
    fn when_foxglove_schemas_are_parsed_expect_their_titles() {
        for (text, title) in [
            (FOXGLOVE_FRAME_TRANSFORMS, "foxglove.FrameTransforms"),
            (FOXGLOVE_SCENE_UPDATE, "foxglove.SceneUpdate"),
            (FOXGLOVE_LOG, "foxglove.Log"),
        ] {
            let v: Value = serde_json::from_str(text).unwrap();
            assert_eq!(v["title"], title);
        }
    }
}
