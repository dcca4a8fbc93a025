//! A Foxglove client subscribed to everything the live view serves, run
//! beside the stop path by `detangle bench stop --live`, so that the bench
//! measures the stop path while the live view works for a real viewer.
//!
//! It speaks the Foxglove WebSocket protocol (`foxglove.sdk.v1`) as a
//! viewer does: it takes the server's advertisements, subscribes to every
//! channel as it is advertised, and reads (and drops) every message.

use std::net::TcpStream;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

/// What the client took in.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct Received {
    /// Channels it subscribed to.
    pub channels: usize,
    /// Messages of those channels it read.
    pub messages: u64,
    /// Their bytes.
    pub bytes: u64,
}

/// The client, reading on its own thread until dropped or [`Self::finish`]ed.
pub struct LiveClient {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<Received, String>>>,
}

impl LiveClient {
    /// Connects to the live view on `port` of loopback (retrying for up to
    /// `wait` while it starts) and subscribes to everything.
    pub fn subscribe_all(port: u16, wait: Duration) -> Result<LiveClient, String> {
        let socket = connect(port, wait)?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || read(socket, &flag));
        Ok(LiveClient {
            stop,
            thread: Some(thread),
        })
    }

    /// Stops reading; what was read, or why the client failed.
    pub fn finish(mut self) -> Result<Received, String> {
        self.stop.store(true, Ordering::SeqCst);
        let thread = self.thread.take().expect("finished once");
        thread
            .join()
            .map_err(|_| "the live client panicked".to_string())?
    }
}

impl Drop for LiveClient {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
    }
}

type Socket = WebSocket<MaybeTlsStream<TcpStream>>;

fn connect(port: u16, wait: Duration) -> Result<Socket, String> {
    let mut request = format!("ws://127.0.0.1:{port}")
        .into_client_request()
        .map_err(|e| e.to_string())?;
    request.headers_mut().insert(
        "sec-websocket-protocol",
        tungstenite::http::HeaderValue::from_static("foxglove.sdk.v1"),
    );
    let deadline = Instant::now() + wait;
    loop {
        match tungstenite::connect(request.clone()) {
            Ok((socket, _)) => {
                if let MaybeTlsStream::Plain(tcp) = socket.get_ref() {
                    tcp.set_read_timeout(Some(Duration::from_millis(100)))
                        .map_err(|e| e.to_string())?;
                }
                return Ok(socket);
            }
            Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(100)),
            Err(e) => return Err(format!("the live view on port {port} never answered: {e}")),
        }
    }
}

fn read(mut socket: Socket, stop: &AtomicBool) -> Result<Received, String> {
    let mut received = Received::default();
    while !stop.load(Ordering::SeqCst) {
        let message = match socket.read() {
            Ok(message) => message,
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue;
            }
            Err(e) => return Err(format!("the live view's connection failed: {e}")),
        };
        match message {
            Message::Text(text) => {
                let value: Value = serde_json::from_str(&text).map_err(|e| e.to_string())?;
                if value["op"] == "advertise" {
                    let subscriptions: Vec<Value> = value["channels"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .map(|c| json!({ "id": c["id"], "channelId": c["id"] }))
                        .collect();
                    received.channels += subscriptions.len();
                    let subscribe = json!({ "op": "subscribe", "subscriptions": subscriptions });
                    socket
                        .send(Message::text(subscribe.to_string()))
                        .map_err(|e| e.to_string())?;
                }
            }
            Message::Binary(data) => {
                received.messages += 1;
                received.bytes += data.len() as u64;
            }
            _ => {}
        }
    }
    let _ = socket.close(None);
    Ok(received)
}
