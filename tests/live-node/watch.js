// The live view's test client: @foxglove/ws-protocol's own FoxgloveClient, over the `ws` package,
// offering what Lichtblick offers (FoxgloveClient.SUPPORTED_SUBPROTOCOL, foxglove.websocket.v1).
// It subscribes to the topics named after the URL as they are advertised and prints one JSON
// line per event (bytes as hex, 64-bit times as decimal strings) until the server closes.
//
//   node watch.js ws://127.0.0.1:8765 /plant/state /attitude/rotor_command
"use strict";

const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const [url, ...topics] = process.argv.slice(2);
if (!url) {
  process.stderr.write("usage: node watch.js ws://HOST:PORT [TOPIC...]\n");
  process.exit(2);
}
const out = (event) => process.stdout.write(JSON.stringify(event) + "\n");
const hex = (view) => Buffer.from(view.buffer, view.byteOffset, view.byteLength).toString("hex");

const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const topicOf = new Map(); // subscription id -> topic

client.on("open", () => out({ event: "open", protocol: ws.protocol }));
client.on("serverInfo", (info) => out({ event: "serverInfo", name: info.name, capabilities: info.capabilities }));
client.on("advertise", (channels) => {
  for (const c of channels) {
    // As Foxglove reads it: binary schemas come base64-encoded, the others as text.
    const binary = c.schemaEncoding === "protobuf" || c.schemaEncoding === "flatbuffer";
    const schema = Buffer.from(c.schema, binary ? "base64" : "utf8").toString("hex");
    out({ event: "advertise", topic: c.topic, encoding: c.encoding, schemaName: c.schemaName, schemaEncoding: c.schemaEncoding, schema });
    if (topics.includes(c.topic)) {
      topicOf.set(client.subscribe(c.id), c.topic);
    }
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) =>
  out({ event: "message", topic: topicOf.get(subscriptionId), logTime: timestamp.toString(), data: hex(data) }),
);
client.on("time", ({ timestamp }) => out({ event: "time", time: timestamp.toString() }));
client.on("status", (s) => out({ event: "status", level: s.level, message: s.message }));
client.on("error", (e) => out({ event: "error", message: String((e && e.message) || e) }));
client.on("close", (e) => {
  out({ event: "close", code: e.code });
  process.exit(0);
});
