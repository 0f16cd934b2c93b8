"""Shared fixtures, small test-only detectors, and the suite's environment policy.

Environment policy (README, "Tests"):

* MuJoCo with offscreen rendering is required, never optional: before collection the suite
  imports ``sim_tasks`` (which picks ``MUJOCO_GL``) and renders one frame; if that fails the
  run stops with one :class:`pytest.UsageError` naming ``MUJOCO_GL`` and ``scripts/setup.sh``.
  The project's own packages are imported directly by the tests (no ``importorskip``).
* Optional third-party extras (torch, torch_geometric, zuko, cv2, imageio_ffmpeg, transformers,
  hydra, sam2, pyarrow, ray): on a developer's machine a test whose extra is missing may skip
  (``pytest.importorskip``). With ``CI=true`` every skip fails the run (so a missing extra, which
  ``scripts/setup.sh`` always installs, is an error), except the reasons in
  :data:`CI_ALLOWED_SKIPS`: packages that cannot be installed on the project's stack at all.
"""

from __future__ import annotations

import os
from collections.abc import Generator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from watchdog.core.episode import Episode
from watchdog.detectors.base import BaseDetector, check_detector
from watchdog.io.dataset import write_split
from watchdog.testing.toy import toy_dataset


class StepwiseNearestDetector(BaseDetector):
    """Test-only causal detector: distance of step t to the nearest expert at the same step index."""

    name = "test-stepwise"

    def __init__(self, scale: float = 1.0) -> None:
        self.scale = scale

    def _fit(self, episodes: list[Episode]) -> None:
        T = max(ep.T for ep in episodes)
        padded = [
            np.concatenate(
                [ep.normalized_positions, np.repeat(ep.normalized_positions[-1:], T - ep.T, 0)]
            )
            for ep in episodes
        ]
        self.experts_ = np.stack(padded)  # (K, T, C, 2)

    def _score(self, episode: Episode) -> np.ndarray:
        t = np.minimum(np.arange(episode.T), self.experts_.shape[1] - 1)
        d = np.linalg.norm(
            self.experts_[:, t] - episode.normalized_positions[None], axis=-1
        )  # (K, T, C)
        return self.scale * d.mean(-1).min(0)

    def _state(self) -> dict[str, np.ndarray]:
        return {"experts": self.experts_}

    def _set_state(self, arrays: dict[str, np.ndarray]) -> None:
        self.experts_ = arrays["experts"]


@pytest.fixture(scope="session")
def toy_data() -> tuple[list[Episode], list[Episode]]:
    return toy_dataset(12, 6, seed=3)


def write_toy_splits(
    d: Path, n_nominal: int, n_failures: int, *, seed: int, n_train: int, n_calib: int
) -> Path:
    """A toy dataset directory: the first nominal episodes train, the next calibrate, the rest
    (with every failure) test."""
    nom, fail = toy_dataset(n_nominal, n_failures, seed=seed)
    splits = {
        "train": nom[:n_train],
        "calib": nom[n_train : n_train + n_calib],
        "test": nom[n_train + n_calib :] + fail,
    }
    for split, eps in splits.items():
        write_split(d / f"{split}.h5", eps, meta={"split": split})
    return d


# ----------------------------------------------------------------------------- environment policy
# Skip reasons CI accepts (prefix match): a package that cannot be installed next to the
# project's pinned stack, with the reason spelt out where the test skips.
CI_ALLOWED_SKIPS = ("lerobot-dataset unavailable:",)


def with_gaps(ep: Episode, seed: int = 0) -> Episode:
    """Mark random stretches invalid and put garbage at those steps (a tracker losing objects)."""
    rng = np.random.default_rng(seed)
    valid = ep.valid.copy()
    pos = ep.positions.copy()
    for c in range(ep.C):
        a = int(rng.integers(0, ep.T - 10))
        valid[a : a + int(rng.integers(3, 10)), c] = False
    H, W = ep.image_size
    pos[~valid] = rng.uniform(0, [W, H], size=(int((~valid).sum()), 2))
    return ep.replace(valid=valid, positions=pos, episode_id=ep.episode_id + "-gaps")


