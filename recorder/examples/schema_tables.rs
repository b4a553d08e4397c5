//! The field tables of docs/RECORDER.md ("Topics, fields, units"), from the schemas the log
//! carries (derived from the record structs): `cargo run -p recorder --example schema_tables`.

use recorder::messages::*;
use recorder::schema::record_schema;
use serde_json::Value;

fn table<R: LogRecord>() {
    let s = record_schema::<R>();
    println!("### `{}` (`{}`)\n", R::TOPIC, R::SCHEMA_NAME);
    println!("{}\n", s["description"].as_str().unwrap_or(""));
    println!("| field | type | meaning, unit |\n| --- | --- | --- |");
    let required: Vec<&str> = s["required"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    for (name, p) in s["properties"].as_object().into_iter().flatten() {
        let ty = match (p["type"].as_str(), p["items"]["type"].as_str()) {
            (Some("array"), Some(t)) => match p["maxItems"].as_u64() {
                Some(n) => format!("array of {t} [{n}]"),
                None => format!("array of {t}"),
            },
            (Some(t), _) => t.to_owned(),
            _ => "?".into(),
        };
        let optional = if required.contains(&name.as_str()) {
            ""
        } else {
            " (not in older logs)"
        };
        let d = p["description"]
            .as_str()
            .unwrap_or("")
            .replace('|', "\\|")
            .replace('\n', " ");
        println!("| `{name}` | {ty} | {d}{optional} |");
    }
    println!();
}

fn main() {
    table::<SensorRecord>();
    table::<TorqueCmdRecord>();
    table::<GatedTorqueRecord>();
    table::<ControllerStateRecord>();
    table::<SupervisorStateRecord>();
    table::<EventRecord>();
    table::<RecorderStatsRecord>();
}
