//! The live view's front door: the address the user gives (`--live HOST:PORT`), in front of
//! the Foxglove SDK's WebSocket server (which listens on an ephemeral loopback port).
//!
//! It does two things the SDK (0.30) does not:
//!
//! - **Both subprotocol names.** The SDK negotiates only `foxglove.sdk.v1` (and `v1.1`);
//!   Foxglove Studio 1.48, older Lichtblick builds and npm's `@foxglove/ws-protocol` client
//!   offer only `foxglove.websocket.v1`, and the SDK answers them with HTTP 400. The two are
//!   the same protocol under two names (`foxglove.sdk.v1` is the renamed
//!   `foxglove.websocket.v1`; Lichtblick's and Flora's support for the new name was the one
//!   line adding it to the list). A client that offers only `foxglove.websocket.v1` is passed
//!   to the SDK as `foxglove.sdk.v1`, and the SDK's answer goes back under the name the
//!   client asked for. Every other byte passes unchanged.
//! - **Counted drops per client.** The SDK drops the oldest messages of a client that reads
//!   too slowly without counting them. Here every client has a bounded queue of
//!   `live.client_queue_messages` WebSocket frames; the frames from the SDK are read as they
//!   come, and a `messageData` frame that finds the queue full is dropped and counted
//!   ([`RelayCounters::client_dropped`]). Other frames (server info, advertisements) are never
//!   dropped. A client that stops reading holds only its own threads.
//!
//! Three threads per connection (client -> SDK bytes, SDK -> queue frames, queue -> client),
//! plain blocking I/O, none of them real-time.

use std::io::{self, BufReader, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError, sync_channel};

/// The subprotocol the SDK negotiates.
pub const SUBPROTOCOL_SDK: &str = "foxglove.sdk.v1";
/// The subprotocol SDK 0.30 also negotiates (schema tables).
pub const SUBPROTOCOL_SDK_1_1: &str = "foxglove.sdk.v1.1";
/// The older name of `foxglove.sdk.v1`, the only one older viewers offer.
pub const SUBPROTOCOL_LEGACY: &str = "foxglove.websocket.v1";

/// Longest HTTP upgrade request or response head accepted, bytes.
const MAX_HEAD_BYTES: usize = 64 * 1024;
/// Largest WebSocket frame passed on, bytes (this stack's messages are a few kB).
const MAX_FRAME_BYTES: u64 = 64 * 1024 * 1024;
/// First byte of a Foxglove binary `messageData` frame's payload (server -> client).
const OP_MESSAGE_DATA: u8 = 0x01;

/// What the relay counted, shared by its threads.
#[derive(Debug, Default)]
pub struct RelayCounters {
    /// `messageData` frames dropped because a client's queue was full (all clients).
    pub client_dropped: AtomicU64,
    /// Clients connected now.
    pub clients: AtomicU64,
    /// Connections accepted since the start.
    pub connections: AtomicU64,
    /// Connections that asked for `foxglove.websocket.v1` only (renamed for the SDK).
    pub legacy_connections: AtomicU64,
}

/// Serves `listener`'s connections in front of the SDK server at `backend`, on a thread of its
/// own (`live-accept`), until the process ends.
pub fn spawn(
    listener: TcpListener,
    backend: SocketAddr,
    client_queue_messages: usize,
    counters: Arc<RelayCounters>,
) -> io::Result<()> {
    std::thread::Builder::new()
        .name("live-accept".into())
        .spawn(move || {
            for stream in listener.incoming() {
                let Ok(client) = stream else { continue };
                counters.connections.fetch_add(1, Ordering::Relaxed);
                let c = counters.clone();
                let spawned = std::thread::Builder::new()
                    .name("live-client".into())
                    .spawn(move || {
                        c.clients.fetch_add(1, Ordering::Relaxed);
                        if let Err(e) = serve(client, backend, client_queue_messages, &c) {
                            tracing::debug!("live view: client connection ended: {e}");
                        }
                        c.clients.fetch_sub(1, Ordering::Relaxed);
                    });
                if let Err(e) = spawned {
                    tracing::warn!("live view: cannot serve a client: {e}");
                }
            }
        })?;
    Ok(())
}

/// Reads an HTTP head (up to and including the blank line) from `r`; returns it and any bytes
/// read beyond it.
fn read_head(r: &mut impl Read) -> io::Result<(Vec<u8>, Vec<u8>)> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 1024];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(end + 4);
            return Ok((buf, rest));
        }
        if buf.len() > MAX_HEAD_BYTES {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                "HTTP head too long",
            ));
        }
        let n = r.read(&mut chunk)?;
        if n == 0 {
            return Err(io::ErrorKind::UnexpectedEof.into());
        }
        buf.extend_from_slice(&chunk[..n]);
    }
}

