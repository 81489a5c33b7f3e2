"""Motion datasets: what ``--motion`` names (a shipped clip, a shipped dataset, a clip file or a dataset
TOML file) resolved to weighted clips, each optionally mirrored, and described for ``phased-amp motions``.

A dataset file is TOML; clip paths are relative to the file::

    description = "walks with turns"          # optional
    [[clip]]
    file = "long/humanoid3d_long_walk1.txt"   # a DeepMimic humanoid3d clip (any frame rate)
    weight = 1.0                               # optional, default 1; the share of reference starts
    mirror = false                             # optional: add its left-right mirror at the same weight

A clip is drawn with probability weight / sum of weights (per clip, whatever its length), as in the
motion dataset files of MimicKit and IsaacGymEnvs.
"""
from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from .clip import CLIP_NAMES, DATA_DIR, MotionClip, load_clip
from .errors import MotionError
from .model import load_model
from .rotations import heading_angle

#: The datasets shipped in data/ (``--motion locomotion``), each a TOML file there.
DATASET_NAMES = ("locomotion",)
SHIPPED_NAMES = CLIP_NAMES + DATASET_NAMES

_ENTRY_KEYS = {"file", "weight", "mirror"}
_TOP_KEYS = {"description", "clip"}


@dataclass(frozen=True)
class DatasetEntry:
    """One clip of a dataset, not yet loaded."""

    path: Path
    weight: float = 1.0
    mirror: bool = False


@dataclass(frozen=True)
class DatasetSpec:
    """A resolved ``--motion``: its name, the file it came from (None for a shipped clip name) and clips."""

    name: str
    source: Path | None
    description: str
    entries: tuple[DatasetEntry, ...]


def resolve_motion(ref: str | Path) -> DatasetSpec:
    """What a ``--motion`` value names, as a dataset: a shipped clip or dataset name, a ``.toml`` dataset
    file or a clip file (a one-clip dataset). Reads only the TOML; raises MotionError naming the problem."""
    text = str(ref)
    if text in CLIP_NAMES:
        return DatasetSpec(text, None, f"the shipped {text} clip",
                           (DatasetEntry(DATA_DIR / f"humanoid3d_{text}.txt"),))
    if text in DATASET_NAMES:
        return read_dataset(DATA_DIR / f"{text}.toml")
    path = Path(text)
    if path.suffix == ".toml":
        return read_dataset(path)
    if not path.is_file():
        raise MotionError(f"{text}: no such clip or dataset file (shipped: {', '.join(SHIPPED_NAMES)})")
    return DatasetSpec(path.stem, path, f"the clip file {path}", (DatasetEntry(path),))


