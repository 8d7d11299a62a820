// Validate one glTF/GLB file with the Khronos glTF validator (npm: gltf-validator, found
// through NODE_PATH) and print its report's issues as JSON. Used by tests/test_mesh_export.py.
const fs = require("fs");
const validator = require("gltf-validator");

validator.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2])))
  .then((report) => console.log(JSON.stringify(report.issues)))
  .catch((error) => { console.error(String(error)); process.exit(2); });
