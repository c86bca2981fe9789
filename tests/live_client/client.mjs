// A Foxglove WebSocket viewer for tests/live.rs, made of Foxglove's own client
// (@foxglove/ws-protocol's FoxgloveClient over the `ws` package): it subscribes to every
// channel the server advertises and writes, one JSON line each, the channels and every
// message it receives (its topic, its time and its JSON payload), until the server closes the
// connection or it has the number of messages asked for.
//
//   node client.mjs ws://127.0.0.1:8765 OUT.jsonl [MESSAGES]
import { writeFileSync, appendFileSync } from "node:fs";
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const [url, out, wanted] = process.argv.slice(2);
const limit = wanted ? Number(wanted) : Infinity;
writeFileSync(out, "");
const write = (line) => appendFileSync(out, JSON.stringify(line) + "\n");

// Retry until the server listens (the coordinator may still be starting).
function connect(attempt) {
  const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
  ws.on("error", (error) => {
    if (attempt < 100 && error.code === "ECONNREFUSED") {
      setTimeout(() => connect(attempt + 1), 100);
    } else {
      console.error(`client: ${error.message}`);
      process.exit(1);
    }
  });
  ws.on("open", () => view(ws));
}

function view(ws) {
  const client = new FoxgloveClient({ ws });
  const topics = new Map();
  const decoder = new TextDecoder();
  let received = 0;
  client.on("serverInfo", (info) => write({ serverInfo: info }));
  client.on("advertise", (channels) => {
    write({ channels });
    for (const channel of channels) {
      topics.set(client.subscribe(channel.id), channel);
    }
  });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const channel = topics.get(subscriptionId);
    const text = decoder.decode(data);
    write({ topic: channel.topic, schemaName: channel.schemaName, time_ns: String(timestamp), data: JSON.parse(text) });
    received += 1;
    if (received >= limit) {
      client.close();
      process.exit(0);
    }
  });
  client.on("close", () => process.exit(0));
  client.on("error", (error) => {
    console.error(`client: ${error.message}`);
    process.exit(1);
  });
}

connect(0);
