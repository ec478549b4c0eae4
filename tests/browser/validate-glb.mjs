// The Khronos glTF validator (npm gltf-validator, pinned in package-lock.json) on .glb files.
//
//   node validate-glb.mjs FILE.glb [FILE.glb ...]
//
// Prints each file's issue counts, every message, and what the validator saw (draw calls,
// vertices, triangles, skins, animations); fails (exit 1) unless every file has no errors, no
// warnings, no infos and no hints, and holds one skinned draw call and an animation. Exit 2:
// bad arguments.
import fs from "node:fs";
import { createRequire } from "node:module";

const validator = createRequire(import.meta.url)("gltf-validator");
const files = process.argv.slice(2);
if (files.length === 0 || files.some((f) => !fs.existsSync(f))) {
  console.error("usage: node validate-glb.mjs FILE.glb [FILE.glb ...]");
  process.exit(2);
}
let failed = 0;
for (const file of files) {
  const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)), { uri: file, maxIssues: 100 });
  const { numErrors, numWarnings, numInfos, numHints, messages } = report.issues;
  const i = report.info;
  console.log(`${file}: gltf-validator ${report.validatorVersion}: ${numErrors} errors, ${numWarnings} warnings, ` +
    `${numInfos} infos, ${numHints} hints; ${i.drawCallCount} draw call(s), ${i.totalVertexCount} vertices, ` +
    `${i.totalTriangleCount} triangles, skins ${i.hasSkins}, ${i.animationCount} animation(s), ` +
    `${i.materialCount} material(s), max ${i.maxInfluences} influences`);
  for (const m of messages) console.log(`  ${["error", "warning", "info", "hint"][m.severity]} ${m.code} at ${m.pointer}: ${m.message}`);
  const ok = numErrors + numWarnings + numInfos + numHints === 0 && i.drawCallCount === 1 && i.hasSkins &&
    i.animationCount === 1 && i.totalTriangleCount > 0;
  if (!ok) failed++;
}
if (failed) {
  console.error(`FAIL glTF validator: ${failed} of ${files.length} file(s) not clean`);
  process.exit(1);
}
console.log(`glTF validator: ${files.length} file(s) clean`);
