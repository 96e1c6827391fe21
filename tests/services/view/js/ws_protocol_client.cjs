// The official Foxglove WebSocket client (@foxglove/ws-protocol's FoxgloveClient, over the `ws`
// package) against `tmsbot view`: it offers FoxgloveClient.SUPPORTED_SUBPROTOCOL
// ("foxglove.websocket.v1") as Foxglove Studio 1.x and Lichtblick do, subscribes to every
// channel advertised, and decodes each message with the channel's schema: protobuf through
// protobufjs from the advertised FileDescriptorSet (base64), JSON with JSON.parse. It stops once
// every topic named on the command line is advertised and every advertised topic has a decoded
// message (or after the timeout), and prints one JSON object:
//   {"subprotocol", "serverInfo", "topics": {topic: {"encoding", "schemaName", "count",
//    "fields": [...first message's field names], "sample": {...a few scalar fields}}}}
//
// Usage: node ws_protocol_client.cjs ws://127.0.0.1:8765 TIMEOUT_S TOPIC...
"use strict";

const { FoxgloveClient } = require("@foxglove/ws-protocol");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");
const WebSocket = require("ws");

const [url, timeoutText, ...required] = process.argv.slice(2);
const deadline = Date.now() + 1000 * Number(timeoutText);
const textDecoder = new TextDecoder();

const decoders = new Map(); // subscription id -> {topic, decode}
const topics = {}; // topic -> summary
let serverInfo;
let accepted;

function decoderFor(channel) {
  if (channel.encoding === "json") {
    JSON.parse(channel.schema); // the advertised JSON schema must parse
    return (bytes) => JSON.parse(textDecoder.decode(bytes));
  }
  if (channel.encoding === "protobuf" && channel.schemaEncoding === "protobuf") {
    const set = descriptor.FileDescriptorSet.decode(Buffer.from(channel.schema, "base64"));
    const type = protobuf.Root.fromDescriptor(set).lookupType(channel.schemaName);
    return (bytes) => type.toObject(type.decode(bytes), { longs: String, bytes: Buffer });
  }
  throw new Error(`no decoder for ${channel.topic}: ${channel.encoding}/${channel.schemaEncoding}`);
}

function sampleOf(message) {
  const sample = {};
  for (const [name, value] of Object.entries(message)) {
    if (["string", "number", "boolean"].includes(typeof value)) sample[name] = value;
  }
  return sample;
}

function complete() {
  const names = Object.keys(topics);
  return (
    required.every((topic) => names.includes(topic)) &&
    names.every((topic) => topics[topic].count > 0)
  );
}

const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL], { maxPayload: 0 });
const client = new FoxgloveClient({ ws });

function finish(code) {
  process.stdout.write(JSON.stringify({ subprotocol: accepted, serverInfo, topics }) + "\n");
  client.close();
  process.exit(code);
}

client.on("open", () => {
  accepted = ws.protocol;
});
client.on("error", (error) => {
  process.stderr.write(`client error: ${error}\n`);
});
client.on("close", () => finish(complete() ? 0 : 2));
client.on("serverInfo", (info) => {
  serverInfo = info;
});
client.on("status", (status) => {
  process.stderr.write(`server status: ${JSON.stringify(status)}\n`);
});
client.on("advertise", (channels) => {
  for (const channel of channels) {
    const decode = decoderFor(channel);
    topics[channel.topic] = {
      encoding: channel.encoding,
      schemaName: channel.schemaName,
      count: 0,
    };
    decoders.set(client.subscribe(channel.id), { topic: channel.topic, decode });
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const { topic, decode } = decoders.get(subscriptionId);
  const message = decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
  const summary = topics[topic];
  if (summary.count === 0) {
    summary.fields = Object.keys(message).sort();
    summary.sample = sampleOf(message);
  }
  summary.count += 1;
  if (complete()) finish(0);
});

const timer = setInterval(() => {
  if (Date.now() > deadline) {
    clearInterval(timer);
    finish(complete() ? 0 : 2);
  }
}, 200);
