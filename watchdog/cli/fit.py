"""``watchdog fit``: fit a detector on nominal training episodes and save it.

``--device`` and ``--precision`` are run options of the torch detectors' training (GnnT and
its ablations, the window baselines; :class:`~watchdog.detectors.torch_detector.TorchDetector`):
where it runs and in which arithmetic. Other detectors ignore them. The saved model is the same
CPU float32 model whatever the device, and loads on any machine.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path
from typing import Any

from watchdog.cli._args import Subparsers
from watchdog.core.errors import ConfigError
from watchdog.core.params import json_object


def add_parser(sub: Subparsers) -> None:
    f = sub.add_parser("fit", help="fit a detector on nominal training episodes")
    f.add_argument("--detector", required=True)
    f.add_argument("--data", required=True, help="dataset directory (uses train.h5) or a file")
    f.add_argument("--out", required=True, help="model directory to write")
    f.add_argument("--preset", default=None)
    f.add_argument(
        "--params",
        type=json_object,
        default=None,
        help="JSON object of hyperparameters, e.g. '{\"decay\": 0.9}' (checked against the "
        "detector's constructor)",
    )
    add_training_arguments(f)
    f.set_defaults(func=run)


#: ``--precision`` choices; the same as ``watchdog.detectors.torch_detector.PRECISIONS``
#: (written out so that building the parser does not import torch; a test checks they agree).
PRECISIONS = ("fp32", "bf16", "fp16")
_DEVICE = re.compile(r"auto|cpu|cuda(:\d+)?")


def device_name(text: str) -> str:
    """``--device``: auto, cpu, cuda or cuda:N."""
    if not _DEVICE.fullmatch(text):
        raise argparse.ArgumentTypeError(f"expected auto, cpu, cuda or cuda:N, got {text!r}")
    return text


def add_training_arguments(p: argparse.ArgumentParser) -> None:
    """``--device`` and ``--precision`` (``watchdog fit`` and ``watchdog benchmark``)."""
    p.add_argument(
        "--device",
        type=device_name,
        default=None,
        help="where the torch detectors train: auto (cuda when available, else cpu), cpu, "
        "cuda or cuda:N (default: the detector's own, auto); other detectors ignore it",
    )
    p.add_argument(
        "--precision",
        choices=PRECISIONS,
        default=None,
        help="the torch detectors' training arithmetic: fp32 (default; same seed, same model "
        "on the CPU) or mixed precision bf16 / fp16 (autocast; fp16 with loss scaling)",
    )


def training_options(a: argparse.Namespace) -> dict[str, Any]:
    """The ``--device``/``--precision`` given, the device checked to exist (one line if not,
    before any data is read)."""
    opts: dict[str, Any] = {}
    if a.device is not None:
        from watchdog.detectors.torch_detector import resolve_device  # torch: only when asked

        resolve_device(a.device)
        opts["device"] = a.device
    if a.precision is not None:
        opts["precision"] = a.precision
    return opts


def run(a: argparse.Namespace) -> int:
    from watchdog.detectors.registry import build_detector
    from watchdog.formats import load_episodes

    det = build_detector(a.detector, a.params, preset=a.preset, where=f"--params for {a.detector}")
    opts = training_options(a)
    if opts and getattr(det, "trains_on_device", False):
        det.set_params(**opts)
    _check_model_out(Path(a.out))
    train = load_episodes(a.data, "train")
    bad = [ep.episode_id for ep in train if ep.is_failure]
    if bad:
        raise ConfigError(f"{a.data}: training episodes must be nominal; failures found: {bad[:3]}")
    det.fit(train)
    det.save(a.out)
    print(f"fitted {a.detector} on {len(train)} episodes -> {a.out}")
    return 0


def _check_model_out(out: Path) -> None:
    """Refuse an ``--out`` that a saved model would replace but is not one (a dataset, ...)."""
    if out.exists() and not (
        (out / "detector.json").is_file() or (out.is_dir() and not any(out.iterdir()))
    ):
        raise ConfigError(
            f"{out}: exists and is not a saved model directory; not replacing it "
            "(choose another --out)"
        )
