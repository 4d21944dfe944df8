// Print the Khronos glTF-Validator JSON report of one .gltf/.glb file on stdout.
// Usage: node validate.mjs FILE [MAX_ISSUES]
// FILE "-": the path is read from stdin (a caller starts node while it writes the file).
// External resources (buffers, images) are read relative to FILE's folder; a uri that leaves
// the folder is refused. Exit code 0 when a report was printed (whatever its severities),
// 2 when the file could not be read at all.
import { readFile } from "node:fs/promises";
import path from "node:path";
import validator from "gltf-validator";

async function readStdin() {
  const chunks = [];
  for await (const chunk of process.stdin) chunks.push(chunk);
  return Buffer.concat(chunks).toString("utf8").trim();
}

const file = process.argv[2] === "-" ? await readStdin() : process.argv[2];
const maxIssues = Number(process.argv[3] || 1000);
if (!file) {
  console.error("usage: node validate.mjs FILE [MAX_ISSUES]");
  process.exit(2);
}
const folder = path.resolve(path.dirname(file));
let data;
try {
  data = new Uint8Array(await readFile(file));
} catch (err) {
  console.error(`cannot read ${file}: ${err.message}`);
  process.exit(2);
}
try {
  const report = await validator.validateBytes(data, {
    uri: path.basename(file),
    maxIssues,
    externalResourceFunction: async (uri) => {
      const target = path.resolve(folder, decodeURIComponent(uri));
      if (target !== folder && !target.startsWith(folder + path.sep)) {
        throw new Error(`uri escapes the folder: ${uri}`);
      }
      return new Uint8Array(await readFile(target));
    },
  });
  process.stdout.write(JSON.stringify(report));
} catch (err) {
  console.error(`validator failed on ${file}: ${err}`);
  process.exit(2);
}
