// Runs the Khronos glTF validator on each GLB/glTF file given on the command
// line and prints one JSON report per file, as a JSON array on stdout:
//   [{"file": ..., "numErrors": n, "numWarnings": n, "messages": [...]}, ...]
// Exit status 0 when every file was read (the caller judges the counts),
// 2 when a file could not be validated at all.
import { readFileSync } from "node:fs";
import validator from "gltf-validator";

const results = [];
let failed = false;
for (const file of process.argv.slice(2)) {
  try {
    const report = await validator.validateBytes(new Uint8Array(readFileSync(file)), {
      uri: file,
      maxIssues: 200,
    });
    results.push({
      file,
      numErrors: report.issues.numErrors,
      numWarnings: report.issues.numWarnings,
      numInfos: report.issues.numInfos,
      numHints: report.issues.numHints,
      messages: report.issues.messages,
      info: report.info,
    });
  } catch (error) {
    failed = true;
    results.push({ file, fatal: String(error) });
  }
}
process.stdout.write(JSON.stringify(results));
process.exit(failed ? 2 : 0);
