// A Foxglove client made of Foxglove's own libraries (ws-protocol's client, rosmsg's schema parser, the ROS 2 CDR
// reader), as the Foxglove app is: it subscribes to every channel `dels3d view` advertises, parses each schema and
// decodes the first message of each topic. Prints one JSON line, when every wanted topic has decoded or at the
// timeout.   usage: node client.mjs ws://HOST:PORT TIMEOUT_S TOPIC...
import rosmsg from "@foxglove/rosmsg";
import serialization from "@foxglove/rosmsg2-serialization";
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { parse } = rosmsg;                          // CommonJS packages: their exports hang off the default one
const { MessageReader } = serialization;
const { FoxgloveClient } = wsProtocol;

const [url, timeoutS, ...wanted] = process.argv.slice(2);
const report = { schemas: {}, schema_errors: {}, decoded: {}, decode_errors: {}, unadvertised: [], statuses: [],
  legacy_subprotocol: null };
const readers = new Map(); // subscription id -> [topic, reader]
const channels = new Map(); // channel id -> the advertised channel

// what the test checks of a decoded message: its fields, and the few values that say it is the right one
function summary(msg) {
  const out = { fields: Object.keys(msg) };
  if (msg.header) out.frame_id = msg.header.frame_id;
  if (msg.width !== undefined) Object.assign(out, { width: msg.width, height: msg.height, encoding: msg.encoding });
  if (msg.transforms) out.transforms = msg.transforms.length;
  if (msg.status) out.statuses = msg.status.length;
  if (msg.poses) out.poses = msg.poses.length;
  return out;
}

function finish() {
  console.log(JSON.stringify(report));
  process.exit(0);
}

// the subprotocol older clients offer alone: the server's answer, for the README's compatibility note
const legacy = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
legacy.on("unexpected-response", (_req, res) => { report.legacy_subprotocol = res.statusCode; });
legacy.on("open", () => { report.legacy_subprotocol = "connected"; legacy.close(); });
legacy.on("error", () => {});

const client = new FoxgloveClient({ ws: new WebSocket(url, ["foxglove.sdk.v1"]) });
client.on("error", (e) => { report.error = String(e); });
const readerOf = (channel) => new MessageReader(parse(channel.schema, { ros2: true }));
client.on("advertise", (advertised) => {
  for (const channel of advertised) {
    try {
      const reader = readerOf(channel);
      report.schemas[channel.topic] = channel.schemaName;
      channels.set(channel.id, channel);
      readers.set(client.subscribe(channel.id), [channel.topic, reader]);
    } catch (e) {
      report.schema_errors[channel.topic] = String(e);
    }
  }
});
// foxglove-sdk 0.30.3 can answer a subscription sent at once on an advertisement made while the client is
// connected with "Unknown channel ID: N" (about one run in three beside the demo): try again a moment later
client.on("status", (status) => {
  report.statuses.push(status.message);
  const unknown = /Unknown channel ID: (\d+)/.exec(status.message);
  const channel = unknown && channels.get(Number(unknown[1]));
  if (channel) setTimeout(() => readers.set(client.subscribe(channel.id), [channel.topic, readerOf(channel)]), 100);
});
client.on("unadvertise", (ids) => { report.unadvertised.push(...ids); });
client.on("message", ({ subscriptionId, data }) => {
  const [topic, reader] = readers.get(subscriptionId) ?? [];
  if (topic === undefined || topic in report.decoded) return;
  try {
    report.decoded[topic] = summary(reader.readMessage(data));
  } catch (e) {
    report.decode_errors[topic] = String(e);
  }
  client.unsubscribe(subscriptionId); // one of each is the check: the graph's viewer need not send it more
  if (wanted.every((t) => t in report.decoded)) finish();
});
setTimeout(finish, Number(timeoutS) * 1000);
process.on("SIGTERM", finish);
