//! The Foxglove layout only refers to topics and fields the log has.

use recorder::messages::*;
use recorder::schema::record_schema;
use serde_json::Value;

fn record_fields() -> Vec<(&'static str, Value)> {
    vec![
        (TOPIC_SENSOR, record_schema::<SensorRecord>()),
        (TOPIC_TORQUE_CMD, record_schema::<TorqueCmdRecord>()),
        (TOPIC_TORQUE, record_schema::<GatedTorqueRecord>()),
        (
            TOPIC_CONTROLLER_STATE,
            record_schema::<ControllerStateRecord>(),
        ),
        (
            TOPIC_SUPERVISOR_STATE,
            record_schema::<SupervisorStateRecord>(),
        ),
        (TOPIC_EVENTS, record_schema::<EventRecord>()),
    ]
}

#[test]
fn when_layout_plots_a_path_expect_topic_and_field_to_exist() {
    let text = include_str!("../../foxglove/delta-rt-layout.json");
    let layout: Value = serde_json::from_str(text).unwrap();
    let schemas = record_fields();
    let mut checked = 0;
    for (id, cfg) in layout["configById"].as_object().unwrap() {
        let Some(paths) = cfg.get("paths").and_then(Value::as_array) else {
            continue;
        };
        for p in paths {
            let v = p["value"].as_str().unwrap();
            let (topic, rest) = v.split_once('.').unwrap();
            let field = rest.split('[').next().unwrap();
            let (_, schema) = schemas
                .iter()
                .find(|(t, _)| *t == topic)
                .unwrap_or_else(|| panic!("{id}: unknown topic {topic}"));
            assert!(
                schema["properties"].get(field).is_some(),
                "{id}: {topic} has no field {field}"
            );
            checked += 1;
        }
    }
    assert!(checked >= 10, "{checked}");
    assert!(layout["configById"].get("3D!delta").is_some());
}
