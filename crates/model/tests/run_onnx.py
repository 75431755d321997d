"""Runs an exported MaAST model in ONNX Runtime on inputs written by Rust.

Usage: run_onnx.py MODEL.onnx DIR
DIR/inputs.json lists the inputs: [{"name", "shape", "dtype" ("f32" or
"i64"), "file"}], each file raw little-endian values, row-major. Every
output of the model is written to DIR/out_<name>.bin (little-endian f32),
and DIR/outputs.json lists them: [{"name", "shape", "file"}]. Used by
tests/parity.rs to compare ONNX Runtime with the Rust reference.
"""
import json
import os
import sys

import numpy as np
import onnxruntime as ort

DTYPES = {"f32": np.dtype("<f4"), "i64": np.dtype("<i8")}


def main(model, folder):
    with open(os.path.join(folder, "inputs.json")) as f:
        manifest = json.load(f)
    feeds = {}
    for entry in manifest:
        data = np.fromfile(os.path.join(folder, entry["file"]), dtype=DTYPES[entry["dtype"]])
        feeds[entry["name"]] = data.reshape(entry["shape"])
    opts = ort.SessionOptions()
    sess = ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])
    expected = {i.name for i in sess.get_inputs()}
    if expected != set(feeds):
        raise SystemExit(f"inputs {sorted(feeds)} do not match the model's {sorted(expected)}")
    names = [o.name for o in sess.get_outputs()]
    written = []
    for name, value in zip(names, sess.run(None, feeds)):
        value = np.ascontiguousarray(value, dtype=np.dtype("<f4"))
        file = f"out_{name}.bin"
        value.tofile(os.path.join(folder, file))
        written.append({"name": name, "shape": list(value.shape), "file": file})
    with open(os.path.join(folder, "outputs.json"), "w") as f:
        json.dump(written, f)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    main(sys.argv[1], sys.argv[2])
