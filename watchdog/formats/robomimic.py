"""robomimic-style HDF5 files, read and write.

Layout written (robomimic's conventions plus this project's fields, so round trips are exact)::

    data/                        attrs: total (frames), env_args (JSON), task, entity_names (JSON),
                                        watchdog_schema="robot-watchdog/robomimic", watchdog_schema_version
      demo_<i>/                  attrs: num_samples, model_file (MJCF XML or ""), episode_id, task,
                                        split, failure, benign (JSON), onset_step (-1 = None),
                                        seed (JSON), fps, image_size (H, W), entity_classes, meta (JSON),
                                        has_actions, has_world_positions
        actions    (T, A) float64    (T, 0) when the episode has no actions
        states     (T, 3C) float64   world positions flattened (replay in the sim); (T, 0) if none
        rewards    (T,) float64      zeros
        dones      (T,) int64        1 at the last step
        labels     (T,) int8         0/1 failure step labels
        obs/tracks        (T, 2C) float64  pixel centroids x0, y0, x1, y1, ...
        obs/tracks_valid  (T, C)  bool
        obs/proprio       (T, P)  float64  (if the episode has proprioception)
        obs/object        (T, 3C) float64  world positions again, robomimic's low-dim object key
    mask/<split>                 demo names of each split (train, calib, test; "valid" = calib)

Foreign robomimic files (robosuite demos) have no tracks: they go through the perception hook
(:mod:`watchdog.formats.tracks`), which raises NotAvailableError until perception exists.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from watchdog.core.episode import NOMINAL, Episode, EpisodeError, forward_fill
from watchdog.core.errors import DatasetError
from watchdog.formats._common import (
    SPLITS,
    Pending,
    canonical_split,
    failure_name,
    json_default,
    labels_from_steps,
    onset_labels,
)
from watchdog.formats.tracks import TrackRequest, tracks_from_perception
from watchdog.io.atomic import atomic_path

SCHEMA = "robot-watchdog/robomimic"
SCHEMA_VERSION = 1
_PROPRIO_KEYS = ("robot0_joint_pos", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
_MODEL_KEYS = ("model_xml", "model_file", "mjcf", "xml")


def is_robomimic_file(path: Path) -> bool:
    p = Path(path)
    if not p.is_file():
        return False
    try:
        with h5py.File(p, "r") as f:
            return isinstance(f.get("data"), h5py.Group)
    except OSError:
        return False


def _demo_key(name: str) -> int | None:
    m = re.fullmatch(r"demo_(\d+)", name)
    return int(m[1]) if m else None


def _str(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def _json_attr(attrs: Any, key: str, default: Any, where: object) -> Any:
    if key not in attrs:
        return default
    try:
        return json.loads(_str(attrs[key]))
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{where}: attribute {key!r} is not valid JSON ({exc.msg})") from None


def _masks(f: h5py.File) -> dict[str, str]:
    """demo name -> canonical split from ``mask/<split>`` (first canonical mask wins)."""
    out: dict[str, str] = {}
    m = f.get("mask")
    if not isinstance(m, h5py.Group):
        return out
    for name in sorted(m.keys(), key=lambda n: (canonical_split(n) is None, n != "calib", n)):
        s = canonical_split(name)
        if s is None:
            continue
        for demo in np.asarray(m[name][()]).reshape(-1):
            out.setdefault(_str(demo), s)
    return out


def scan(path: Path, *, task: str | None = None) -> list[Pending]:
    """Every demo of a robomimic file as a :class:`Pending` (read eagerly; the file is closed)."""
    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise DatasetError(f"{path}: truncated or not an HDF5 file ({exc})") from None
    with f:
        data = f.get("data")
        if not isinstance(data, h5py.Group):
            raise DatasetError(f"{path}: no 'data' group; not a robomimic file")
        ours = _str(data.attrs.get("watchdog_schema", "")) == SCHEMA
        if ours and int(data.attrs.get("watchdog_schema_version", -1)) != SCHEMA_VERSION:
            raise DatasetError(
                f"{path}: watchdog_schema_version {data.attrs.get('watchdog_schema_version')} "
                f"is not supported (expected {SCHEMA_VERSION})"
            )
        env_args = _json_attr(data.attrs, "env_args", {}, path)
        names_attr = _json_attr(data.attrs, "entity_names", None, path)
        file_task = _str(data.attrs["task"]) if "task" in data.attrs else None
        masks = _masks(f)
        has_calib = "calib" in masks.values()
        demos = sorted(
            (k for k in data if _demo_key(k) is not None), key=lambda k: _demo_key(k) or 0
        )
        if not demos:
            raise DatasetError(f"{path}: 'data' holds no demo_<i> groups")
        out: list[Pending] = []
        for name in demos:
            ep_fields = _read_demo(path, data[name], name, ours, env_args, names_attr, file_task)
            if task is not None and ep_fields["task"] != task:
                continue
            split = canonical_split(ep_fields.pop("split", None)) or masks.get(name)
            pool = None
            if split == "train" and not has_calib and not ours:
                split, pool = None, "train"
            onset = ep_fields["onset_step"]

            def build(
                fields: dict[str, Any] = ep_fields, where: str = f"{path}: {name}"
            ) -> Episode:
                return _build(fields, where)

            out.append(Pending(ep_fields["episode_id"], onset is not None, build, split, pool))
    if not out:
        raise DatasetError(f"{path}: no demos" + (f" of task {task!r}" if task else ""))
    return out


def _read_demo(
    path: Path,
    g: h5py.Group,
    name: str,
    ours: bool,
    env_args: Mapping[str, Any],
    names_attr: Any,
    file_task: str | None,
) -> dict[str, Any]:
    where = f"{path}: {name}"
    a = g.attrs
    obs = g.get("obs")
    obs = obs if isinstance(obs, h5py.Group) else {}
    if "actions" not in g:
        raise DatasetError(f"{where}: missing dataset 'actions'")
    actions = np.asarray(g["actions"][()], dtype=np.float64)
    T = int(a.get("num_samples", actions.shape[0]))
    if actions.shape[0] != T:
        raise DatasetError(f"{where}: 'actions' has {actions.shape[0]} steps, num_samples is {T}")
    task = (
        _str(a["task"]) if "task" in a else file_task or str(env_args.get("env_name") or path.stem)
    )
    fields: dict[str, Any] = {
        "T": T,
        "task": task,
        "episode_id": _str(a["episode_id"]) if "episode_id" in a else f"{path.stem}/{name}",
        "split": _str(a["split"]) if "split" in a else None,
    }
    # labels
    if "labels" in g:
        raw = np.asarray(g["labels"][()])
        if raw.shape[0] != T:
            raise DatasetError(f"{where}: 'labels' has {raw.shape[0]} steps, the demo has {T}")
        labels, onset, _changed = labels_from_steps(raw.reshape(-1), where)
        failure = (
            failure_name(_str(a.get("failure", "")), "anomaly") if onset is not None else NOMINAL
        )
    elif "onset_step" in a and int(a["onset_step"]) >= 0:
        onset = int(a["onset_step"])
        labels, failure = (
            onset_labels(T, onset),
            failure_name(_str(a.get("failure", "")), "failure"),
        )
    elif "success" in a and not bool(a["success"]):
        onset, labels, failure = 0, onset_labels(T, 0), "failure"
    else:
        onset, labels, failure = None, onset_labels(T, None), NOMINAL
    fields.update(labels=labels, onset_step=onset, failure=failure)
    # tracks
    if "tracks" in obs:
        flat = np.asarray(obs["tracks"][()], dtype=np.float64).reshape(T, -1)
        C = flat.shape[1] // 2
        if not isinstance(names_attr, list) or len(names_attr) != C:
            raise DatasetError(
                f"{path}: 'data' attribute entity_names must list the {C} entities of obs/tracks"
            )
        pos = flat.reshape(T, C, 2)
        valid = (
            np.asarray(obs["tracks_valid"][()], dtype=bool).reshape(T, C)
            if "tracks_valid" in obs
            else np.ones((T, C), bool)
        ) & np.isfinite(pos).all(-1)
        fields.update(
            entity_names=tuple(names_attr), positions=pos, valid=valid, tracks_source="columns"
        )
    else:
        fields["tracks_request"] = dict(
            dataset=path, episode_index=_demo_key(name) or 0, extra={"demo": name}
        )
    fields["actions"] = actions if (not ours or bool(a.get("has_actions", True))) else None
    if fields["actions"] is not None and fields["actions"].ndim == 1:
        fields["actions"] = fields["actions"].reshape(T, -1)
    if "proprio" in obs:
        fields["proprio"] = np.asarray(obs["proprio"][()], dtype=np.float64).reshape(T, -1)
    elif not ours and any(k in obs for k in _PROPRIO_KEYS):
        fields["proprio"] = np.concatenate(
            [
                np.asarray(obs[k][()], dtype=np.float64).reshape(T, -1)
                for k in _PROPRIO_KEYS
                if k in obs
            ],
            1,
        )
    if ours and bool(a.get("has_world_positions", False)):
        fields["world_positions"] = np.asarray(g["states"][()], dtype=np.float64)
    fields["fps"] = float(
        a.get("fps", (env_args.get("env_kwargs") or {}).get("control_freq", 20.0))
    )
    if "image_size" in a:
        fields["image_size"] = tuple(int(v) for v in np.asarray(a["image_size"]).reshape(-1))
    else:
        img = next((k for k in obs if k.endswith("_image") and obs[k].ndim == 4), None)
        fields["image_size"] = tuple(obs[img].shape[1:3]) if img else None
    if "entity_classes" in a:
        fields["entity_classes"] = np.asarray(a["entity_classes"]).reshape(-1)
    fields["benign"] = tuple(_json_attr(a, "benign", [], where))
    fields["seed"] = _json_attr(a, "seed", None, where)
    if ours:
        fields["meta"] = _json_attr(a, "meta", {}, where)
    else:
        model = _str(a.get("model_file", ""))
        fields["meta"] = {
            "source": {"format": "robomimic", "file": str(path), "demo": name},
            "env_args": dict(env_args),
            **({"model_xml": model} if model else {}),
        }
    return fields


def _build(fields: dict[str, Any], where: str) -> Episode:
    T = fields["T"]
    meta = dict(fields["meta"])
    if "positions" in fields:
        names, pos, valid = fields["entity_names"], fields["positions"], fields["valid"]
        size = fields["image_size"]
        if size is None:
            raise DatasetError(
                f"{where}: no image_size attribute; cannot tell what the pixels refer to"
            )
        classes = fields.get("entity_classes")
    else:
        req = fields["tracks_request"]
        tr = tracks_from_perception(
            TrackRequest(
                dataset=req["dataset"],
                episode_index=req["episode_index"],
                episode_id=fields["episode_id"],
                length=T,
                fps=fields["fps"],
                task=fields["task"],
                extra=req["extra"],
            )
        )
        names, pos = tuple(tr.entity_names), np.asarray(tr.positions, dtype=np.float64)
        valid = np.isfinite(pos).all(-1)
        if tr.valid is not None:
            valid &= np.asarray(tr.valid, dtype=bool)
        size = fields["image_size"] or tr.image_size
        classes = fields.get("entity_classes")
        classes = classes if classes is not None else tr.entity_classes
        meta["tracks_source"] = tr.source
    # Missing (non-finite) entries get the one causal fill rule; stored finite values are kept
    # (lossless round trip), and no detector reads a position at an invalid step anyway.
    pos = np.where(np.isfinite(pos), pos, forward_fill(pos, valid))
    world = fields.get("world_positions")
    try:
        return Episode(
            task=fields["task"],
            entity_names=names,
            entity_classes=np.arange(len(names)) if classes is None else classes,
            positions=pos,
            valid=valid,
            labels=fields["labels"],
            image_size=size,
            fps=fields["fps"],
            failure=fields["failure"],
            benign=fields["benign"],
            onset_step=fields["onset_step"],
            seed=fields["seed"],
            episode_id=fields["episode_id"],
            meta=meta,
            world_positions=None if world is None else world.reshape(T, len(names), 3),
            actions=fields.get("actions"),
            proprio=fields.get("proprio"),
        )
    except EpisodeError as exc:
        raise DatasetError(f"{where}: {exc}") from None


def model_xml(ep: Episode, base: Path | None = None) -> str:
    """The MJCF XML of an episode's meta (``model_xml``/``model_file``/``mjcf``: XML text or a
    path to it, relative to ``base``), else ``""``."""
    for key in _MODEL_KEYS:
        v = ep.meta.get(key)
        if not isinstance(v, str) or not v:
            continue
        if v.lstrip().startswith("<"):
            return v
        p = Path(v)
        if not p.is_absolute() and base is not None:
            p = base / p
        if p.is_file():
            return p.read_text()
    return ""


def write(
    splits: Mapping[str, Sequence[Episode]],
    dst: Path,
    *,
    overwrite: bool = False,
    video_root: Path | None = None,
    **options: Any,
) -> dict[str, Any]:
    """Write one robomimic-style HDF5 file (atomically: temporary file, then rename)."""
    dst = Path(dst)
    order = [(s, ep) for s in SPLITS for ep in splits.get(s, ())]
    if not order:
        raise DatasetError(f"{dst}: no episodes to write")
    first = order[0][1]
    for _, ep in order[1:]:
        if ep.entity_names != first.entity_names:
            raise DatasetError(
                f"{dst}: episode {ep.episode_id!r} has entities {list(ep.entity_names)}, the "
                f"file holds {list(first.entity_names)}"
            )
    env_args = first.meta.get("env_args") if isinstance(first.meta.get("env_args"), dict) else None
    if env_args is None:
        env_args = {
            "env_name": first.task,
            "type": "robot-watchdog/sim_tasks",
            "env_kwargs": dict(first.meta.get("env_kwargs") or {}),
        }
    with atomic_path(dst, overwrite=overwrite, directory=False) as tmp:
        with h5py.File(tmp, "w") as f:
            data = f.create_group("data")
            data.attrs["watchdog_schema"] = SCHEMA
            data.attrs["watchdog_schema_version"] = SCHEMA_VERSION
            data.attrs["env_args"] = json.dumps(env_args, sort_keys=True, default=json_default)
            data.attrs["task"] = first.task
            data.attrs["entity_names"] = json.dumps(list(first.entity_names))
            data.attrs["total"] = sum(ep.T for _, ep in order)
            masks: dict[str, list[str]] = {}
            for i, (split, ep) in enumerate(order):
                name = f"demo_{i}"
                masks.setdefault(split, []).append(name)
                _write_demo(data.create_group(name), ep, split, video_root)
            m = f.create_group("mask")
            for s, demos in masks.items():
                m.create_dataset(s, data=np.array(demos, dtype="S"))
            if "calib" in masks:
                m.create_dataset("valid", data=np.array(masks["calib"], dtype="S"))
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
    return {
        "path": str(dst),
        "episodes": len(order),
        "frames": sum(ep.T for _, ep in order),
        "splits": {s: len(splits.get(s, ())) for s in SPLITS if splits.get(s)},
    }


def _write_demo(g: h5py.Group, ep: Episode, split: str, base: Path | None) -> None:
    T, C = ep.T, ep.C
    kw: dict[str, Any] = {"compression": "gzip", "compression_opts": 4, "shuffle": True}
    a = g.attrs
    a["num_samples"] = T
    a["model_file"] = model_xml(ep, base)
    a["episode_id"] = ep.episode_id
    a["task"] = ep.task
    a["split"] = split
    a["failure"] = ep.failure
    a["benign"] = json.dumps(list(ep.benign))
    a["onset_step"] = -1 if ep.onset_step is None else ep.onset_step
    a["seed"] = json.dumps(ep.seed)
    a["fps"] = ep.fps
    a["image_size"] = np.asarray(ep.image_size, dtype=np.int64)
    a["entity_classes"] = ep.entity_classes
    a["meta"] = json.dumps(dict(ep.meta), sort_keys=True, default=json_default)
    a["has_actions"] = ep.actions is not None
    a["has_world_positions"] = ep.world_positions is not None
    g.create_dataset(
        "actions", data=ep.actions if ep.actions is not None else np.zeros((T, 0)), **kw
    )
    states = (
        ep.world_positions.reshape(T, 3 * C) if ep.world_positions is not None else np.zeros((T, 0))
    )
    g.create_dataset("states", data=states, **kw)
    g.create_dataset("rewards", data=np.zeros(T))
    dones = np.zeros(T, np.int64)
    dones[-1] = 1
    g.create_dataset("dones", data=dones)
    g.create_dataset("labels", data=ep.labels)
    obs = g.create_group("obs")
    obs.create_dataset("tracks", data=ep.positions.reshape(T, 2 * C), **kw)
    obs.create_dataset("tracks_valid", data=ep.valid, **kw)
    if ep.proprio is not None:
        obs.create_dataset("proprio", data=ep.proprio, **kw)
    if ep.world_positions is not None:
        obs.create_dataset("object", data=states, **kw)
