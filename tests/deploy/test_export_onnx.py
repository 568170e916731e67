"""`uavnav export`: ONNX model + spec + SHA256SUMS; checks at load; backends agree."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from autonomy.actions import PAPER_ACTIONS
from autonomy.observation import ObservationSpec
from autonomy.policy import (
    CHECKSUM_FILE,
    MODEL_FILE,
    SPEC_FILE,
    Policy,
    PolicyBundleError,
    choose_backend,
    sha256_file,
    write_checksums,
)
from tests.autonomy.runtime.conftest import write_steer_bundle
from tests.deploy.conftest import REPO
from training.bundled import default_bundle_path
from training.cli import main as uavnav_main
from training.export import export_bundle


def test_onnx_and_torch_give_the_same_action_on_10000_observations(exported_default):
    torch_policy = Policy.load(default_bundle_path(), backend="torch")
    onnx_policy = Policy.load(exported_default, backend="onnx")
    assert onnx_policy.backend == "onnx" and torch_policy.backend == "torch"
    rng = np.random.default_rng(20240611)
    spec = ObservationSpec()
    lo, hi = spec.low(), spec.high()
    inside = lo + (hi - lo) * rng.random((8000, spec.size()))
    wide = rng.normal(0.0, 1.5, (2000, spec.size()))  # also far outside the training box
    obs = np.concatenate([inside, wide]).astype(np.float32)
    a_torch = torch_policy.act(obs)
    a_onnx = onnx_policy.act(obs)
    assert obs.shape[0] == 10_000
    assert np.array_equal(a_torch, a_onnx), f"{int(np.sum(a_torch != a_onnx))} actions differ"
    assert np.max(np.abs(torch_policy.logits(obs) - onnx_policy.logits(obs))) < 1e-4
    assert len(np.unique(a_onnx)) >= 5  # the observations exercise the action table
    # one observation at a time, as the runtime calls it
    assert [onnx_policy.act(o) for o in obs[:50]] == list(a_torch[:50])


def test_export_layout_and_checksums(exported_default):
    files = sorted(p.name for p in exported_default.iterdir())
    assert files == sorted([MODEL_FILE, SPEC_FILE, "weights.npz", CHECKSUM_FILE])
    sums = subprocess.run(["sha256sum", "--check", CHECKSUM_FILE], cwd=exported_default,
                          capture_output=True, text=True)
    assert sums.returncode == 0, sums.stdout + sums.stderr
    spec = json.loads((exported_default / SPEC_FILE).read_text())
    model = spec["model"]
    assert model["format"] == "onnx" and model["input_shape"] == ["batch", 38]
    assert model["output_shape"] == ["batch", 15]
    assert model["sha256"] == sha256_file(exported_default / MODEL_FILE)
    # the training spec travels unchanged
    source = json.loads((default_bundle_path() / SPEC_FILE).read_text())
    for key in ("observation", "actions", "decision_period_s", "training", "curriculum"):
        if key in source:
            assert spec[key] == source[key], key


def test_export_is_byte_identical(exported_default, tmp_path):
    again = export_bundle(default_bundle_path(), tmp_path / "again")
    assert again.same_actions is True and again.max_abs_logit_diff < 1e-4
    for name in again.files:
        assert (tmp_path / "again" / name).read_bytes() == (exported_default / name).read_bytes()


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def test_changed_file_is_refused(exported_default, tmp_path):
    b = _copy(exported_default, tmp_path / "b")
    spec = json.loads((b / SPEC_FILE).read_text())
    spec["decision_period_s"] = 0.25
    (b / SPEC_FILE).write_text(json.dumps(spec))
    with pytest.raises(PolicyBundleError, match="spec.json: checksum mismatch with SHA256SUMS"):
        Policy.load(b, backend="onnx")


def test_exported_bundle_without_checksums_is_refused(exported_default, tmp_path):
    b = _copy(exported_default, tmp_path / "b")
    (b / CHECKSUM_FILE).unlink()
    with pytest.raises(PolicyBundleError, match="without SHA256SUMS"):
        Policy.load(b)


def test_missing_listed_file_is_refused(exported_default, tmp_path):
    b = _copy(exported_default, tmp_path / "b")
    (b / MODEL_FILE).unlink()
    with pytest.raises(PolicyBundleError, match="model.onnx is listed in SHA256SUMS but missing"):
        Policy.load(b)


def test_malformed_checksum_file_is_refused(exported_default, tmp_path):
    b = _copy(exported_default, tmp_path / "b")
    (b / CHECKSUM_FILE).write_text("not a checksum line\n")
    with pytest.raises(PolicyBundleError, match=r"SHA256SUMS:1: not a '<sha256>  <file name>'"):
        Policy.load(b)


def test_model_of_another_policy_is_refused(exported_default, tmp_path):
    """Consistent checksums are not enough: the ONNX graph must compute the weights' logits."""
    other = export_bundle(write_steer_bundle(tmp_path / "steer"), tmp_path / "steer-x").out_dir
    b = _copy(exported_default, tmp_path / "b")
    shutil.copyfile(other / MODEL_FILE, b / MODEL_FILE)
    spec = json.loads((b / SPEC_FILE).read_text())
    spec["model"]["sha256"] = sha256_file(b / MODEL_FILE)
    (b / SPEC_FILE).write_text(json.dumps(spec))
    write_checksums(b, [MODEL_FILE, SPEC_FILE, "weights.npz"])
    Policy.load(b)  # numpy: the weights themselves are fine
    with pytest.raises(PolicyBundleError, match="does not compute the same logits"):
        Policy.load(b, backend="onnx")


