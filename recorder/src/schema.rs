//! `jsonschema` schemas of the log's channels.
//!
//! The project's own records get a schema derived from their struct ([`schemars`], the
//! field doc comments as descriptions, [`record_schema`]), draft 2020-12 with every
//! sub-schema inlined (Foxglove resolves no `$ref`). The Foxglove well-known types use the
//! official JSON schemas of the npm package `@foxglove/schemas` 2.1.0, copied verbatim into
//! `recorder/schemas/` and embedded here. Foxglove drops a topic whose schema has an object
//! without `properties` (docs/PLATFORM.md); every object here has one (a unit test checks it).

use schemars::generate::SchemaSettings;
use serde_json::Value;

use crate::messages::LogRecord;

/// Official JSON schema of `foxglove.FrameTransforms` (`@foxglove/schemas` 2.1.0).
pub const FOXGLOVE_FRAME_TRANSFORMS: &str =
    include_str!("../schemas/foxglove.FrameTransforms.json");
/// Official JSON schema of `foxglove.SceneUpdate` (`@foxglove/schemas` 2.1.0).
pub const FOXGLOVE_SCENE_UPDATE: &str = include_str!("../schemas/foxglove.SceneUpdate.json");
/// Official JSON schema of `foxglove.Log` (`@foxglove/schemas` 2.1.0).
pub const FOXGLOVE_LOG: &str = include_str!("../schemas/foxglove.Log.json");

/// The schema of a record type: an object with one property per field (its doc comment the
/// description), titled [`LogRecord::SCHEMA_NAME`]. A field with a serde default (one that
/// older logs lack) is not `required`; the defaults themselves are left out of the schema (they
/// say how old logs are read, not what a log holds).
///
/// serde_json writes a non-finite number as `null`; the schema still says "number"
/// (Foxglove's schema parser wants one type per field), so such a value is visible as a
/// schema violation, which is what it is.
pub fn record_schema<R: LogRecord>() -> Value {
    let generator = SchemaSettings::draft2020_12()
        .with(|s| s.inline_subschemas = true)
        .into_generator();
    let mut schema = generator.into_root_schema_for::<R>().to_value();
    strip_defaults(&mut schema);
    if let Value::Object(m) = &mut schema {
        m.insert("title".into(), Value::from(R::SCHEMA_NAME));
    }
    schema
}

/// Removes every `default` keyword below `v`.
fn strip_defaults(v: &mut Value) {
    match v {
        Value::Object(m) => {
            m.remove("default");
            m.values_mut().for_each(strip_defaults);
        }
        Value::Array(a) => a.iter_mut().for_each(strip_defaults),
        _ => {}
    }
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

    /// Every object has `properties` and every property one `type` (what Foxglove's parser
    /// takes), and a description.
    fn foxglove_shaped<R: LogRecord>() {
        let schema = record_schema::<R>();
        assert_eq!(schema["title"], R::SCHEMA_NAME);
        assert_eq!(schema["type"], "object");
        assert!(
            schema["description"]
                .as_str()
                .is_some_and(|d| !d.is_empty())
        );
        for (name, p) in schema["properties"].as_object().unwrap() {
            let what = format!("{}.{name}", R::SCHEMA_NAME);
            assert!(p["type"].is_string(), "{what}: {p}");
            assert!(p["description"].is_string(), "{what}: {p}");
            assert!(
                p.get("$ref").is_none() && p.get("default").is_none(),
                "{what}: {p}"
            );
            if p["type"] == "object" {
                assert!(p.get("properties").is_some(), "{what}");
            }
        }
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
    fn when_schema_is_derived_expect_one_type_and_a_description_per_field() {
        foxglove_shaped::<SensorRecord>();
        foxglove_shaped::<TorqueCmdRecord>();
        foxglove_shaped::<GatedTorqueRecord>();
        foxglove_shaped::<ControllerStateRecord>();
        foxglove_shaped::<SupervisorStateRecord>();
        foxglove_shaped::<EventRecord>();
        foxglove_shaped::<RecorderStatsRecord>();
        let s = record_schema::<SensorRecord>();
        assert_eq!(s["properties"]["q_rad"]["minItems"], 3);
        assert_eq!(s["properties"]["tau_applied_mode"]["type"], "string");
        let required = s["required"].as_array().unwrap();
        assert!(required.contains(&Value::from("seq")));
        assert!(!required.contains(&Value::from("published")), "{s}");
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
