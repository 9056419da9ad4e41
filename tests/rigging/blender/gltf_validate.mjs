// Validate a .glb/.gltf with the Khronos glTF validator (npm package gltf-validator).
// Usage: NODE_PATH=<dir>/node_modules node gltf_validate.mjs FILE
// Prints the validation report as JSON on stdout; exit code 0 when the report has no errors, 1 otherwise.
import { createRequire } from "node:module";
import { readFileSync } from "node:fs";
import path from "node:path";

const require = createRequire(path.join(process.env.EMA_GLTF_VALIDATOR_DIR || process.cwd(), "noop.js"));
const validator = require("gltf-validator");
const file = process.argv[2];
if (!file) {
  console.error("usage: node gltf_validate.mjs FILE.glb");
  process.exit(2);
}
const bytes = new Uint8Array(readFileSync(file));
const report = await validator.validateBytes(bytes, { uri: path.basename(file), maxIssues: 100 });
console.log(JSON.stringify(report, null, 2));
process.exit(report.issues.numErrors === 0 ? 0 : 1);
