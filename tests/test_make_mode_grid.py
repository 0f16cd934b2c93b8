"""scripts/make_mode_grid.py (issue 18 item 7): embodiment grids and first-frame sheets.

Small renders of the floating gripper only (fast); the arms' pictures are made by the script.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "make_mode_grid.py"


@pytest.fixture(scope="module")
def mg():
    spec = importlib.util.spec_from_file_location("make_mode_grid", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_mosaic_places_tiles_row_major_under_title(mg):
    tiles = [np.full((10, 8, 3), v, dtype=np.uint8) for v in (10, 20, 30, 40, 50)]
    out = mg.mosaic(tiles, 3, "t")
    assert out.shape == (mg.TITLE + 2 * 10, 3 * 8, 3)
    body = out[mg.TITLE :]
    for i, v in enumerate((10, 20, 30, 40, 50)):
        r, c = divmod(i, 3)
        assert (body[r * 10 : (r + 1) * 10, c * 8 : (c + 1) * 8] == v).all()
    assert (body[10:, 16:] == 255).all()  # the empty sixth cell stays white
    # fewer tiles than columns: the canvas is as wide as the tiles
    assert mg.mosaic(tiles[:2], 3, "t").shape[1] == 2 * 8


def test_grid_tasks_default_to_the_embodiments_set_up_tasks(mg):
    import failure_injectors as fi
    from sim_tasks.embodiments import get_embodiment
    from sim_tasks.errors import SimError

    assert mg.grid_tasks(None, "gripper") == list(fi.TASKS)  # no restriction: every scene
    assert mg.grid_tasks("conveyor_sorting,", "gripper") == ["conveyor_sorting"]
    try:
        so101 = get_embodiment("so101")
    except SimError:  # its asset package missing: nothing more to check
        return
    assert mg.grid_tasks(None, "so101") == [t for t in fi.TASKS if t in so101.tasks]
    assert mg.grid_tasks(None, _sorting_only()) == ["conveyor_sorting"]  # its one set-up


def test_first_frame_is_the_rollouts_frame_zero(mg):
    from sim_tasks import make_scene, rollout

    img, caption = mg.first_frame("table_setting", "gripper", 3, 48)
    assert img.shape == (48, 48, 3) and img.dtype == np.uint8
    frames: dict[int, np.ndarray] = {}
    rollout(
        make_scene("table_setting"),
        3,
        render=True,
        image_size=(48, 48),
        max_frames=2,
        on_frame=lambda i, rgb, ent: frames.__setitem__(i, rgb.copy()),
    )
    np.testing.assert_array_equal(img, frames[0])
    assert caption.startswith("gripper  (actions ") and "end effectors: gripper" in caption


def _sorting_only():
    """A robot set up for conveyor sorting only (every registered robot now serves both
    scenes); its scene is never built."""
    from sim_tasks.embodiments import Embodiment

    class SortingOnly(Embodiment):
        name = "sorting_only"
        action_names = ("a",)
        proprio_names = ("p",)
        tasks = ("conveyor_sorting",)

        def add_to(self, spec, task, objects):
            raise AssertionError("never built")

        def bind(self, model, data, objects):
            raise AssertionError("never built")

    return SortingOnly()


def test_sheet_skips_robots_not_set_up_for_the_task(mg, capsys):
    one = mg.sheet("table_setting", ["gripper"], 32, 0, 3)
    both = mg.sheet("table_setting", ["gripper", _sorting_only()], 32, 0, 3)
    np.testing.assert_array_equal(one, both)  # no table-setting set-up: left out
    assert "sorting_only" not in capsys.readouterr().out


def test_save_writes_a_readable_png_atomically(mg, tmp_path):
    from PIL import Image

    img = np.zeros((12, 16, 3), dtype=np.uint8)
    img[3:5, 2:9] = (200, 30, 10)
    path = tmp_path / "sub" / "x.png"
    mg.save(img, path)
    np.testing.assert_array_equal(np.asarray(Image.open(path)), img)
    assert [p.name for p in path.parent.iterdir()] == ["x.png"]  # no temporary left
