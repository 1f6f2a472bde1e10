// @mcap/core (Foxglove's TypeScript MCAP library) reads an lfo episode file: the indexed
// reader (the summary CRC, each chunk's CRC as its messages are read), the stream reader
// (every record, each chunk's CRC); prints the messages per topic and the schemas.
// (@mcap/core 2.2.2 does not check the data-section CRC; lfo's reader does.)
//
//   npm install @mcap/core @foxglove/wasm-zstd     # in a scratch folder, outside the repository
//   NODE_PATH=<that folder>/node_modules node benchmarks/mcap_core_read.cjs data/episodes/mission_0000.mcap
const fs = require("fs");
const { McapIndexedReader, McapStreamReader } = require("@mcap/core");
const zstd = require("@foxglove/wasm-zstd");
(async () => {
  await zstd.isLoaded;
  const decompressHandlers = { zstd: (buf, size) => zstd.decompress(buf, Number(size)) };
  const file = process.argv[2];
  const bytes = fs.readFileSync(file);
  const readable = { size: async () => BigInt(bytes.length),
                     read: async (off, len) => bytes.subarray(Number(off), Number(off + len)) };
  const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
  const counts = {};
  const topic = new Map([...reader.channelsById].map(([id, c]) => [id, c.topic]));
  for await (const m of reader.readMessages({ validateCrcs: true })) {
    const t = topic.get(m.channelId); counts[t] = (counts[t] || 0) + 1;
  }
  const schemas = [...reader.schemasById.values()].map(s => s.name).sort();
  const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  stream.append(bytes);
  let n = 0, kinds = {}, rec;
  while ((rec = stream.nextRecord())) { kinds[rec.type] = (kinds[rec.type] || 0) + 1; if (rec.type === "Message") n++; }
  console.log(JSON.stringify({ file, library: reader.header.library, chunks: reader.chunkIndexes.length,
    dataSectionCrc: reader.dataSectionCrc, counts, schemas, streamMessages: n, done: stream.done(), kinds }));
})().catch(e => { console.error("FAILED", e.message); process.exit(1); });
