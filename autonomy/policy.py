"""Policy bundles: weights + a JSON spec, loaded without unpickling, checked, inferred.

A bundle is a directory::

    spec.json      format, version, observation spec, action table, decision period,
                   lidar config, network layout, reward model, curriculum, training figures,
                   and the SHA-256 of the weights file
    weights.npz    the MLP's arrays (numpy ``.npz`` read with ``allow_pickle=False``)

An *exported* bundle (``uavnav export``, for a companion computer) adds::

    model.onnx     the same MLP as an ONNX graph: input "observation" float32
                   (batch, obs_size), output "logits" float32 (batch, num_actions);
                   recorded in spec.json under "model" with its SHA-256
    SHA256SUMS     ``sha256sum`` format (``<hex>  <name>``) over every other file; checked
                   by ``sha256sum -c SHA256SUMS`` on the companion and by :meth:`Policy.load`

The policy network is an MLP: ``logits = W_out . act(... act(W_1 x + b_1) ...) + b_out``;
the action is ``argmax(logits)`` (deterministic) or a sample from ``softmax(logits)``.
Inference runs on numpy (no torch needed), torch, or onnxruntime (exported bundles); all
give the same actions. :func:`choose_backend` says which one ``"auto"`` means.

A bundle is refused with :class:`PolicyBundleError` naming the problem when its format is
unknown, a file does not match its checksum (SHA256SUMS or the spec's), its weights do not
match their declared shapes, its ONNX model does not have the spec's input/output shapes or
does not compute the same logits as its weights, or its observation spec / action table /
decision period differ from what the runtime expects.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from autonomy.actions import ActionSpace, action_space_from_json
from autonomy.observation import ObservationSpec

BUNDLE_FORMAT = "uavnav.policy-bundle"
BUNDLE_VERSION = 1
SPEC_FILE = "spec.json"
WEIGHTS_FILE = "weights.npz"
MODEL_FILE = "model.onnx"
CHECKSUM_FILE = "SHA256SUMS"
ONNX_INPUT = "observation"
# the observations the runtime builds (autonomy.runtime): the study's (version 1) and, for a
# multicopter's local controller, with the body-frame velocity (version 2); 36 beams, 10 m
RUNTIME_OBSERVATIONS = (ObservationSpec(), ObservationSpec(version=2))
ONNX_OUTPUT = "logits"
INFERENCE_BACKENDS = ("auto", "onnx", "torch", "numpy")
ONNX_MATCH_TOL = 1e-4
"""Largest |logit difference| between model.onnx and weights.npz (relative to the logit
scale, at least 1) accepted at load; float32 ONNX vs numpy differ by ~1e-6."""
_ACTIVATIONS = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0)}


class PolicyBundleError(ValueError):
    """A policy bundle cannot be used; the message says why and what to do."""


def sha256_file(path: Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


_SUM_LINE = re.compile(r"^([0-9a-f]{64}) [ *]([^/\\]+)$")


def write_checksums(path: str | Path, names: list[str]) -> Path:
    """Write ``SHA256SUMS`` in ``path`` for the files ``names`` (sorted, ``sha256sum``
    text format, so ``sha256sum -c SHA256SUMS`` verifies them too)."""
    path = Path(path)
    lines = [f"{sha256_file(path / n)}  {n}\n" for n in sorted(names)]
    out = path / CHECKSUM_FILE
    out.write_text("".join(lines))
    return out


def verify_checksums(path: str | Path) -> dict[str, str]:
    """Check every file listed in ``path/SHA256SUMS``; return {name: sha256}.

    Raises :class:`PolicyBundleError` when the file is malformed, lists nothing, or a listed
    file is missing or differs."""
    path = Path(path)
    sums_path = path / CHECKSUM_FILE
    try:
        text = sums_path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise PolicyBundleError(f"{sums_path}: cannot read: {exc}") from None
    sums: dict[str, str] = {}
    for i, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        m = _SUM_LINE.match(line)
        if m is None:
            raise PolicyBundleError(
                f"{sums_path}:{i}: not a '<sha256>  <file name>' line: {line[:80]!r}; "
                "re-export the bundle with `uavnav export`")
        sums[m.group(2)] = m.group(1)
    if not sums:
        raise PolicyBundleError(f"{sums_path}: lists no files; re-export the bundle")
    for name, want in sums.items():
        f = path / name
        if not f.is_file():
            raise PolicyBundleError(
                f"{path}: {name} is listed in {CHECKSUM_FILE} but missing; re-copy the "
                "whole exported directory")
        if sha256_file(f) != want:
            raise PolicyBundleError(
                f"{f}: checksum mismatch with {CHECKSUM_FILE} (file changed or truncated "
                "in transfer); re-copy the exported directory")
    return sums


def backend_available(backend: str) -> bool:
    """Whether the Python package an inference backend needs is installed (not imported)."""
    if backend == "numpy":
        return True
    module = {"torch": "torch", "onnx": "onnxruntime"}.get(backend)
    if module is None:
        raise ValueError(f"unknown inference backend {backend!r}: use one of "
                         f"{', '.join(INFERENCE_BACKENDS)}")
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a broken or deliberately blocked install
        return False


def choose_backend(requested: str, bundle: str | Path) -> tuple[str, str]:
    """Resolve ``requested`` (one of :data:`INFERENCE_BACKENDS`) for ``bundle``.

    Returns (backend, reason). ``"auto"`` means: torch when torch is installed (the
    training install); otherwise onnx when the bundle has ``model.onnx`` and onnxruntime
    is installed (the companion install); otherwise numpy, which needs nothing more. All
    three give the same actions; the rule only decides which library does the arithmetic.
    An explicit backend is returned as is (:meth:`Policy.load` refuses it if unusable).
    """
    if requested not in INFERENCE_BACKENDS:
        raise ValueError(f"unknown inference backend {requested!r}: use one of "
                         f"{', '.join(INFERENCE_BACKENDS)}")
    if requested != "auto":
        return requested, "requested"
    if backend_available("torch"):
        return "torch", "auto: torch is installed"
    has_model = (Path(bundle) / MODEL_FILE).is_file()
    if has_model and backend_available("onnx"):
        return "onnx", "auto: torch is not installed; the bundle has model.onnx"
    if has_model:
        return "numpy", "auto: neither torch nor onnxruntime is installed"
    return "numpy", "auto: torch is not installed and the bundle has no model.onnx"


@dataclass(frozen=True)
class BundleSpec:
    """The parsed ``spec.json``; ``raw`` keeps every field (training figures etc.)."""

    observation: ObservationSpec
    actions: ActionSpace
    decision_period_s: float
    hidden_sizes: tuple[int, ...]
    activation: str
    raw: dict[str, Any]

    @property
    def lidar_rays_per_beam(self) -> int:
        """Rays per beam of the lidar the bundle was trained with (1 when the spec predates
        the field): the simulated sensor a fast evaluation gives it."""
        return int((self.raw.get("lidar") or {}).get("rays_per_beam", 1))

    @property
    def shield_in_training(self) -> bool:
        """True when the policy was trained with the braking shield in the loop (a stage of
        its curriculum flew it): it learned to lean on the shield and is flown and evaluated
        with it (``uavnav eval``'s default ``--shield`` follows this)."""
        stages = (self.raw.get("curriculum") or {}).get("stages") or []
        return any(bool(s.get("shield", False)) for s in stages if isinstance(s, dict))

    @classmethod
    def from_json(cls, raw: dict[str, Any], source: str = "spec.json") -> BundleSpec:
        if raw.get("format") != BUNDLE_FORMAT:
            raise PolicyBundleError(
                f"{source}: format is {raw.get('format')!r}, expected {BUNDLE_FORMAT!r}: this "
                "is not a uavnav policy bundle")
        if raw.get("version") != BUNDLE_VERSION:
            raise PolicyBundleError(
                f"{source}: bundle version {raw.get('version')!r} is not supported by this "
                f"runtime (supports {BUNDLE_VERSION}); re-export the bundle or upgrade uavnav")
        try:
            net = raw["network"]
            return cls(
                observation=ObservationSpec.from_json(raw["observation"]),
                actions=action_space_from_json(raw["actions"]),
                decision_period_s=float(raw["decision_period_s"]),
                hidden_sizes=tuple(int(h) for h in net["hidden_sizes"]),
                activation=str(net["activation"]),
                raw=raw,
            )
        except KeyError as exc:
            raise PolicyBundleError(f"{source}: missing field {exc}") from None
        except (TypeError, ValueError) as exc:
            raise PolicyBundleError(f"{source}: {exc}") from None


def save_bundle(path: str | Path, spec: dict[str, Any], layers: list[tuple[np.ndarray, np.ndarray]],
                value_layers: list[tuple[np.ndarray, np.ndarray]] | None = None) -> Path:
    """Write a bundle. ``layers``: the policy MLP's (weight (out, in), bias (out,)) pairs,
    hidden layers first, the logits layer last. ``spec`` must hold the fields of
    :class:`BundleSpec`; format, version, network and checksum are filled in here."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {}
    for i, (w, b) in enumerate(layers):
        arrays[f"pi.{i}.weight"] = np.asarray(w, dtype=np.float32)
        arrays[f"pi.{i}.bias"] = np.asarray(b, dtype=np.float32)
    for i, (w, b) in enumerate(value_layers or []):
        arrays[f"vf.{i}.weight"] = np.asarray(w, dtype=np.float32)
        arrays[f"vf.{i}.bias"] = np.asarray(b, dtype=np.float32)
    np.savez(path / WEIGHTS_FILE, **arrays)
    full = dict(spec)
    full["format"] = BUNDLE_FORMAT
    full["version"] = BUNDLE_VERSION
    full.setdefault("network", {})
    full["network"] = {**full["network"], "kind": "mlp",
                       "hidden_sizes": [int(w.shape[0]) for w, _ in layers[:-1]],
                       "num_layers": len(layers)}
    full["weights"] = {"file": WEIGHTS_FILE, "sha256": sha256_file(path / WEIGHTS_FILE)}
    (path / SPEC_FILE).write_text(json.dumps(full, indent=2, sort_keys=True) + "\n")
    return path


class Policy:
    """A loaded bundle ready for inference. Use :meth:`load`."""

    def __init__(self, spec: BundleSpec, layers: list[tuple[np.ndarray, np.ndarray]],
                 path: Path | None = None, backend: str = "numpy",
                 onnx_model: Path | None = None) -> None:
        self.spec = spec
        self.layers = layers
        self.path = path
        self._act = _ACTIVATIONS[spec.activation]
        self.backend = backend
        self._torch = None
        self._onnx = None
        if backend == "torch":
            self._torch = _torch_mlp(layers, spec.activation)
        elif backend == "onnx":
            if onnx_model is None:
                raise PolicyBundleError(
                    f"{path}: inference backend 'onnx' needs {MODEL_FILE}; export the bundle "
                    "with `uavnav export BUNDLE --out DIR` and load DIR")
            self._onnx = _onnx_session(onnx_model, spec)
            self._check_onnx_matches_weights(onnx_model)
        elif backend != "numpy":
            raise PolicyBundleError(
                f"unknown inference backend {backend!r}: use onnx, torch or numpy")
        # One inference now, so the first decision in flight does not pay for lazy
        # initialisation inside torch / onnxruntime (several ms).
        self.logits(np.zeros(spec.observation.size(), dtype=np.float32))

    @classmethod
    def load(cls, path: str | Path, *,
             expect_observation: ObservationSpec | tuple[ObservationSpec, ...] | None = None,
             expect_actions: ActionSpace | None = None,
             expect_decision_period_s: float | None = None, backend: str = "numpy") -> Policy:
        """Load and check a bundle; ``backend``: "numpy", "torch", "onnx" or "auto"
        (:func:`choose_backend`). File and spec checks run before any inference library is
        imported; an ONNX model is then checked against the spec and against the weights.
        ``expect_observation``: the spec the caller builds, or several it can build (the
        runtime: :data:`RUNTIME_OBSERVATIONS`); the bundle's must match one.

        With a ``SHA256SUMS`` file every file it lists is verified first; an exported bundle
        (spec with a "model" entry) without one is refused."""
        path = Path(path)
        spec_path = path / SPEC_FILE
        if not spec_path.is_file():
            raise PolicyBundleError(
                f"{path}: no {SPEC_FILE} here; a bundle is a directory written by `uavnav train`"
                " or `uavnav export`")
        sums = verify_checksums(path) if (path / CHECKSUM_FILE).exists() else None
        try:
            raw = json.loads(spec_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise PolicyBundleError(f"{spec_path}: cannot read JSON: {exc}") from None
        spec = BundleSpec.from_json(raw, str(spec_path))
        weights = path / raw.get("weights", {}).get("file", WEIGHTS_FILE)
        if not weights.is_file():
            raise PolicyBundleError(f"{path}: weights file {weights.name} is missing")
        want = raw.get("weights", {}).get("sha256")
        if want and sha256_file(weights) != want:
            raise PolicyBundleError(
                f"{weights}: checksum mismatch (file changed or truncated); re-copy the bundle")
        onnx_model = _model_file(path, raw, sums)
        layers = _read_layers(weights, spec)
        _check_expectations(spec, expect_observation, expect_actions, expect_decision_period_s,
                            str(path))
        if backend == "auto":
            backend, _ = choose_backend(backend, path)
        return cls(spec, layers, path, backend, onnx_model)

    def logits(self, obs: np.ndarray) -> np.ndarray:
        """Action logits (N, num_actions) for observations (N, obs_size) or (obs_size,)."""
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        if single:
            x = x[None, :]
        size = self.spec.observation.size()
        if x.ndim != 2 or x.shape[1] != size:
            raise ValueError(f"observation must have {size} columns, got shape {np.shape(obs)}")
        if not np.isfinite(x).all():
            raise ValueError("observation contains NaN/inf; refusing to infer an action")
        if self._torch is not None:
            import torch

            with torch.no_grad():
                out = self._torch(torch.from_numpy(x)).numpy()
        elif self._onnx is not None:
            out = self._onnx.run([ONNX_OUTPUT], {ONNX_INPUT: x})[0]
        else:
            out = self._numpy_logits(x)
        return out[0] if single else out

    def _numpy_logits(self, x: np.ndarray) -> np.ndarray:
        h = x
        for w, b in self.layers[:-1]:
            h = self._act(h @ w.T + b)
        w, b = self.layers[-1]
        return h @ w.T + b

    def _check_onnx_matches_weights(self, model: Path) -> None:
        """Refuse a model.onnx that does not compute the weights' logits (a model file
        from another policy next to this spec, or a broken export)."""
        probe = probe_observations(self.spec.observation, 256, seed=0)
        ref = self._numpy_logits(probe)
        try:
            got = self._onnx.run([ONNX_OUTPUT], {ONNX_INPUT: probe})[0]
        except Exception as exc:  # onnxruntime's own exception types
            raise PolicyBundleError(
                f"{model}: cannot run a batch of observations: {exc}; re-export the bundle"
            ) from None
        diff = float(np.max(np.abs(got - ref)))
        scale = max(1.0, float(np.max(np.abs(ref))))
        if not diff <= ONNX_MATCH_TOL * scale:
            raise PolicyBundleError(
                f"{model}: does not compute the same logits as {WEIGHTS_FILE} (max difference "
                f"{diff:.3g}); the two files come from different policies: re-export the bundle")

    def act(self, obs: np.ndarray, *, deterministic: bool = True,
            rng: np.random.Generator | None = None) -> np.ndarray | int:
        """Action index per observation (argmax, or a sample with ``deterministic=False``)."""
        z = self.logits(obs)
        if deterministic:
            a = np.argmax(z, axis=-1)
        else:
            rng = rng or np.random.default_rng()
            p = np.exp(z - z.max(axis=-1, keepdims=True))
            p /= p.sum(axis=-1, keepdims=True)
            u = rng.random(p.shape[:-1] + (1,))
            a = (p.cumsum(axis=-1) < u).sum(axis=-1)
        return int(a) if np.ndim(a) == 0 else a


def probe_observations(spec: ObservationSpec, count: int, seed: int = 0) -> np.ndarray:
    """``count`` seeded random observations (float32) spread over the spec's box
    [low, high] (heading in [-1, 1], distance in [0, clip], beams in [0, 1])."""
    rng = np.random.default_rng(seed)
    lo, hi = spec.low(), spec.high()
    return (lo + (hi - lo) * rng.random((count, spec.size()))).astype(np.float32)


def _model_file(path: Path, raw: dict[str, Any], sums: dict[str, str] | None) -> Path | None:
    """The exported model's path, checked against the spec's "model" entry, or None."""
    entry = raw.get("model")
    if entry is None:
        return None
    if not isinstance(entry, dict) or entry.get("format") != "onnx":
        raise PolicyBundleError(f"{path / SPEC_FILE}: \"model\" must describe an ONNX file "
                                f"(format \"onnx\"), got {entry!r}")
    if sums is None:
        raise PolicyBundleError(
            f"{path}: exported bundle without {CHECKSUM_FILE}; refusing to fly files that "
            "cannot be verified: re-copy the whole directory written by `uavnav export`")
    name = str(entry.get("file", MODEL_FILE))
    if name not in sums or SPEC_FILE not in sums:
        raise PolicyBundleError(
            f"{path / CHECKSUM_FILE}: must list {SPEC_FILE} and {name}; re-export the bundle")
    model = path / name
    if entry.get("sha256") != sums[name]:
        raise PolicyBundleError(
            f"{model}: its SHA-256 differs from the one in {SPEC_FILE}; re-export the bundle")
    return model


def _onnx_session(model: Path, spec: BundleSpec):
    """An onnxruntime CPU session (one thread: a small MLP gains nothing from a pool, and
    idle pool threads spin) after checking the model's input/output against the spec."""
    try:
        import onnxruntime as ort
    except ImportError:
        raise PolicyBundleError(
            "inference backend 'onnx' needs onnxruntime, which is not installed: "
            "pip install 'uavnav[companion]' (or choose --inference numpy)") from None
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    try:
        session = ort.InferenceSession(str(model), sess_options=opts,
                                       providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own Exception subclasses
        raise PolicyBundleError(f"{model}: onnxruntime cannot load it: {exc}") from None
    ins, outs = session.get_inputs(), session.get_outputs()
    want_in, want_out = spec.observation.size(), spec.actions.num_actions
    if [i.name for i in ins] != [ONNX_INPUT] or [o.name for o in outs] != [ONNX_OUTPUT]:
        raise PolicyBundleError(
            f"{model}: expected one input {ONNX_INPUT!r} and one output {ONNX_OUTPUT!r}, got "
            f"inputs {[i.name for i in ins]} and outputs {[o.name for o in outs]}")
    for what, arg, size in (("input", ins[0], want_in), ("output", outs[0], want_out)):
        shape = list(arg.shape)
        if arg.type != "tensor(float)" or len(shape) != 2 or shape[1] != size:
            raise PolicyBundleError(
                f"{model}: {what} {arg.name!r} is {arg.type} {shape}, the spec needs "
                f"tensor(float) [batch, {size}]")
    return session


def _read_layers(weights: Path, spec: BundleSpec) -> list[tuple[np.ndarray, np.ndarray]]:
    try:
        with np.load(weights, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise PolicyBundleError(f"{weights}: not a readable weights file: {exc}") from None
    n = len(spec.hidden_sizes) + 1
    layers = []
    fan_in = spec.observation.size()
    sizes = list(spec.hidden_sizes) + [spec.actions.num_actions]
    for i in range(n):
        try:
            w, b = arrays[f"pi.{i}.weight"], arrays[f"pi.{i}.bias"]
        except KeyError:
            raise PolicyBundleError(f"{weights}: layer pi.{i} missing") from None
        if w.shape != (sizes[i], fan_in) or b.shape != (sizes[i],):
            raise PolicyBundleError(
                f"{weights}: layer pi.{i} has shape {w.shape}, expected {(sizes[i], fan_in)} "
                "from the spec (observation size, hidden sizes, action count)")
        layers.append((w.astype(np.float32), b.astype(np.float32)))
        fan_in = sizes[i]
    if spec.activation not in _ACTIVATIONS:
        raise PolicyBundleError(f"unknown activation {spec.activation!r}")
    return layers


def _check_expectations(spec: BundleSpec,
                        obs: ObservationSpec | tuple[ObservationSpec, ...] | None,
                        actions: ActionSpace | None, period_s: float | None, where: str) -> None:
    if obs is not None:
        options = obs if isinstance(obs, tuple) else (obs,)
        whys = [o.describe_mismatch(spec.observation) for o in options]
        if all(whys):
            # name the mismatch against the option of the bundle's own version, if any
            same = [w for o, w in zip(options, whys, strict=True)
                    if o.version == spec.observation.version]
            why = (same or whys)[0]
            raise PolicyBundleError(f"{where}: observation spec does not match the runtime: {why}")
    if actions is not None:
        why = spec.actions.describe_mismatch(actions)
        if why:
            raise PolicyBundleError(f"{where}: action table does not match the runtime: {why}")
    if period_s is not None and abs(spec.decision_period_s - period_s) > 1e-9:
        raise PolicyBundleError(
            f"{where}: trained with a decision period of {spec.decision_period_s} s, the runtime "
            f"is set to {period_s} s; use the bundle's period")


def _torch_mlp(layers, activation: str):
    import torch
    from torch import nn

    mods: list[nn.Module] = []
    for i, (w, b) in enumerate(layers):
        lin = nn.Linear(w.shape[1], w.shape[0])
        with torch.no_grad():
            lin.weight.copy_(torch.from_numpy(w))
            lin.bias.copy_(torch.from_numpy(b))
        mods.append(lin)
        if i < len(layers) - 1:
            mods.append(nn.Tanh() if activation == "tanh" else nn.ReLU())
    return nn.Sequential(*mods).eval()
