"""Checks exported MaAST models with the reference ONNX tools.

Usage: check_onnx.py MODEL.onnx [...]
For each model: onnx.checker (full check, with shape inference), then ONNX
Runtime on random inputs at batch 1 and 3: output shapes, finite values,
attention rows summing to 1, the GRU reset by not_done = 0, and batch rows
equal to single-sample runs. Prints one JSON line per model.
"""
import json
import sys

import numpy as np
import onnx
import onnxruntime as ort


def inputs_for(sess, batch, rng):
    feeds = {}
    for i in sess.get_inputs():
        shape = [batch if isinstance(d, str) else d for d in i.shape]
        if i.name == "prev_action":
            feeds[i.name] = rng.integers(0, 5, size=shape).astype(np.int64)
        elif i.name == "map":
            feeds[i.name] = (rng.random(shape) < 0.2).astype(np.float32)
        elif i.name == "not_done":
            feeds[i.name] = np.ones(shape, np.float32)
        else:
            feeds[i.name] = rng.standard_normal(shape).astype(np.float32)
    return feeds


def check(path):
    model = onnx.load(path)
    onnx.checker.check_model(model, full_check=True)
    meta = {p.key: p.value for p in model.metadata_props}
    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]
    rng = np.random.default_rng(0)
    feeds = inputs_for(sess, 3, rng)
    out = dict(zip(names, sess.run(None, feeds)))
    hidden = feeds["h0"].shape[2]
    assert out["logits"].shape == (3, 4), out["logits"].shape
    assert out["value"].shape == (3, 1)
    assert out["h1"].shape == (1, 3, hidden)
    for k, v in out.items():
        assert np.isfinite(v).all(), f"{k} has non-finite values"
    if "attention" in out:
        rows = out["attention"].sum(axis=-1)
        assert np.allclose(rows, 1.0, atol=1e-4), "attention rows must sum to 1"
    # Batch rows equal single-sample runs.
    worst = 0.0
    for b in range(3):
        single = {k: (v[:, b : b + 1] if k == "h0" else v[b : b + 1]) for k, v in feeds.items()}
        one = dict(zip(names, sess.run(None, single)))
        for k in names:
            ref = out[k][:, b : b + 1] if k == "h1" else out[k][b : b + 1]
            worst = max(worst, float(np.abs(one[k] - ref).max()))
    assert worst < 1e-4, f"batch rows differ from single runs by {worst}"
    # not_done = 0 makes the result independent of h0.
    reset = dict(feeds)
    reset["not_done"] = np.zeros_like(feeds["not_done"])
    a = sess.run(["h1"], reset)[0]
    reset["h0"] = rng.standard_normal(feeds["h0"].shape).astype(np.float32)
    b = sess.run(["h1"], reset)[0]
    assert np.allclose(a, b, atol=1e-6), "not_done = 0 must reset the GRU state"
    return {
        "model": path,
        "variant": meta.get("mast.variant"),
        "outputs": names,
        "parameters": int(meta.get("mast.parameters", 0)),
        "batch_vs_single": worst,
        "opset": model.opset_import[0].version,
    }


if __name__ == "__main__":
    for p in sys.argv[1:]:
        print(json.dumps(check(p)), flush=True)