def read_dataset(path: Path) -> DatasetSpec:
    """Parse and check a dataset TOML file (see the module docstring); the clips are not loaded."""
    path = Path(path)

    def fail(problem: str) -> MotionError:
        return MotionError(f"{path}: {problem}")

    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise fail(f"no such dataset file (shipped datasets: {', '.join(DATASET_NAMES)})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise fail(f"cannot read dataset file ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise fail(f"not valid TOML ({exc})") from None
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise fail(f"unknown key(s) {sorted(unknown)}; a dataset has 'description' and [[clip]] tables")
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise fail("'description' must be a string")
    tables = doc.get("clip")
    if not isinstance(tables, list) or not tables:
        raise fail("lists no clips: add at least one [[clip]] table with a 'file'")
    entries = []
    for i, table in enumerate(tables):
        where = f"clip {i + 1}"
        if not isinstance(table, dict):
            raise fail(f"{where}: expected a [[clip]] table")
        unknown = set(table) - _ENTRY_KEYS
        if unknown:
            raise fail(f"{where}: unknown key(s) {sorted(unknown)} (expected {sorted(_ENTRY_KEYS)})")
        file = table.get("file")
        if not isinstance(file, str) or not file:
            raise fail(f"{where}: 'file' must be a clip file path (relative to the dataset file)")
        weight = table.get("weight", 1.0)
        if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not math.isfinite(weight) \
                or weight < 0:
            raise fail(f"{where} ({file}): weight must be a finite number >= 0, got {weight!r}")
        mirror = table.get("mirror", False)
        if not isinstance(mirror, bool):
            raise fail(f"{where} ({file}): mirror must be true or false, got {mirror!r}")
        clip_path = (path.parent / file) if not Path(file).is_absolute() else Path(file)
        if not clip_path.is_file():
            raise fail(f"{where}: clip file {clip_path} does not exist")
        entries.append(DatasetEntry(clip_path, float(weight), mirror))
    if sum(e.weight for e in entries) <= 0:
        raise fail("every clip has weight 0: at least one weight must be positive")
    return DatasetSpec(path.stem, path, description, tuple(entries))


@dataclass(frozen=True)
class LoadedDataset:
    """A dataset's clips loaded for one model, in file order, with their weights and mirror flags."""

    spec: DatasetSpec
    clips: tuple[MotionClip, ...]
    weights: tuple[float, ...]
    mirror: tuple[bool, ...]


def load_dataset(ref: str | Path, model: mujoco.MjModel | None = None) -> LoadedDataset:
    """:func:`resolve_motion` plus every clip loaded and checked against ``model``; a clip that fails
    raises MotionError naming the dataset and the clip file."""
    spec = resolve_motion(ref)
    model = load_model() if model is None else model
    from_file = spec.source is not None and spec.source.suffix == ".toml"
    clips = []
    for entry in spec.entries:
        try:  # a shipped clip (no source) by its name, so that it keeps that name
            clips.append(load_clip(entry.path if spec.source is not None else spec.name, model))
        except MotionError as exc:
            raise MotionError(f"{spec.source}: {exc}" if from_file else str(exc)) from None
    return LoadedDataset(spec, tuple(clips), tuple(e.weight for e in spec.entries),
                         tuple(e.mirror for e in spec.entries))


def load_motions(refs, model: mujoco.MjModel | None = None) -> LoadedDataset:
    """Several ``--motion`` values as one dataset: their clips concatenated, each keeping its weight."""
    model = load_model() if model is None else model
    parts = [load_dataset(r, model) for r in refs]
    if not parts:
        raise MotionError("no motions given")
    if len(parts) == 1:
        return parts[0]
    spec = DatasetSpec("+".join(p.spec.name for p in parts), None, "several motions",
                       tuple(e for p in parts for e in p.spec.entries))
    return LoadedDataset(spec, tuple(c for p in parts for c in p.clips),
                         tuple(w for p in parts for w in p.weights), tuple(m for p in parts for m in p.mirror))


def heading_range_deg(clip: MotionClip) -> float:
    """How far the root heading turns over the clip: max - min of the unwrapped heading, in degrees."""
    heading = np.unwrap(heading_angle(clip.qpos[:, 3:7]))
    return float(np.degrees(heading.max() - heading.min()))


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def describe(dataset: LoadedDataset) -> list[dict]:
    """One row per clip: file, sha256, weight (as given, and its share of reference starts with its mirror
    if it has one), mirror, fps, frames, duration (s),
    path speed (m/s), heading range (degrees), loop; what ``phased-amp motions`` prints and a run saves."""
    total = sum(w * (1 + m) for w, m in zip(dataset.weights, dataset.mirror))
    rows = []
    for entry, clip, weight, mirror in zip(dataset.spec.entries, dataset.clips, dataset.weights, dataset.mirror):
        rows.append({"clip": clip.name, "file": str(entry.path), "sha256": file_sha256(entry.path),
                     "weight": weight, "share": weight * (1 + mirror) / total, "mirror": mirror, "fps": clip.fps,
                     "frames": clip.num_frames, "duration": clip.duration, "speed": clip.speed,
                     "heading_range_deg": heading_range_deg(clip), "loop": clip.loop})
    return rows
