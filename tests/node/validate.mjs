// Validate glTF / GLB files with the Khronos glTF-Validator.
// Usage: node validate.mjs FILE...   Prints one JSON array on stdout, one entry per file:
// {file, numErrors, numWarnings, numInfos, numHints, messages: [{code, severity, message,
// pointer}]}. Exits 0 when every file was validated (whatever it found), 2 on a usage error.
import { readFile } from "node:fs/promises";
import path from "node:path";
import validator from "gltf-validator";

async function validate(file) {
  const data = new Uint8Array(await readFile(file));
  const report = await validator.validateBytes(data, {
    uri: path.basename(file),
    maxIssues: 0,
    writeTimestamp: false,
    externalResourceFunction: async (uri) =>
      new Uint8Array(await readFile(path.resolve(path.dirname(file), decodeURIComponent(uri)))),
  });
  const issues = report.issues;
  return {
    file,
    numErrors: issues.numErrors,
    numWarnings: issues.numWarnings,
    numInfos: issues.numInfos,
    numHints: issues.numHints,
    messages: issues.messages.map(({ code, severity, message, pointer }) =>
      ({ code, severity, message, pointer })),
  };
}

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error("usage: node validate.mjs FILE...");
  process.exit(2);
}
const results = [];
for (const file of files) results.push(await validate(file));
process.stdout.write(JSON.stringify(results) + "\n");
