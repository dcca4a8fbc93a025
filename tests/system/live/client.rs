//! A Foxglove WebSocket client written from the protocol's specification
//! (`tokio-tungstenite`, not the SDK), and the checks the live view's
//! tests share: every channel expected, and every JSON channel read as the
//! viewers read it.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use detangle_shared::ipc;
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

use crate::peers;

/// The subprotocol the SDK's server speaks (`foxglove.sdk.v1`, the
/// protocol once named `foxglove.websocket.v1`).
pub const SUBPROTOCOL: &str = "foxglove.sdk.v1";

/// One advertised channel.
pub struct Advertised {
    pub topic: String,
    pub encoding: String,
    pub schema_name: String,
    pub schema_encoding: String,
    /// The schema's text (a JSON Schema, or base64 of a protobuf descriptor).
    pub schema: String,
}

/// What the test was told by the server, op by op.
#[derive(Default)]
pub struct Served {
    pub info: Option<Value>,
    /// Advertised channels by id.
    pub channels: BTreeMap<u64, Advertised>,
    /// Status messages (errors among them).
    pub statuses: Vec<Value>,
    /// Binary message data by subscription (= channel) id.
    pub data: BTreeMap<u64, Vec<Vec<u8>>>,
    /// Their log times, alike.
    pub log_times: BTreeMap<u64, Vec<u64>>,
    /// The close frame the server sent, if one came: its code, if any.
    pub closed: Option<Option<u16>>,
}

impl Served {
    pub fn take(&mut self, message: Message) {
        match message {
            Message::Text(text) => {
                let value: Value = serde_json::from_str(&text).unwrap();
                match value["op"].as_str().unwrap() {
                    "serverInfo" => self.info = Some(value),
                    "advertise" => {
                        for c in value["channels"].as_array().unwrap() {
                            let text = |key: &str| c[key].as_str().unwrap_or_default().to_string();
                            self.channels.insert(
                                c["id"].as_u64().unwrap(),
                                Advertised {
                                    topic: text("topic"),
                                    encoding: text("encoding"),
                                    schema_name: text("schemaName"),
                                    schema_encoding: text("schemaEncoding"),
                                    schema: text("schema"),
                                },
                            );
                        }
                    }
                    "status" => self.statuses.push(value),
                    _ => {}
                }
            }
            // Opcode 1, "message data": subscription id (u32), log time (u64), payload.
            Message::Binary(bytes) if bytes.first() == Some(&1) => {
                let id = u64::from(u32::from_le_bytes(bytes[1..5].try_into().unwrap()));
                let log_time = u64::from_le_bytes(bytes[5..13].try_into().unwrap());
                self.data.entry(id).or_default().push(bytes[13..].to_vec());
                self.log_times.entry(id).or_default().push(log_time);
            }
            Message::Close(frame) => self.closed = Some(frame.map(|f| f.code.into())),
            _ => {}
        }
    }

    pub fn channel(&self, topic: &str) -> u64 {
        *self
            .channels
            .iter()
            .find(|(_, c)| c.topic == topic)
            .unwrap_or_else(|| panic!("{topic} is not advertised"))
            .0
    }

    pub fn on(&self, topic: &str) -> &[Vec<u8>] {
        self.data
            .get(&self.channel(topic))
            .map_or(&[], |d| d.as_slice())
    }

    /// The JSON messages on `topic`.
    pub fn json_on(&self, topic: &str) -> Vec<Value> {
        self.on(topic)
            .iter()
            .map(|d| serde_json::from_slice(d).unwrap())
            .collect()
    }

    /// Topic → (message encoding, schema name, schema encoding).
    pub fn described(&self) -> BTreeMap<String, (String, String, String)> {
        self.channels
            .values()
            .map(|c| {
                let described = (
                    c.encoding.clone(),
                    c.schema_name.clone(),
                    c.schema_encoding.clone(),
                );
                (c.topic.clone(), described)
            })
            .collect()
    }

    /// Every JSON channel with the messages served on it, as
    /// [`read_as_the_viewers_do`] takes them.
    pub fn json_channels(&self) -> Vec<Value> {
        self.channels
            .iter()
            .filter(|(_, c)| c.encoding == "json")
            .map(|(id, c)| {
                let messages: Vec<String> = self
                    .data
                    .get(id)
                    .into_iter()
                    .flatten()
                    .map(|d| text(d))
                    .collect();
                channel("live view", c, messages)
            })
            .collect()
    }
}

fn text(data: &[u8]) -> String {
    String::from_utf8(data.to_vec()).expect("a JSON message is UTF-8")
}

fn channel(source: &str, c: &Advertised, messages: Vec<String>) -> Value {
    json!({
        "source": source, "topic": c.topic, "encoding": c.encoding,
        "schemaName": c.schema_name, "schemaEncoding": c.schema_encoding,
        "schema": c.schema, "messages": messages,
    })
}

