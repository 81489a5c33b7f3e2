"""Atomic, validated checkpoints of a training run (``DIR/checkpoints/step-XXXXXXX.pt``), loaded with
``torch.load(weights_only=True)``; a corrupt newest one is skipped for the newest that loads."""
from __future__ import annotations

import pickle
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from learner.app.files import write_atomic

FORMAT = "phased-amp-checkpoint"
FORMAT_VERSION = 1
REQUIRED_KEYS = ("format", "format_version", "step", "env_steps", "policy_version", "ppo", "amp",
                 "obs_norm", "amp_norm", "balancer", "actors", "rng", "config")
#: An exported policy (``export_policy``): what evaluation and rendering read, none of the resume state.
POLICY_KIND = "policy"
POLICY_KEYS = ("format", "format_version", "kind", "step", "env_steps", "policy_version", "ppo", "amp",
               "obs_norm", "amp_norm", "config")
#: Run-folder files an export copies beside the policy, where the run has them.
EXPORTED_FILES = ("config.json", "motions.json", "metrics.jsonl", "summary.json", "eval.json", "curves.png")
_NAME = re.compile(r"^step-(\d{7,})\.pt$")
#: What :func:`learner.app.files.write_atomic` leaves behind when the writer is killed mid-save.
_PARTIAL = re.compile(r"^\.step-\d{7,}\.pt\.tmp-\d+$")
#: The files an export writes in its folder, and what a killed export leaves of them.
_EXPORTED_NAME = re.compile("|".join(rf"^{re.escape(n)}$|^\.{re.escape(n)}\.tmp-\d+$" for n in EXPORTED_FILES))
_EXPORT_WRITES = "export writes only into a new or empty folder, or over an earlier export; choose another --out"


class CheckpointError(RuntimeError):
    """A checkpoint is missing, truncated, corrupt or of another format; the message names the file."""


def checkpoint_dir(run_dir: Path) -> Path:
    return Path(run_dir) / "checkpoints"


def save_checkpoint(run_dir: Path, state: dict[str, Any], keep: int = 3) -> Path:
    """Write ``state`` atomically as ``checkpoints/step-<step>.pt``; keep the newest ``keep`` files."""
    state = {"format": FORMAT, "format_version": FORMAT_VERSION, **state}
    missing = [k for k in REQUIRED_KEYS if k not in state]
    if missing:
        raise CheckpointError(f"refusing to write a checkpoint without {missing}")
    folder = checkpoint_dir(run_dir)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"step-{int(state['step']):07d}.pt"
    write_atomic(path, lambda f: torch.save(state, f), check=load_checkpoint)  # read back before replacing
    for old in list_checkpoints(run_dir)[:-keep]:
        old.unlink(missing_ok=True)
    return path


def list_checkpoints(run_dir: Path) -> list[Path]:
    folder = checkpoint_dir(run_dir)
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found)]


def checkpoint_step(path: Path) -> int:
    """The learner steps done when ``path`` (a name :func:`list_checkpoints` returns) was saved."""
    m = _NAME.match(Path(path).name)
    if m is None:
        raise CheckpointError(f"{path}: not a checkpoint's name (step-NNNNNNN.pt)")
    return int(m.group(1))


def latest_checkpoint(run_dir: Path) -> Path:
    found = list_checkpoints(run_dir)
    if not found:
        raise CheckpointError(f"{checkpoint_dir(run_dir)}: no checkpoint to resume from")
    return found[-1]


def _warn(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def load_latest_checkpoint(run_dir: Path, policy_ok: bool = False,
                           warn: Callable[[str], None] = _warn) -> tuple[Path, dict[str, Any]]:
    """The newest checkpoint of ``run_dir`` that loads, and its state. Each newer one that does not
    load is skipped with a line to ``warn`` saying why; CheckpointError (the newest's reason) if none
    loads."""
    found = list_checkpoints(run_dir)
    if not found:
        raise CheckpointError(f"{checkpoint_dir(run_dir)}: no checkpoint to resume from")
    errors = []
    for path in reversed(found):
        try:
            state = load_checkpoint(path, policy_ok=policy_ok)
        except CheckpointError as exc:
            errors.append(exc)
            continue
        for skipped in errors:
            warn(f"skipping checkpoint {skipped}; using {path.name}")
        return path, state
    if len(errors) == 1:
        raise errors[0]
    raise CheckpointError(f"{errors[0]} (and none of the {len(errors) - 1} older checkpoints loads either)")


def remove_partial_checkpoints(run_dir: Path) -> list[Path]:
    """Delete the temporary files of saves that were killed midway (``.step-N.pt.tmp-PID``); the caller holds
    the run folder's lock (run_lock), so none of them is still being written. Returns what was removed."""
    folder = checkpoint_dir(run_dir)
    if not folder.is_dir():
        return []
    removed = [p for p in folder.iterdir() if _PARTIAL.match(p.name) and p.is_file()]
    for p in removed:
        p.unlink(missing_ok=True)
    return removed


def _load_failure(path: Path, exc: Exception) -> str:
    """The project's message for a file torch cannot load (torch's own text for a refused pickle advises
    ``weights_only=False``, which would run whatever code the file carries)."""
    text = str(exc)
    if isinstance(exc, pickle.UnpicklingError) and (found := re.search(r"unsupported GLOBAL (\S+)", text)):
        return (f"{path}: refused: the file holds a Python object ({found.group(1)}), not only tensors and "
                f"plain data; checkpoints are loaded without running code from them, so it is not loaded")
    first = text.strip().split(". ")[0].splitlines()[0] if text.strip() else ""
    if "weights_only" in first or "Weights only" in first:
        first = ""
    return f"{path}: corrupt or truncated checkpoint ({type(exc).__name__}{': ' + first[:200] if first else ''})"


def load_checkpoint(path: Path, policy_ok: bool = False) -> dict[str, Any]:
    """Load and check a training checkpoint (with ``policy_ok``, an exported policy too); any problem is a
    CheckpointError naming the file."""
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError as exc:
        raise CheckpointError(f"{path}: no such checkpoint") from exc
    except Exception as exc:  # torch raises many types for truncated / corrupt archives
        raise CheckpointError(_load_failure(path, exc)) from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a phased-amp checkpoint")
    if state.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {state.get('format_version')!r}, "
                              f"this phased-amp reads {FORMAT_VERSION}")
    if state.get("kind") == POLICY_KIND:
        if not policy_ok:
            raise CheckpointError(f"{path}: an exported policy, not a training checkpoint (it cannot be resumed)")
        required = POLICY_KEYS
    else:
        required = REQUIRED_KEYS
    missing = [k for k in required if k not in state]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {missing}")
    return state


