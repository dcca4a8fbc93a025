// Connects to the live view as a program using Foxglove's own client
// library, `@foxglove/ws-protocol` (with the `ws` WebSocket for Node), would.
//
// Usage: node ws_protocol.js PEERS INPUT.json, INPUT being { "url" }.
//
// Prints one JSON line per finding:
// - {"offered": "foxglove.websocket.v1", "status", "body"}: the library's
//   own subprotocol, which the server refuses;
// - {"offered": "foxglove.sdk.v1", "serverInfo", "channels", "messages"}:
//   the same client on the SDK's subprotocol, subscribed to the force;
// - {"closedBy": "client", "code", "wasClean"}: that client closing;
// - {"ready": true}: a second client subscribed; it waits for the server
//   to close,
// - {"closedBy": "server", "code", "wasClean"}: and says what it saw.
"use strict";

const fs = require("fs");
const path = require("path");
const { createRequire } = require("module");

const [peers, inputFile] = process.argv.slice(2);
const peerRequire = createRequire(path.join(peers, "node_modules", "index.js"));
const { FoxgloveClient } = peerRequire("@foxglove/ws-protocol");
const WebSocket = peerRequire("ws");
const { url } = JSON.parse(fs.readFileSync(inputFile, "utf8"));

const say = (finding) => console.log(JSON.stringify(finding));

function refused(subprotocol) {
  return new Promise((resolve, reject) => {
    const ws = new WebSocket(url, [subprotocol]);
    ws.on("unexpected-response", (_request, response) => {
      let body = "";
      response.on("data", (chunk) => (body += chunk));
      response.on("end", () => resolve({ offered: subprotocol, status: response.statusCode, body }));
    });
    ws.on("open", () => reject(new Error(`the server accepted ${subprotocol}`)));
    ws.on("error", reject);
  });
}

// A FoxgloveClient on `subprotocol`, subscribed to `topic`, once `count`
// messages came on it.
function subscribed(subprotocol, topic, count) {
  return new Promise((resolve, reject) => {
    const client = new FoxgloveClient({ ws: new WebSocket(url, [subprotocol]) });
    const seen = { offered: subprotocol, serverInfo: undefined, channels: [], messages: 0 };
    let subscription;
    client.on("error", reject);
    client.on("serverInfo", (info) => (seen.serverInfo = info.name));
    client.on("advertise", (channels) => {
      seen.channels.push(...channels.map((c) => c.topic));
      const channel = channels.find((c) => c.topic === topic);
      if (channel != undefined && subscription == undefined) {
        subscription = client.subscribe(channel.id);
      }
    });
    client.on("message", ({ subscriptionId }) => {
      if (subscriptionId === subscription && ++seen.messages === count) {
        resolve({ client, seen });
      }
    });
  });
}

function closed(client, by) {
  return new Promise((resolve) =>
    client.on("close", (event) => resolve({ closedBy: by, code: event.code, wasClean: event.wasClean })),
  );
}

async function main() {
  say(await refused(FoxgloveClient.SUPPORTED_SUBPROTOCOL));
  const first = await subscribed("foxglove.sdk.v1", "detangle/v2/force", 10);
  say(first.seen);
  const leaving = closed(first.client, "client");
  first.client.close();
  say(await leaving);
  const second = await subscribed("foxglove.sdk.v1", "detangle/v2/force", 10);
  const stopped = closed(second.client, "server");
  say({ ready: true });
  say(await stopped);
}

main().then(
  () => process.exit(0),
  (e) => {
    console.error(`ws_protocol.js: ${e.stack ?? e}`);
    process.exit(1);
  },
);
