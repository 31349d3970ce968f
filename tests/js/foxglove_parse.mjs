// Read hil logs as Foxglove Studio does: every channel through Studio's own
// parseChannel / parseJsonSchema (@foxglove/studio-base 1.48.0, the code Lichtblick
// forked), every message deserialized with it.
//
//   node foxglove_parse.mjs STUDIO_BASE_DIR LOG.mcap ...
//
// STUDIO_BASE_DIR: the unpacked npm package (`npm pack @foxglove/studio-base@1.48.0`).
// The parser sits in the package's webpack bundle, not as a module of its own
// (@foxglove/mcap-support was never published), so it is taken from the bundle
// verbatim: the text of mcap-support's parseJsonSchema.ts and parseChannel.ts,
// evaluated as they are. Prints one JSON line per log:
// {path, channels: [{topic, schema, error, messages, fields, missing}]}, where
// `fields` are the parsed schema's top-level field names and `missing` the fields
// of a message the parsed schema does not declare (Studio's panels cannot plot them),
// `first` and `last` the first and last message as Studio deserializes them, and
// `all` every message of a channel that has at most 50 (the events).
import fs from "node:fs";
import path from "node:path";
import { createRequire } from "node:module";
import { McapStreamReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";

const require = createRequire(import.meta.url);

function studioParser(dir) {
  const assets = path.join(dir, "assets");
  const marker = "CONCATENATED MODULE: ../mcap-support/src/parseJsonSchema.ts";
  const file = fs.readdirSync(assets).map((f) => path.join(assets, f))
    .find((f) => f.endsWith(".js") && fs.statSync(f).size < 2e6 && fs.readFileSync(f, "utf8").includes(marker));
  if (!file) throw new Error(`no mcap-support parser in ${assets}`);
  const text = fs.readFileSync(file, "utf8");
  const between = (from, to) => {
    const a = text.indexOf(from), b = text.indexOf(to, a);
    if (a < 0 || b < 0) throw new Error(`${file}: cannot find ${from}`);
    return text.slice(a + from.length, b);
  };
  const source = between(marker, "// EXTERNAL MODULE: ../../node_modules/protobufjs/index.js") +
    between("CONCATENATED MODULE: ../mcap-support/src/protobufDefinitionsToDatatypes.ts",
            "// EXTERNAL MODULE: ../../node_modules/protobufjs/ext/descriptor/index.js") +
    between("CONCATENATED MODULE: ../mcap-support/src/parseChannel.ts", ";// CONCATENATED MODULE: ../mcap-support/src/decompressHandlers.ts");
  // base64: only for contentEncoding "base64" strings, which hil does not write. The
  // protobuf path takes protobufjs and its descriptor extension, as the bundle does.
  const base64 = { length: () => { throw new Error("base64 content"); }, decode: () => 0 };
  const protobufjs = require("protobufjs");
  const descriptor = require("protobufjs/ext/descriptor");
  return new Function("base64", "protobufjs_default", "descriptor",
    `${source}\nreturn { parseChannel, parseJsonSchema };`)(base64, () => protobufjs, descriptor);
}

const [dir, ...logs] = process.argv.slice(2);
const { parseChannel } = studioParser(dir);
const decompressHandlers = await loadDecompressHandlers();

function undeclared(value, typeName, datatypes, prefix, out) {
  const def = datatypes.get(typeName);
  if (!def || value == null || typeof value !== "object" || Array.isArray(value)) return;
  const fields = new Map(def.definitions.filter((f) => !f.isConstant).map((f) => [f.name, f]));
  for (const [k, v] of Object.entries(value)) {
    const f = fields.get(k);
    if (!f) { out.add(prefix + k); continue; }
    if (f.isComplex) {
      for (const item of (f.isArray ? v : [v])) undeclared(item, f.type, datatypes, `${prefix}${k}.`, out);
    }
  }
}

for (const log of logs) {
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  reader.append(fs.readFileSync(log));
  const schemas = new Map(), channels = new Map();
  for (let rec; (rec = reader.nextRecord()); ) {
    if (rec.type === "Schema") schemas.set(rec.id, rec);
    else if (rec.type === "Channel" && !channels.has(rec.id)) {  // (the summary repeats them)
      const schema = schemas.get(rec.schemaId);
      const entry = { topic: rec.topic, schema: schema?.name ?? null, error: null, messages: 0, fields: [], missing: new Set(),
                      first: null, last: null, all: [] };
      try {
        entry.parsed = parseChannel({ messageEncoding: rec.messageEncoding, schema });
        const root = entry.parsed.datatypes.get(schema?.name);
        entry.fields = root ? root.definitions.filter((f) => !f.isConstant).map((f) => f.name) : [];
      } catch (e) {
        entry.error = String(e.message ?? e);
      }
      channels.set(rec.id, entry);
    } else if (rec.type === "Message") {
      const entry = channels.get(rec.channelId);
      if (!entry.parsed) continue;
      try {
        const value = entry.parsed.deserialize(rec.data);
        undeclared(value, entry.schema, entry.parsed.datatypes, "", entry.missing);
        entry.first ??= value;
        entry.last = value;
        if (entry.all.length <= 50) entry.all.push(value);
        entry.messages += 1;
      } catch (e) {
        entry.error ??= `message ${entry.messages}: ${e.message ?? e}`;
      }
    }
  }
  const out = [...channels.values()].map(({ parsed, missing, all, ...c }) =>
    ({ ...c, missing: [...missing].slice(0, 20), all: all.length > 50 ? null : all }));
  // protobuf 64-bit integers decode as Long objects or BigInt: numbers here
  const plain = (_k, v) => (typeof v === "bigint" ? Number(v) : v?.low !== undefined && v?.high !== undefined ? Number(BigInt(v.high >>> 0) << 32n | BigInt(v.low >>> 0)) : v);
  console.log(JSON.stringify({ path: log, channels: out }, plain));
}
