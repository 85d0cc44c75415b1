// The reference reading of an MCAP bag for tests/bag/check_bag.py: Foxglove's own TypeScript
// reader (@mcap/core: the indexed reader, which follows the summary and the chunk and message
// indexes, and the stream reader, which checks every CRC) and ROS 2 deserialiser
// (@foxglove/rosmsg2-serialization on the schemas' ros2msg text). Writes OUT/index.json (the file's
// schemas, channels, statistics and every message's fields) and each message's byte array
// (Image and PointCloud2 `data`) as OUT/<n>.bin.
// Usage: node read_mcap.cjs FILE.mcap OUT_DIR
"use strict";
const fs = require("fs");
const path = require("path");
const { McapIndexedReader, McapStreamReader } = require("@mcap/core");
const { loadDecompressHandlers } = require("@mcap/support");
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");

async function main() {
  const [file, out] = process.argv.slice(2);
  const bytes = fs.readFileSync(file);
  fs.mkdirSync(out, { recursive: true });
  const decompressHandlers = await loadDecompressHandlers();

  // Every record in order, CRCs checked (data section, chunks, summary).
  const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  stream.append(bytes);
  const opcodes = {};
  let rec;
  while ((rec = stream.nextRecord()) !== undefined) opcodes[rec.type] = (opcodes[rec.type] || 0) + 1;
  if (!stream.done()) throw new Error("the stream reader did not reach the end");

  const readable = {
    size: async () => BigInt(bytes.length),
    read: async (offset, length) => bytes.subarray(Number(offset), Number(offset + length)),
  };
  const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
  const readers = new Map();
  const schemas = [];
  for (const s of reader.schemasById.values()) {
    schemas.push({ id: s.id, name: s.name, encoding: s.encoding });
    readers.set(s.id, new MessageReader(parse(new TextDecoder().decode(s.data), { ros2: true })));
  }
  const channels = [];
  for (const c of reader.channelsById.values())
    channels.push({ id: c.id, topic: c.topic, schemaId: c.schemaId, messageEncoding: c.messageEncoding });
  const messages = [];
  let n = 0;
  for await (const m of reader.readMessages()) {
    const channel = reader.channelsById.get(m.channelId);
    const msg = readers.get(channel.schemaId).readMessage(m.data);
    const entry = { topic: channel.topic, logTime: m.logTime.toString(), sequence: m.sequence };
    for (const [k, v] of Object.entries(msg)) {
      if (v instanceof Uint8Array) {
        fs.writeFileSync(path.join(out, `${n}.bin`), v);
        entry[k] = { bin: `${n}.bin`, length: v.length };
      } else if (v instanceof Float64Array) {
        entry[k] = Array.from(v);
      } else {
        entry[k] = v;
      }
    }
    messages.push(entry);
    ++n;
  }
  const st = reader.statistics;
  const index = {
    header: reader.header,
    opcodes,
    schemas,
    channels,
    chunkIndexes: reader.chunkIndexes.length,
    statistics: st && {
      messageCount: st.messageCount.toString(),
      channelMessageCounts: Object.fromEntries(
        [...st.channelMessageCounts].map(([k, v]) => [k, v.toString()])),
    },
    messages,
  };
  fs.writeFileSync(path.join(out, "index.json"), JSON.stringify(index, null, 1));
}

main().catch((e) => {
  console.error("read_mcap: " + (e && e.stack ? e.stack : e));
  process.exit(1);
});