def test_swapped_same_shape_model_is_refused(tmp_path):
    """Same layout, different weights: only the logit cross-check can notice."""
    a = export_bundle(write_steer_bundle(tmp_path / "a"), tmp_path / "ax").out_dir
    b_src = write_steer_bundle(tmp_path / "b")
    w = dict(np.load(b_src / "weights.npz"))
    w["pi.1.bias"] = w["pi.1.bias"] + np.linspace(0.0, 1.0, w["pi.1.bias"].size,
                                                   dtype=np.float32)
    np.savez(b_src / "weights.npz", **w)
    spec = json.loads((b_src / SPEC_FILE).read_text())
    spec["weights"]["sha256"] = sha256_file(b_src / "weights.npz")
    (b_src / SPEC_FILE).write_text(json.dumps(spec))
    b = export_bundle(b_src, tmp_path / "bx").out_dir
    shutil.copyfile(a / MODEL_FILE, b / MODEL_FILE)
    spec = json.loads((b / SPEC_FILE).read_text())
    spec["model"]["sha256"] = sha256_file(b / MODEL_FILE)
    (b / SPEC_FILE).write_text(json.dumps(spec))
    write_checksums(b, [MODEL_FILE, SPEC_FILE, "weights.npz"])
    with pytest.raises(PolicyBundleError, match="does not compute the same logits"):
        Policy.load(b, backend="onnx")


def test_spec_mismatch_still_refused_for_exported_bundle(tmp_path):
    src = write_steer_bundle(tmp_path / "b18", observation=ObservationSpec(num_beams=18))
    out = export_bundle(src, tmp_path / "x").out_dir
    with pytest.raises(PolicyBundleError, match="num_beams"):
        Policy.load(out, expect_observation=ObservationSpec(), expect_actions=PAPER_ACTIONS,
                    backend="onnx")


def test_onnx_backend_needs_an_exported_bundle():
    with pytest.raises(PolicyBundleError, match="uavnav export"):
        Policy.load(default_bundle_path(), backend="onnx")


def test_auto_backend_here_is_torch(exported_default):
    # this environment has torch: "auto" keeps the training install's library
    assert choose_backend("auto", exported_default) == ("torch", "auto: torch is installed")
    assert Policy.load(exported_default, backend="auto").backend == "torch"
    assert choose_backend("numpy", exported_default) == ("numpy", "requested")
    with pytest.raises(ValueError, match="unknown inference backend 'tensorrt'"):
        choose_backend("tensorrt", exported_default)


_AUTO_WITHOUT = """
import sys
for name in sys.argv[2].split(","):
    if name:
        sys.modules[name] = None  # as if not installed: import fails, find_spec is None
from autonomy.policy import Policy
p = Policy.load(sys.argv[1], backend="auto")
print(p.backend, "torch" in sys.modules and sys.modules["torch"] is not None)
"""


@pytest.mark.parametrize("blocked, bundle, expect", [
    ("torch", "exported", "onnx"),
    ("torch,onnxruntime", "exported", "numpy"),
    ("torch", "training", "numpy"),
])
def test_auto_backend_without_torch(exported_default, blocked, bundle, expect):
    path = exported_default if bundle == "exported" else default_bundle_path()
    r = subprocess.run([sys.executable, "-c", _AUTO_WITHOUT, str(path), blocked], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [expect, "False"]


def test_export_cli(tmp_path, capsys):
    out = tmp_path / "x"
    assert uavnav_main(["export", "default", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "same actions: True" in said and (out / CHECKSUM_FILE).is_file()
    assert uavnav_main(["export", "default", "--out", str(out)]) == 2
    assert "is not empty" in capsys.readouterr().err
    assert uavnav_main(["export", "default", "--out", str(out), "--force"]) == 0
    assert uavnav_main(["export", str(tmp_path / "nope"), "--out", str(tmp_path / "y")]) == 2
    assert "no spec.json" in capsys.readouterr().err
