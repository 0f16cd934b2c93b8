"""``watchdog info PATH``: the manifest of a dataset (per episode: id, failure, onset, T, digest)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from watchdog.cli._args import Subparsers
from watchdog.core.errors import WatchdogError


def add_parser(sub: Subparsers) -> None:
    i = sub.add_parser(
        "info", help="manifest of a dataset (per episode: id, failure, onset, T, digest)"
    )
    i.add_argument("path")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    from watchdog.formats import info_manifest, native_file_manifest
    from watchdog.io.dataset import SPLITS, is_native

    p = Path(a.path)
    if p.exists() and not is_native(p):
        return _print_manifest(info_manifest(p), a.json)
    files = (
        [(s, p / f"{s}.h5") for s in SPLITS if (p / f"{s}.h5").is_file()]
        if p.is_dir()
        else [(p.stem, p)]
    )
    if p.is_dir() and not files:
        raise WatchdogError(f"{p}: no train.h5, calib.h5 or test.h5 in this directory")
    manifest: dict[str, Any] = {"path": str(p), "splits": {}}
    for split, f in files:
        manifest["splits"][split] = native_file_manifest(f)
    return _print_manifest(manifest, a.json)


def _print_manifest(manifest: dict[str, Any], as_json: bool) -> int:
    if as_json:
        print(json.dumps(manifest, indent=2))
        return 0
    for split, info in manifest["splits"].items():
        where = f" ({info['file']})" if "file" in info else ""
        print(
            f"{split}: {info['n_episodes']} episodes of {info['task']} {info['entity_names']}{where}"
        )
        for r in info["episodes"]:
            onset = "-" if r["onset_step"] is None else r["onset_step"]
            benign = ",".join(r["benign"]) or "-"
            print(
                f"  {r['episode_id']:<28} {r['failure']:<16} benign={benign:<14} onset={onset:<5} "
                f"T={r['T']:<5} fps={r['fps']:g} seed={r['seed']} {r['sha256'][:12]}"
            )
    return 0
