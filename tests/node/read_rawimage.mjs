// Reads a doraemon-replay log with the official TypeScript MCAP reader (@mcap/core, zstd
// chunks through fzstd) and decodes its RGB, depth and segmentation as foxglove.RawImage with
// protobufjs from the schema the file carries, as Foxglove does.
//
// Usage: node read_rawimage.mjs LOG.mcap
// Prints one JSON object: per topic, the schema, encoding, size and, per message, the
// sample sum / min / max / zero count (the little-endian uint16 pixels of 16UC1, each byte
// of rgb8, whose rows are width * 3 bytes of R, G, B).
import { open } from "node:fs/promises";

import { McapIndexedReader } from "@mcap/core";
import { decompress } from "fzstd";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

const TOPICS = ["/camera/rgb", "/camera/depth", "/camera/segmentation"];

class FileReadable {
  constructor(handle) {
    this.handle = handle;
  }
  async size() {
    return BigInt((await this.handle.stat()).size);
  }
  async read(offset, size) {
    const buffer = new Uint8Array(Number(size));
    await this.handle.read(buffer, 0, Number(size), Number(offset));
    return buffer;
  }
}

function pixelStats(img) {
  if (img.encoding === "rgb8") {
    let sum = 0;
    let min = 255;
    let max = 0;
    let zeros = 0;
    for (let row = 0; row < img.height; row++) {
      for (let i = 0; i < img.width * 3; i++) {
        const v = img.data[row * img.step + i];
        sum += v;
        if (v < min) min = v;
        if (v > max) max = v;
        if (v === 0) zeros++;
      }
    }
    return { sum, min, max, zeros };
  }
  if (img.encoding !== "16UC1" && img.encoding !== "mono16") {
    throw new Error(`unexpected encoding ${img.encoding}`);
  }
  const view = new DataView(img.data.buffer, img.data.byteOffset, img.data.byteLength);
  let sum = 0;
  let min = 65535;
  let max = 0;
  let zeros = 0;
  for (let row = 0; row < img.height; row++) {
    for (let col = 0; col < img.width; col++) {
      const v = view.getUint16(row * img.step + col * 2, true);
      sum += v;
      if (v < min) min = v;
      if (v > max) max = v;
      if (v === 0) zeros++;
    }
  }
  return { sum, min, max, zeros };
}

async function main() {
  const path = process.argv[2];
  if (!path) throw new Error("usage: node read_rawimage.mjs LOG.mcap");
  const handle = await open(path, "r");
  try {
    const reader = await McapIndexedReader.Initialize({
      readable: new FileReadable(handle),
      decompressHandlers: {
        zstd: (buffer, decompressedSize) =>
          decompress(buffer, new Uint8Array(Number(decompressedSize))),
      },
    });
    const types = new Map();
    const out = {};
    for await (const message of reader.readMessages({ topics: TOPICS, validateCrcs: true })) {
      const channel = reader.channelsById.get(message.channelId);
      const schema = reader.schemasById.get(channel.schemaId);
      if (!types.has(schema.id)) {
        if (schema.encoding !== "protobuf") throw new Error(`${channel.topic}: not protobuf`);
        const set = descriptor.FileDescriptorSet.decode(schema.data);
        types.set(schema.id, protobuf.Root.fromDescriptor(set).lookupType(schema.name));
      }
      const img = types.get(schema.id).decode(message.data);
      const bytesPerPixel = img.encoding === "rgb8" ? 3 : 2;
      if (img.step < img.width * bytesPerPixel || img.data.length < img.step * img.height) {
        throw new Error(`${channel.topic}: ${img.data.length} bytes for ${img.width}x${img.height}`);
      }
      const entry = (out[channel.topic] ??= {
        schema: schema.name, encoding: img.encoding, width: img.width, height: img.height,
        step: img.step, frame_id: img.frame_id ?? img.frameId, messages: [],
      });
      entry.messages.push({ log_time: message.logTime.toString(), ...pixelStats(img) });
    }
    process.stdout.write(JSON.stringify(out) + "\n");
  } finally {
    await handle.close();
  }
}

main().catch((err) => {
  process.stderr.write(`read_rawimage: ${err.message}\n`);
  process.exit(1);
});