def check_frame_options(
    cls: Any, train: list[Episode], tests: list[Episode], tmp_path: Any, rtol: float, atol: float
) -> None:
    """The ``frame`` option of a learned detector (issue #17), asserted the same way for each:
    the contract holds in the scene and objects frames, and a global workspace shift of a test
    episode leaves the scene frame's scores unchanged (the image frame's change)."""
    check_detector(
        cls(preset="tiny-scene", progress=False),
        train,
        test_episodes=tests[:2],
        tmp_dir=tmp_path,
        rtol=rtol,
        atol=atol,
    )
    ep = tests[0]
    shifted = ep.replace(positions=ep.positions + np.array([7.0, -5.0]))
    scene = cls(preset="tiny-scene", progress=False).fit(train)
    np.testing.assert_allclose(scene.score(shifted), scene.score(ep), rtol=1e-4, atol=1e-5)
    image = cls(preset="tiny", progress=False).fit(train)
    assert not np.allclose(image.score(shifted), image.score(ep), rtol=1e-3, atol=1e-4)
    check_detector(
        cls(preset="tiny-objects", progress=False),
        train,
        test_episodes=tests[:1],
        rtol=rtol,
        atol=atol,
    )


def fit_live_tpc(root: Path, task: str, image_size: tuple[int, int]) -> Path:
    """The live-monitor tests' model: TPC fitted on 5 generated nominal episodes of ``task`` and
    calibrated on 4 (α 0.2 gives the finite rank ceil(5 · 0.8) = 4); returns its directory."""
    from failure_injectors.generate import generate_dataset  # MuJoCo: only for these tests
    from watchdog.cli import main

    data, model = root / "data", root / "tpc"
    with pytest.warns(UserWarning, match="n_calib=4"):
        generate_dataset(
            task, data, seed=3, n_train=5, n_calib=4, n_test_per_mode=0, image_size=image_size
        )
    assert main(["fit", "--detector", "tpc", "--data", str(data), "--out", str(model)]) == 0
    assert main(["calibrate", "--model", str(model), "--data", str(data), "--alpha", "0.2"]) == 0
    return model


def run_monitor(
    capsys: Any, task: str, model: Path, out: Path, *args: str
) -> tuple[dict, str, str]:
    """``watchdog monitor --task task --model model --json out *args``: (summary, stdout,
    stderr), asserting exit 0."""
    import json

    from watchdog.cli import main

    capsys.readouterr()
    code = main(["monitor", "--task", task, "--model", str(model), "--json", str(out), *args])
    stdout, stderr = capsys.readouterr()
    assert code == 0, stderr
    return json.loads(out.read_text()), stdout, stderr


def _in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def _require_mujoco() -> None:
    """Import MuJoCo the way the package does and render one offscreen frame, or stop the run."""
    try:
        # sim_tasks first: it chooses MUJOCO_GL before mujoco is imported
        from sim_tasks.render import FrameRenderer, mujoco

        model = mujoco.MjModel.from_xml_string(
            '<mujoco><worldbody><camera name="c" pos="0 0 1"/><geom size=".1"/></worldbody>'
            "</mujoco>"
        )
        r = FrameRenderer(model, "c", 8, 8, np.zeros(1, np.int32), 1)
        r.update(mujoco.MjData(model))
        r.render_rgb()
        r.close()
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise pytest.UsageError(
            f"MuJoCo offscreen rendering is unavailable (MUJOCO_GL="
            f"{os.environ.get('MUJOCO_GL')!r}): {type(exc).__name__}: {first}. The tests need "
            "it: run 'bash scripts/setup.sh' (installs mujoco, picks MUJOCO_GL=egl or osmesa), "
            "or set MUJOCO_GL=egl (Mesa EGL) / MUJOCO_GL=osmesa (libosmesa6)."
        ) from None


def pytest_configure(config: pytest.Config) -> None:
    _require_mujoco()


def _skip_reason(rep: Any) -> str:
    lr = rep.longrepr
    return str(lr[2]) if isinstance(lr, tuple) and len(lr) == 3 else str(lr)


def _fail_skip_in_ci(rep: Any) -> None:
    """With CI=true, turn a skip (not an xfail) into a failure unless its reason is allowed."""
    if not (_in_ci() and rep.skipped and not hasattr(rep, "wasxfail")):
        return
    reason = _skip_reason(rep).removeprefix("Skipped: ")
    if reason.startswith(CI_ALLOWED_SKIPS):
        return
    rep.outcome = "failed"
    rep.longrepr = (
        f"skipped under CI=true ({reason}): CI runs every test; install what it needs "
        "(scripts/setup.sh installs every extra)"
    )


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: Any) -> Generator[None, Any, None]:
    outcome = yield
    _fail_skip_in_ci(outcome.get_result())


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector: pytest.Collector) -> Generator[None, Any, None]:
    outcome = yield
    _fail_skip_in_ci(outcome.get_result())
