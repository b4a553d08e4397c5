//! A test client of the live view (`supervisor run --live`): a plain WebSocket client speaking
//! the Foxglove WebSocket protocol (tungstenite, the library the SDK's server uses). Used by
//! `tests/tests/live_view.rs` and the soak test.

use std::collections::BTreeMap;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use tungstenite::client::IntoClientRequest;
use tungstenite::http::HeaderValue;
use tungstenite::{Message, WebSocket};

/// Every topic the live view advertises.
pub const TOPICS: [&str; 10] = [
    "/delta/sensor",
    "/delta/torque_cmd",
    "/delta/torque",
    "/delta/controller_state",
    "/delta/supervisor_state",
    "/delta/events",
    "/delta/recorder",
    "/tf",
    "/delta/scene",
    "/delta/log",
];

/// A loopback address with a free port (bound and released).
pub fn free_address() -> SocketAddr {
    let l = TcpListener::bind("127.0.0.1:0").expect("bind an ephemeral port");
    l.local_addr().expect("local address")
}

/// What one client received.
#[derive(Debug, Default)]
pub struct Received {
    /// The subprotocol the server answered.
    pub subprotocol: String,
    /// Channel id -> topic, from `advertise`.
    pub topics: BTreeMap<u64, String>,
    /// Topic -> decoded messages, in arrival order.
    pub messages: BTreeMap<String, Vec<Value>>,
    /// Binary frames whose payload was not JSON.
    pub undecodable: u64,
}

/// Connects to `addr` offering `subprotocol`, retrying until the server listens (the
/// recorder starts it) or 15 s pass.
pub fn connect(addr: SocketAddr, subprotocol: &str) -> (WebSocket<TcpStream>, String) {
    let start = Instant::now();
    loop {
        if let Ok(stream) = TcpStream::connect(addr) {
            stream
                .set_read_timeout(Some(Duration::from_secs(20)))
                .expect("read timeout");
            let mut req = format!("ws://{addr}/")
                .into_client_request()
                .expect("request");
            req.headers_mut().insert(
                "Sec-WebSocket-Protocol",
                HeaderValue::from_str(subprotocol).expect("header"),
            );
            let (ws, resp) = tungstenite::client::client(req, stream)
                .unwrap_or_else(|e| panic!("WebSocket handshake with {addr} ({subprotocol}): {e}"));
            let answered = resp
                .headers()
                .get("sec-websocket-protocol")
                .and_then(|v| v.to_str().ok())
                .unwrap_or_default()
                .to_string();
            return (ws, answered);
        }
        assert!(
            start.elapsed() < Duration::from_secs(15),
            "the live view never listened on {addr}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Reads `serverInfo` and `advertise`, subscribes to every channel; returns the channels.
pub fn subscribe_all(ws: &mut WebSocket<TcpStream>) -> BTreeMap<u64, String> {
    let mut topics = BTreeMap::new();
    while topics.len() < TOPICS.len() {
        match ws.read().expect("read the server's first messages") {
            Message::Text(t) => {
                let v: Value = serde_json::from_str(t.as_str()).expect("server JSON");
                if v["op"] == "advertise" {
                    for ch in v["channels"].as_array().expect("channels") {
                        assert_eq!(ch["encoding"], "json", "{ch}");
                        assert_eq!(ch["schemaEncoding"], "jsonschema", "{ch}");
                        let schema: Value = serde_json::from_str(ch["schema"].as_str().unwrap())
                            .expect("the schema is JSON");
                        assert_eq!(schema["type"], "object", "{ch}");
                        topics.insert(
                            ch["id"].as_u64().expect("id"),
                            ch["topic"].as_str().expect("topic").to_string(),
                        );
                    }
                }
            }
            Message::Binary(_) => panic!("data before any subscription"),
            _ => {}
        }
    }
    let subs: Vec<Value> = topics
        .keys()
        .map(|id| json!({"id": id, "channelId": id}))
        .collect();
    ws.send(Message::text(
        json!({"op": "subscribe", "subscriptions": subs}).to_string(),
    ))
    .expect("subscribe");
    topics
}

/// A client that connects, subscribes to everything and reads until the server closes.
pub fn reading_client(
    addr: SocketAddr,
    subprotocol: &'static str,
) -> std::thread::JoinHandle<Received> {
    std::thread::spawn(move || {
        let (mut ws, answered) = connect(addr, subprotocol);
        let mut r = Received {
            subprotocol: answered,
            topics: subscribe_all(&mut ws),
            ..Received::default()
        };
        // Subscription id = channel id (see `subscribe_all`).
        while let Ok(msg) = ws.read() {
            let Message::Binary(b) = msg else { continue };
            assert_eq!(b[0], 0x01, "binary opcode messageData");
            let sub = u64::from(u32::from_le_bytes(b[1..5].try_into().unwrap()));
            let topic = r.topics[&sub].clone();
            match serde_json::from_slice::<Value>(&b[13..]) {
                Ok(v) => r.messages.entry(topic).or_default().push(v),
                Err(_) => r.undecodable += 1,
            }
        }
        r
    })
}

/// What a counting client received: messages per topic (not kept: a soak at full rate would
/// hold millions), and those that were not JSON.
#[derive(Debug, Default, Clone)]
pub struct Counted {
    /// Topic -> messages received.
    pub per_topic: BTreeMap<String, u64>,
    /// Binary frames whose payload was not JSON.
    pub undecodable: u64,
}

/// A client that connects, subscribes to everything and reads (decoding every message, then
/// dropping it) until the server closes; returns the counts.
pub fn counting_client(addr: SocketAddr) -> std::thread::JoinHandle<Counted> {
    std::thread::spawn(move || {
        let (mut ws, _) = connect(addr, "foxglove.sdk.v1");
        let topics = subscribe_all(&mut ws);
        let mut c = Counted::default();
        while let Ok(msg) = ws.read() {
            let Message::Binary(b) = msg else { continue };
            let Some(sub) = b.get(1..5) else {
                c.undecodable += 1;
                continue;
            };
            let sub = u64::from(u32::from_le_bytes(sub.try_into().expect("4 bytes")));
            let ok = b
                .get(13..)
                .is_some_and(|p| serde_json::from_slice::<Value>(p).is_ok());
            if !ok {
                c.undecodable += 1;
            }
            let topic = topics.get(&sub).cloned().unwrap_or_default();
            *c.per_topic.entry(topic).or_default() += 1;
        }
        c
    })
}

/// A client that connects, subscribes to everything and then never reads again; the
/// connection is held open until the returned handle is joined after the server closed.
pub fn stalled_client(addr: SocketAddr) -> std::thread::JoinHandle<WebSocket<TcpStream>> {
    std::thread::spawn(move || {
        let (mut ws, _) = connect(addr, "foxglove.sdk.v1");
        subscribe_all(&mut ws);
        ws
    })
}