/// The `Sec-WebSocket-Protocol` value of an HTTP head, if any (the first such header).
fn protocol_header(head: &str) -> Option<(usize, usize)> {
    let mut offset = 0;
    for line in head.split_inclusive("\r\n") {
        if let Some((name, _)) = line.split_once(':')
            && name.trim().eq_ignore_ascii_case("sec-websocket-protocol")
        {
            let value_start = offset + name.len() + 1;
            let value_end = offset + line.trim_end_matches("\r\n").len();
            return Some((value_start, value_end));
        }
        offset += line.len();
    }
    None
}

/// The upgrade request as the SDK must see it: a client offering only
/// `foxglove.websocket.v1` offers `foxglove.sdk.v1` instead. Returns the request and whether
/// it was renamed.
pub fn rewrite_request(head: &[u8]) -> (Vec<u8>, bool) {
    let Ok(text) = std::str::from_utf8(head) else {
        return (head.to_vec(), false);
    };
    let Some((start, end)) = protocol_header(text) else {
        return (head.to_vec(), false);
    };
    let offered: Vec<&str> = text[start..end].split(',').map(str::trim).collect();
    let sdk = offered
        .iter()
        .any(|p| *p == SUBPROTOCOL_SDK || *p == SUBPROTOCOL_SDK_1_1);
    if sdk || !offered.contains(&SUBPROTOCOL_LEGACY) {
        return (head.to_vec(), false);
    }
    let out = format!("{} {SUBPROTOCOL_SDK}{}", &text[..start], &text[end..]);
    (out.into_bytes(), true)
}

/// The SDK's answer as a legacy client must see it: the negotiated `foxglove.sdk.v1` named
/// `foxglove.websocket.v1` (the accept key depends on the client's key only).
pub fn rewrite_response(head: &[u8]) -> Vec<u8> {
    let Ok(text) = std::str::from_utf8(head) else {
        return head.to_vec();
    };
    match protocol_header(text) {
        Some((start, end)) if text[start..end].trim() == SUBPROTOCOL_SDK => {
            format!("{} {SUBPROTOCOL_LEGACY}{}", &text[..start], &text[end..]).into_bytes()
        }
        _ => head.to_vec(),
    }
}

/// One connection: the handshake through the SDK, then frames both ways.
fn serve(
    mut client: TcpStream,
    backend: SocketAddr,
    client_queue_messages: usize,
    counters: &RelayCounters,
) -> io::Result<()> {
    let _ = client.set_nodelay(true);
    let (request, early) = read_head(&mut client)?;
    let (request, legacy) = rewrite_request(&request);
    if legacy {
        counters.legacy_connections.fetch_add(1, Ordering::Relaxed);
    }
    let mut sdk = TcpStream::connect(backend)?;
    let _ = sdk.set_nodelay(true);
    sdk.write_all(&request)?;
    sdk.write_all(&early)?;
    let (response, after) = read_head(&mut sdk)?;
    let response = if legacy {
        rewrite_response(&response)
    } else {
        response
    };
    client.write_all(&response)?;
    if !response.starts_with(b"HTTP/1.1 101") {
        // Refused by the SDK (e.g. no subprotocol it knows): pass its body on and close.
        client.write_all(&after)?;
        let _ = io::copy(&mut sdk, &mut client);
        return Ok(());
    }

    // Client -> SDK: subscriptions and the like, passed on as bytes.
    let mut from_client = client.try_clone()?;
    let mut to_sdk = sdk.try_clone()?;
    std::thread::Builder::new()
        .name("live-client-in".into())
        .spawn(move || {
            let _ = io::copy(&mut from_client, &mut to_sdk);
            let _ = to_sdk.shutdown(Shutdown::Both);
        })?;

    // Queue -> client.
    let (tx, rx) = sync_channel::<Vec<u8>>(client_queue_messages.max(1));
    let mut to_client = client.try_clone()?;
    std::thread::Builder::new()
        .name("live-client-out".into())
        .spawn(move || {
            for frame in rx {
                if to_client.write_all(&frame).is_err() {
                    break;
                }
            }
            let _ = to_client.shutdown(Shutdown::Both);
        })?;

    // SDK -> queue, frame by frame.
    let mut from_sdk = BufReader::with_capacity(64 * 1024, io::Cursor::new(after).chain(sdk));
    let result = forward_frames(&mut from_sdk, &tx, counters);
    drop(tx);
    let _ = client.shutdown(Shutdown::Both);
    result
}

/// Reads WebSocket frames from `r` and queues them on `tx`; a complete binary frame whose
/// payload is a Foxglove `messageData` is dropped (and counted) when the queue is full, any
/// other frame waits for room.
fn forward_frames(
    r: &mut impl Read,
    tx: &SyncSender<Vec<u8>>,
    counters: &RelayCounters,
) -> io::Result<()> {
    loop {
        let Some(frame) = read_frame(r)? else {
            return Ok(());
        };
        if frame.is_message_data {
            match tx.try_send(frame.bytes) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) => {
                    counters.client_dropped.fetch_add(1, Ordering::Relaxed);
                }
                Err(TrySendError::Disconnected(_)) => return Ok(()),
            }
        } else if tx.send(frame.bytes).is_err() {
            return Ok(());
        }
    }
}

