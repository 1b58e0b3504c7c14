// Validate a glTF/GLB file with the Khronos glTF Validator; prints its JSON report.
// Usage: node gltf_validate.js FILE  (gltf-validator resolved from NODE_PATH)
"use strict";
const fs = require("fs");
const path = require("path");
const validator = require("gltf-validator");

const file = path.resolve(process.argv[2]);
const folder = path.dirname(file);
validator
  .validateBytes(new Uint8Array(fs.readFileSync(file)), {
    uri: path.basename(file),
    maxIssues: 100,
    externalResourceFunction: (uri) =>
      new Promise((resolve, reject) => {
        const target = path.resolve(folder, decodeURIComponent(uri));
        if (path.dirname(target) !== folder) {
          reject(`refused: ${uri} is outside the file's folder`);
          return;
        }
        fs.readFile(target, (err, data) => (err ? reject(err.toString()) : resolve(data)));
      }),
  })
  .then(
    (report) => console.log(JSON.stringify(report)),
    (error) => {
      console.error(String(error));
      process.exit(2);
    },
  );