def check_export_destination(out_dir: Path) -> None:
    """CheckpointError unless ``out_dir`` is missing, empty or an earlier export: only files an export
    writes, each checkpoint an exported policy. Export writes over nothing else."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        return
    found = list_checkpoints(out_dir)
    for path in found:
        name = path.relative_to(out_dir)
        try:
            kind = load_checkpoint(path, policy_ok=True).get("kind")
        except CheckpointError:
            raise CheckpointError(f"{out_dir} holds {name}, which is not an exported policy: "
                                  f"{_EXPORT_WRITES}") from None
        if kind != POLICY_KIND:
            raise CheckpointError(f"{out_dir} holds a training run ({name} is a training checkpoint): {_EXPORT_WRITES}")
    for entry in sorted(out_dir.iterdir()):
        if entry.name == "checkpoints" and entry.is_dir():
            stranger = next((p for p in sorted(entry.iterdir()) if p not in found and not _PARTIAL.match(p.name)), None)
        else:
            stranger = None if entry.is_file() and _EXPORTED_NAME.match(entry.name) else entry
        if stranger is not None:
            raise CheckpointError(f"{out_dir} holds {stranger.relative_to(out_dir)}, which export does not write: "
                                  f"{_EXPORT_WRITES}")


def export_policy(run_dir: Path, out_dir: Path) -> Path:
    """Write the latest checkpoint's policy, value function, discriminator and normalisers (no optimiser,
    replay, balancer or actor state) as ``out_dir/checkpoints/step-N.pt``, with the run's files beside
    it; ``phased-amp eval`` and ``render`` read the folder like a run. ``out_dir`` is new, empty, or an
    earlier export, which this one replaces (:func:`check_export_destination`). Returns the policy file."""
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    check_export_destination(out_dir)
    _, state = load_latest_checkpoint(run_dir, policy_ok=True)
    policy = {"format": FORMAT, "format_version": FORMAT_VERSION, "kind": POLICY_KIND,
              "step": state["step"], "env_steps": state["env_steps"], "policy_version": state["policy_version"],
              "ppo": {"actor_critic": state["ppo"]["actor_critic"]},
              "amp": {"discriminator": state["amp"]["discriminator"]},
              "obs_norm": state["obs_norm"], "amp_norm": state["amp_norm"], "config": state["config"]}
    folder = checkpoint_dir(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    for name in EXPORTED_FILES:
        if (run_dir / name).is_file():
            write_atomic(out_dir / name, (run_dir / name).read_bytes())
    path = folder / f"step-{int(state['step']):07d}.pt"
    write_atomic(path, lambda f: torch.save(policy, f), check=lambda p: load_checkpoint(p, policy_ok=True))
    for stale in [p for p in list_checkpoints(out_dir) if p != path]:  # an earlier export's policy
        stale.unlink(missing_ok=True)
    for name in EXPORTED_FILES:
        if not (run_dir / name).is_file():
            (out_dir / name).unlink(missing_ok=True)
    return path


def to_torch_tree(obj: Any) -> Any:
    """numpy arrays -> writable tensor copies, recursively, so a state loads with ``weights_only=True``."""
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.array(obj, order="C"))
    if isinstance(obj, dict):
        return {k: to_torch_tree(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_torch_tree(v) for v in obj)
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def to_numpy_tree(obj: Any) -> Any:
    """Inverse of :func:`to_torch_tree` (tensors -> numpy arrays, recursively)."""
    if isinstance(obj, torch.Tensor):
        return obj.numpy()
    if isinstance(obj, dict):
        return {k: to_numpy_tree(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_numpy_tree(v) for v in obj)
    return obj
