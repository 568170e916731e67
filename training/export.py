"""``uavnav export``: a policy bundle -> a companion-computer bundle with an ONNX model.

The exported directory holds (see :mod:`autonomy.policy`)::

    model.onnx    the policy MLP as an ONNX graph (Gemm + Tanh/Relu nodes, opset 17,
                  IR version 8 so that older onnxruntime builds on ARM boards load it):
                  input "observation" float32 (batch, obs_size), output "logits" float32
                  (batch, num_actions); no argmax inside, so sampling still works
    weights.npz   the bundle's weights, unchanged (the runtime checks the ONNX graph
                  against them at load, and the numpy backend can fly them)
    spec.json     the bundle's spec plus a "model" entry (file, format, opset, names,
                  SHA-256) and an "export" entry (exporter, source weights SHA-256)
    SHA256SUMS    ``sha256sum`` format over the three files above

The graph is written from the weights with the ``onnx`` package alone: the MLP is a fixed
stack of Gemm and activation nodes, so no tracing (and no torch) is needed, and the same
bundle always exports to byte-identical files. The export then loads the result the way
the runtime does (checksums, spec, ONNX shapes, logits against the weights) and reports
the largest logit difference between onnxruntime and numpy on seeded probe observations.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from autonomy.policy import (
    CHECKSUM_FILE,
    MODEL_FILE,
    ONNX_INPUT,
    ONNX_OUTPUT,
    SPEC_FILE,
    WEIGHTS_FILE,
    Policy,
    PolicyBundleError,
    backend_available,
    probe_observations,
    sha256_file,
    write_checksums,
)

ONNX_OPSET = 17
ONNX_IR_VERSION = 8
EXPORTER = "uavnav export 1"
PROBE_COUNT = 1000


@dataclass(frozen=True)
class ExportResult:
    """out_dir: the exported bundle. max_abs_logit_diff: onnxruntime vs numpy on
    ``PROBE_COUNT`` probe observations (None when onnxruntime is not installed here)."""

    out_dir: Path
    files: tuple[str, ...]
    max_abs_logit_diff: float | None
    same_actions: bool | None


def mlp_to_onnx(layers: list[tuple[np.ndarray, np.ndarray]], activation: str, obs_size: int,
                num_actions: int, *, doc: str = ""):
    """An ``onnx.ModelProto`` computing ``logits`` from ``observation`` for the MLP
    ``layers`` ((weight (out, in), bias (out,)) pairs, logits layer last)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    act_op = {"tanh": "Tanh", "relu": "Relu"}.get(activation)
    if act_op is None:
        raise PolicyBundleError(f"cannot export activation {activation!r}: only tanh and relu")
    nodes, inits = [], []
    h = ONNX_INPUT
    for i, (w, b) in enumerate(layers):
        inits.append(numpy_helper.from_array(np.asarray(w, np.float32), f"pi.{i}.weight"))
        inits.append(numpy_helper.from_array(np.asarray(b, np.float32), f"pi.{i}.bias"))
        last = i == len(layers) - 1
        lin = ONNX_OUTPUT if last else f"pi.{i}.linear"
        nodes.append(helper.make_node("Gemm", [h, f"pi.{i}.weight", f"pi.{i}.bias"], [lin],
                                      name=f"pi.{i}.gemm", transB=1))
        if not last:
            h = f"pi.{i}.out"
            nodes.append(helper.make_node(act_op, [lin], [h], name=f"pi.{i}.{activation}"))
    graph = helper.make_graph(
        nodes, "uavnav_policy",
        [helper.make_tensor_value_info(ONNX_INPUT, TensorProto.FLOAT, ["batch", obs_size])],
        [helper.make_tensor_value_info(ONNX_OUTPUT, TensorProto.FLOAT, ["batch", num_actions])],
        initializer=inits)
    model = helper.make_model(graph, producer_name="uavnav", producer_version=EXPORTER,
                              opset_imports=[helper.make_opsetid("", ONNX_OPSET)],
                              doc_string=doc)
    model.ir_version = ONNX_IR_VERSION
    onnx.checker.check_model(model, full_check=True)
    return model


def export_bundle(bundle: str | Path, out_dir: str | Path, *, force: bool = False) -> ExportResult:
    """Export ``bundle`` to ``out_dir`` (created; must be empty unless ``force``)."""
    try:
        import onnx
    except ImportError:
        raise PolicyBundleError(
            "uavnav export needs the onnx package: pip install 'uavnav[train]'") from None
    bundle, out_dir = Path(bundle), Path(out_dir)
    policy = Policy.load(bundle)
    spec = policy.spec
    if out_dir.exists() and not out_dir.is_dir():
        raise PolicyBundleError(f"--out {out_dir} exists and is not a directory")
    if out_dir.resolve() == bundle.resolve():
        raise PolicyBundleError("--out must be a new directory, not the bundle itself")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not force:
        raise PolicyBundleError(
            f"--out {out_dir} is not empty; choose a new directory or pass --force to "
            "replace its bundle files")
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in (SPEC_FILE, WEIGHTS_FILE, MODEL_FILE, CHECKSUM_FILE):
        (out_dir / name).unlink(missing_ok=True)

    weights_name = spec.raw.get("weights", {}).get("file", WEIGHTS_FILE)
    shutil.copyfile(bundle / weights_name, out_dir / WEIGHTS_FILE)
    weights_sha = sha256_file(out_dir / WEIGHTS_FILE)
    model = mlp_to_onnx(policy.layers, spec.activation, spec.observation.size(),
                        spec.actions.num_actions,
                        doc=f"uavnav policy; weights.npz sha256 {weights_sha}")
    onnx.save_model(model, str(out_dir / MODEL_FILE))

    raw = dict(spec.raw)
    raw["weights"] = {"file": WEIGHTS_FILE, "sha256": weights_sha}
    raw["model"] = {"file": MODEL_FILE, "format": "onnx", "opset": ONNX_OPSET,
                    "ir_version": ONNX_IR_VERSION, "input": ONNX_INPUT, "output": ONNX_OUTPUT,
                    "input_shape": ["batch", spec.observation.size()],
                    "output_shape": ["batch", spec.actions.num_actions],
                    "sha256": sha256_file(out_dir / MODEL_FILE)}
    raw["export"] = {"exporter": EXPORTER, "source_weights_sha256": weights_sha}
    (out_dir / SPEC_FILE).write_text(json.dumps(raw, indent=2, sort_keys=True) + "\n")
    files = (MODEL_FILE, SPEC_FILE, WEIGHTS_FILE)
    write_checksums(out_dir, list(files))

    diff = same = None
    exported = Policy.load(out_dir)  # checksums + spec, numpy
    if backend_available("onnx"):
        onnx_policy = Policy.load(out_dir, backend="onnx")  # + ONNX shapes and logits
        probe = probe_observations(spec.observation, PROBE_COUNT, seed=1)
        ref, got = exported.logits(probe), onnx_policy.logits(probe)
        diff = float(np.max(np.abs(got - ref)))
        same = bool(np.array_equal(np.argmax(ref, axis=1), np.argmax(got, axis=1)))
    return ExportResult(out_dir, (*files, CHECKSUM_FILE), diff, same)