/// Every JSON channel of the MCAP file `bytes` (those without a message
/// too), with its messages.
pub fn recorded_json_channels(bytes: &[u8]) -> Vec<Value> {
    let summary = mcap::Summary::read(bytes).unwrap().expect("a summary");
    let mut messages: BTreeMap<u16, Vec<String>> = BTreeMap::new();
    for message in mcap::MessageStream::new(bytes).unwrap() {
        let message = message.unwrap();
        if message.channel.message_encoding == "json" {
            messages
                .entry(message.channel.id)
                .or_default()
                .push(text(&message.data));
        }
    }
    summary
        .channels
        .values()
        .filter(|c| c.message_encoding == "json")
        .map(|c| {
            let schema = c.schema.as_ref().expect("a JSON channel has a schema");
            let advertised = Advertised {
                topic: c.topic.clone(),
                encoding: c.message_encoding.clone(),
                schema_name: schema.name.clone(),
                schema_encoding: schema.encoding.clone(),
                schema: text(&schema.data),
            };
            channel(
                "recording",
                &advertised,
                messages.remove(&c.id).unwrap_or_default(),
            )
        })
        .collect()
}

/// Reads every channel of `channels` with the viewers' own code: Foxglove's
/// `parseChannel` (whose JSON-schema reader Lichtblick forked) must take
/// its schema and every message, and every message must validate against
/// the schema as JSON Schema 2020-12. Returns the script's account.
pub fn read_as_the_viewers_do(channels: &[Value], work: &Path) -> String {
    peers::node("channels.js", &Value::from(channels.to_vec()), work)
}

pub type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// Connects to the live view on `port`, retrying until it listens.
pub async fn connect(port: u16, dir: &Path) -> Socket {
    let mut request = format!("ws://127.0.0.1:{port}")
        .into_client_request()
        .unwrap();
    request
        .headers_mut()
        .insert("sec-websocket-protocol", SUBPROTOCOL.parse().unwrap());
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        match tokio_tungstenite::connect_async(request.clone()).await {
            Ok((socket, _)) => return socket,
            Err(_) if Instant::now() < deadline => {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            Err(e) => panic!(
                "the live view never answered on port {port}: {e}; logs in {}",
                dir.display()
            ),
        }
    }
}

/// Subscribes to every channel advertised so far.
pub async fn subscribe_all(socket: &mut Socket, served: &Served) {
    let subscriptions: Vec<Value> = served
        .channels
        .keys()
        .map(|id| json!({ "id": id, "channelId": id }))
        .collect();
    socket
        .send(Message::text(
            json!({ "op": "subscribe", "subscriptions": subscriptions }).to_string(),
        ))
        .await
        .unwrap();
}

/// Takes in what the server sends, calling `pump` between messages (to
/// take in what the bus carries), for `duration` or until `done` holds or
/// the connection ends.
pub async fn read_for(
    socket: &mut Socket,
    served: &mut Served,
    pump: &mut dyn FnMut(),
    duration: Duration,
    done: &dyn Fn(&Served) -> bool,
) {
    let until = Instant::now() + duration;
    while Instant::now() < until && !done(served) {
        pump();
        match tokio::time::timeout(Duration::from_millis(10), socket.next()).await {
            Ok(Some(Ok(message))) => served.take(message),
            Ok(Some(Err(_)) | None) => return,
            Err(_) => {}
        }
    }
}

/// Every JSON topic the live view and the recorder carry, and the
/// channels in Foxglove's own schemas.
pub fn expected() -> BTreeMap<String, (String, String, String)> {
    let json = |name: &str| {
        (
            "json".to_string(),
            name.to_string(),
            "jsonschema".to_string(),
        )
    };
    let protobuf = |name: &str| {
        (
            "protobuf".to_string(),
            name.to_string(),
            "protobuf".to_string(),
        )
    };
    BTreeMap::from([
        (ipc::FORCE.name.into(), json("ForceSample")),
        (ipc::SENSOR_HEALTH.name.into(), json("SensorHealth")),
        (ipc::CURL.name.into(), json("CurlEstimate")),
        (ipc::STROKE_COMMAND.name.into(), json("StrokeCommand")),
        (ipc::LEASE.name.into(), json("Lease")),
        (ipc::ARM_STATE.name.into(), json("ArmState")),
        (ipc::SAFETY.name.into(), json("SafetyState")),
        (ipc::CLEAR_REQUEST.name.into(), json("ClearRequest")),
        (ipc::TARE_REQUEST.name.into(), json("TareRequest")),
        (ipc::STOP_REPORT.name.into(), json("StopReport")),
        (ipc::STROKE_REPORT.name.into(), json("StrokeReport")),
        (ipc::STOP_REQUEST.name.into(), json("StopRequest")),
        (ipc::SESSION.name.into(), json("SessionState")),
        (detangle_view::LIMITS.into(), json("Limits")),
        (
            detangle_view::CAMERA.into(),
            protobuf("foxglove.CompressedImage"),
        ),
        (
            detangle_view::BRUSH.into(),
            protobuf("foxglove.FrameTransform"),
        ),
        (detangle_view::LOG.into(), protobuf("foxglove.Log")),
    ])
}

/// The test configuration for the live view on `port`.
pub fn judged(mut config: detangle_shared::Config, port: u16) -> detangle_shared::Config {
    // These tests judge the view, not the stop bounds (see session.rs).
    config.watchdog.stale_after_ms = 250.0;
    config.arm.watchdog_timeout_ms = 250.0;
    config.live.bind = format!("127.0.0.1:{port}");
    config
}
