"""Policy bundles: weights + a JSON spec, loaded without unpickling, checked, inferred.

A bundle is a directory::

    spec.json      format, version, observation spec, action table, decision period,
                   lidar config, network layout, reward model, curriculum, training figures,
                   and the SHA-256 of the weights file
    weights.npz    the MLP's arrays (numpy ``.npz`` read with ``allow_pickle=False``)

The policy network is an MLP: ``logits = W_out . act(... act(W_1 x + b_1) ...) + b_out``;
the action is ``argmax(logits)`` (deterministic) or a sample from ``softmax(logits)``.
Inference runs on numpy (no torch needed) or torch; both give the same actions.

A bundle is refused with :class:`PolicyBundleError` naming the problem when its format is
unknown, its weights do not match their checksum or their declared shapes, or its
observation spec / action table / decision period differ from what the runtime expects.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from autonomy.actions import ActionTable
from autonomy.observation import ObservationSpec

BUNDLE_FORMAT = "uavnav.policy-bundle"
BUNDLE_VERSION = 1
SPEC_FILE = "spec.json"
WEIGHTS_FILE = "weights.npz"
_ACTIVATIONS = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0)}


class PolicyBundleError(ValueError):
    """A policy bundle cannot be used; the message says why and what to do."""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@dataclass(frozen=True)
class BundleSpec:
    """The parsed ``spec.json``; ``raw`` keeps every field (training figures etc.)."""

    observation: ObservationSpec
    actions: ActionTable
    decision_period_s: float
    hidden_sizes: tuple[int, ...]
    activation: str
    raw: dict[str, Any]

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
                actions=ActionTable.from_json(raw["actions"]),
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
    full["weights"] = {"file": WEIGHTS_FILE, "sha256": _sha256(path / WEIGHTS_FILE)}
    (path / SPEC_FILE).write_text(json.dumps(full, indent=2, sort_keys=True) + "\n")
    return path


class Policy:
    """A loaded bundle ready for inference. Use :meth:`load`."""

    def __init__(self, spec: BundleSpec, layers: list[tuple[np.ndarray, np.ndarray]],
                 path: Path | None = None, backend: str = "numpy") -> None:
        self.spec = spec
        self.layers = layers
        self.path = path
        self._act = _ACTIVATIONS[spec.activation]
        self.backend = backend
        self._torch = None
        if backend == "torch":
            self._torch = _torch_mlp(layers, spec.activation)
        elif backend != "numpy":
            raise PolicyBundleError(f"unknown inference backend {backend!r}: use numpy or torch")

    @classmethod
    def load(cls, path: str | Path, *, expect_observation: ObservationSpec | None = None,
             expect_actions: ActionTable | None = None,
             expect_decision_period_s: float | None = None, backend: str = "numpy") -> Policy:
        path = Path(path)
        spec_path = path / SPEC_FILE
        if not spec_path.is_file():
            raise PolicyBundleError(
                f"{path}: no {SPEC_FILE} here; a bundle is a directory written by `uavnav train`")
        try:
            raw = json.loads(spec_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise PolicyBundleError(f"{spec_path}: cannot read JSON: {exc}") from None
        spec = BundleSpec.from_json(raw, str(spec_path))
        weights = path / raw.get("weights", {}).get("file", WEIGHTS_FILE)
        if not weights.is_file():
            raise PolicyBundleError(f"{path}: weights file {weights.name} is missing")
        want = raw.get("weights", {}).get("sha256")
        if want and _sha256(weights) != want:
            raise PolicyBundleError(
                f"{weights}: checksum mismatch (file changed or truncated); re-copy the bundle")
        layers = _read_layers(weights, spec)
        _check_expectations(spec, expect_observation, expect_actions, expect_decision_period_s,
                            str(path))
        return cls(spec, layers, path, backend)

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
        else:
            h = x
            for w, b in self.layers[:-1]:
                h = self._act(h @ w.T + b)
            w, b = self.layers[-1]
            out = h @ w.T + b
        return out[0] if single else out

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


def _check_expectations(spec: BundleSpec, obs: ObservationSpec | None, actions: ActionTable | None,
                        period_s: float | None, where: str) -> None:
    if obs is not None:
        why = spec.observation.describe_mismatch(obs)
        if why:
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