/// One WebSocket frame, as read (header and payload).
#[derive(Debug)]
struct Frame {
    bytes: Vec<u8>,
    /// FIN set, binary opcode, payload starts with the `messageData` opcode.
    is_message_data: bool,
}

/// Reads one frame (RFC 6455, section 5.2); `None` at a clean end of stream.
fn read_frame(r: &mut impl Read) -> io::Result<Option<Frame>> {
    let mut head = [0u8; 2];
    match r.read_exact(&mut head) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(e),
    }
    let mut bytes = Vec::with_capacity(256);
    bytes.extend_from_slice(&head);
    let fin = head[0] & 0x80 != 0;
    let opcode = head[0] & 0x0f;
    let masked = head[1] & 0x80 != 0;
    let len = match head[1] & 0x7f {
        126 => {
            let mut b = [0u8; 2];
            r.read_exact(&mut b)?;
            bytes.extend_from_slice(&b);
            u64::from(u16::from_be_bytes(b))
        }
        127 => {
            let mut b = [0u8; 8];
            r.read_exact(&mut b)?;
            bytes.extend_from_slice(&b);
            u64::from_be_bytes(b)
        }
        n => u64::from(n),
    };
    if len > MAX_FRAME_BYTES {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("WebSocket frame of {len} bytes"),
        ));
    }
    let mut mask = [0u8; 4];
    if masked {
        r.read_exact(&mut mask)?;
        bytes.extend_from_slice(&mask);
    }
    let payload_at = bytes.len();
    bytes.resize(payload_at + len as usize, 0);
    r.read_exact(&mut bytes[payload_at..])?;
    let first = bytes.get(payload_at).map(|b| b ^ mask[0]);
    Ok(Some(Frame {
        is_message_data: fin && opcode == 0x2 && first == Some(OP_MESSAGE_DATA),
        bytes,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    const REQUEST: &str = "GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\n\
        Sec-WebSocket-Protocol: foxglove.websocket.v1\r\nSec-WebSocket-Key: k\r\n\r\n";

    #[test]
    fn when_client_offers_only_the_legacy_name_expect_the_sdk_name_passed_on() {
        let (sut, renamed) = rewrite_request(REQUEST.as_bytes());
        assert!(renamed);
        let text = String::from_utf8(sut).unwrap();
        assert!(
            text.contains("Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n"),
            "{text}"
        );
        assert!(!text.contains("websocket.v1"), "{text}");
        assert!(text.ends_with("Sec-WebSocket-Key: k\r\n\r\n"), "{text}");
    }

    #[test]
    fn when_client_offers_the_sdk_name_expect_request_unchanged() {
        let req = REQUEST.replace(
            "foxglove.websocket.v1",
            "foxglove.websocket.v1, foxglove.sdk.v1",
        );
        let (sut, renamed) = rewrite_request(req.as_bytes());
        assert!(!renamed);
        assert_eq!(sut, req.as_bytes());
    }

    #[test]
    fn when_sdk_answers_a_legacy_client_expect_the_legacy_name_back() {
        let resp = "HTTP/1.1 101 Switching Protocols\r\nsec-websocket-protocol: foxglove.sdk.v1\r\n\
                    sec-websocket-accept: a\r\n\r\n";
        let text = String::from_utf8(rewrite_response(resp.as_bytes())).unwrap();
        assert!(
            text.contains("sec-websocket-protocol: foxglove.websocket.v1\r\n"),
            "{text}"
        );
        assert!(text.contains("sec-websocket-accept: a\r\n"), "{text}");
    }

    fn frame(opcode_byte: u8, payload: &[u8]) -> Vec<u8> {
        let mut f = vec![opcode_byte];
        if payload.len() < 126 {
            f.push(payload.len() as u8);
        } else {
            f.push(126);
            f.extend_from_slice(&(payload.len() as u16).to_be_bytes());
        }
        f.extend_from_slice(payload);
        f
    }

    #[test]
    fn when_queue_is_full_expect_message_data_dropped_and_counted_and_text_kept() {
        let mut stream = Vec::new();
        stream.extend(frame(0x81, b"{\"op\":\"serverInfo\"}"));
        for _ in 0..5 {
            stream.extend(frame(0x82, &[OP_MESSAGE_DATA; 300]));
        }
        let (tx, rx) = sync_channel(2);
        let counters = RelayCounters::default();
        // Room for the text frame and one data frame: the other four are dropped.
        forward_frames(&mut io::Cursor::new(stream), &tx, &counters).unwrap();
        drop(tx);
        let got: Vec<Vec<u8>> = rx.iter().collect();
        assert_eq!(got.len(), 2);
        assert_eq!(got[0][0], 0x81);
        assert_eq!(got[1].len(), 4 + 300);
        assert_eq!(counters.client_dropped.load(Ordering::Relaxed), 4);
    }
}
