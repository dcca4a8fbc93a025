// Reads every JSON channel as Foxglove's app reads it, and checks every
// message against its schema as JSON Schema 2020-12.
//
// Usage: node channels.js PEERS CHANNELS.json
//
// PEERS is the folder the system tests install their npm packages in (see
// tests/system/peers.rs). The reader is the app's own code: the
// `parseJsonSchema` and `parseChannel` modules of Foxglove's
// `mcap-support`, cut by their module markers out of the unminified
// webpack chunk that `@foxglove/studio-base` ships (Lichtblick forked
// this code; docs/live.md says how the two differ). The validator is ajv's
// 2020-12 build.
//
// CHANNELS.json: [{ "source", "topic", "encoding", "schemaName",
// "schemaEncoding", "schema" (text), "messages": [text, ...] }, ...].
// Prints one line per channel, and exits 1 if any channel failed.
"use strict";

const fs = require("fs");
const path = require("path");
const { createRequire } = require("module");

const [peers, channelsFile] = process.argv.slice(2);
const peerRequire = createRequire(path.join(peers, "node_modules", "index.js"));

const CHUNK = "package/assets/8790.5c6f3a8be23824eb6d67.js";
const MODULES = ["../mcap-support/src/parseJsonSchema.ts", "../mcap-support/src/parseChannel.ts"];

// Each module's text runs from its marker to the next module's.
function moduleText(chunk, name) {
  const marker = `;// CONCATENATED MODULE: ${name}\n`;
  const start = chunk.indexOf(marker);
  if (start < 0) {
    throw new Error(`${CHUNK} holds no module ${name}`);
  }
  const rest = chunk.slice(start + marker.length);
  const end = rest.search(/\n(;\/\/ CONCATENATED MODULE: |\/\/ EXTERNAL MODULE: )/);
  return end < 0 ? rest : rest.slice(0, end);
}

const chunk = fs.readFileSync(path.join(peers, CHUNK), "utf8");
const source = MODULES.map((name) => moduleText(chunk, name)).join("\n");
// The modules' one import the JSON branch uses is @protobufjs/base64 (for
// `contentEncoding: base64`); the other branches are never reached here.
const { parseChannel } = new Function(
  "base64",
  `"use strict";\n${source}\nreturn { parseJsonSchema, parseChannel };`,
)(peerRequire("@protobufjs/base64"));

const Ajv2020 = peerRequire("ajv/dist/2020");
const ajv = new Ajv2020({ strict: true, allErrors: true });
// The number formats schemars writes, with the ranges they promise.
const ranges = {
  uint8: [0, 2 ** 8 - 1],
  uint16: [0, 2 ** 16 - 1],
  uint32: [0, 2 ** 32 - 1],
  uint64: [0, 2 ** 64 - 1],
  int8: [-(2 ** 7), 2 ** 7 - 1],
  int16: [-(2 ** 15), 2 ** 15 - 1],
  int32: [-(2 ** 31), 2 ** 31 - 1],
  int64: [-(2 ** 63), 2 ** 63 - 1],
};
for (const [name, [low, high]] of Object.entries(ranges)) {
  ajv.addFormat(name, { type: "number", validate: (x) => Number.isInteger(x) && x >= low && x <= high });
}
for (const name of ["float", "double"]) {
  ajv.addFormat(name, { type: "number", validate: (x) => Number.isFinite(x) });
}

const channels = JSON.parse(fs.readFileSync(channelsFile, "utf8"));
let failed = 0;
for (const c of channels) {
  const where = `${c.source} ${c.topic}`;
  try {
    // Lichtblick's parseChannel, unlike this one, refuses a JSON channel
    // without a schema.
    if (c.schemaEncoding !== "jsonschema" || c.schema.length === 0) {
      throw new Error(`no JSON Schema (Lichtblick requires one): ${JSON.stringify(c.schemaEncoding)}`);
    }
    const parsed = parseChannel({
      messageEncoding: c.encoding,
      schema: {
        name: c.schemaName,
        encoding: c.schemaEncoding,
        data: new TextEncoder().encode(c.schema),
      },
    });
    const fields = parsed.datatypes.get(c.schemaName).definitions.length;
    const validate = ajv.compile(JSON.parse(c.schema));
    c.messages.forEach((text, i) => {
      parsed.deserialize(new TextEncoder().encode(text));
      if (!validate(JSON.parse(text))) {
        throw new Error(`message ${i} does not validate: ${ajv.errorsText(validate.errors)}: ${text}`);
      }
    });
    console.log(`ok ${where}: ${fields} fields, ${c.messages.length} messages`);
  } catch (e) {
    failed += 1;
    console.log(`FAILED ${where}: ${e.message}`);
  }
}
console.log(`${channels.length - failed} channels read, ${failed} failed`);
process.exit(failed > 0 ? 1 : 0);
