"""Saved-model files are read through the one typed mechanism (watchdog.core.params.validate).

``detector.json`` and ``calibration.json`` are covered end to end by the CLI
(``tests/test_cli.py::test_corrupt_model_dir_one_line``); here: a torch detector's
``model.json`` and a policy's ``policy.json``. Each bad file gives one DatasetError line that
names the file and the field.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torch_geometric")
pytest.importorskip("safetensors")

from watchdog.core.errors import DatasetError, EntityMismatchError  # noqa: E402
from watchdog.detectors.gnnt.detector import GnnT  # noqa: E402
from watchdog.detectors.registry import load_detector  # noqa: E402
from watchdog.testing.toy import toy_dataset  # noqa: E402


@pytest.fixture(scope="module")
def gnnt_dir(tmp_path_factory):
    nom, _ = toy_dataset(3, 0, seed=2)
    det = GnnT(preset="tiny", epochs=1, progress=False).fit(nom)
    path = tmp_path_factory.mktemp("gnnt") / "m"
    det.save(path)
    return path, json.loads((path / "model.json").read_text()), det.score(nom[0]), nom[0]


def _corrupt(tmp_path, gnnt_dir, edit):
    import shutil

    src, meta, _, _ = gnnt_dir
    m = tmp_path / "m"
    shutil.copytree(src, m)
    f = m / "model.json"
    f.write_text(edit(dict(meta)) if callable(edit) else edit)
    return m


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda d: json.dumps(d | {"t_max": "40"}), "model.json: field 't_max' must be an integer"),
        (lambda d: json.dumps(d | {"n_classes": 2.5}), "field 'n_classes' must be an integer"),
        (
            lambda d: json.dumps(d | {"entity_classes": [0, "a", 2]}),
            "field 'entity_classes' must be a list of integers",
        ),
        (lambda d: json.dumps(d | {"entity_names": "abc"}), "'entity_names' must be a list of"),
        (lambda d: json.dumps(d | {"history": {}}), "field 'history' must be a list"),
        (
            lambda d: json.dumps({k: v for k, v in d.items() if k != "t_max"}),
            "missing field 't_max'",
        ),
        (lambda d: json.dumps(d | {"config": [1]}), "field 'config' must be an object"),
        (
            lambda d: json.dumps(d | {"config": d["config"] | {"hidden": "16"}}),
            "model.json config: config key 'hidden' must be an integer",
        ),
        (
            lambda d: json.dumps(d | {"config": d["config"] | {"hiden": 16}}),
            "model.json config: unknown config key 'hiden'",
        ),
        (
            lambda d: json.dumps(d | {"config": d["config"] | {"window": 0}}),
            "model.json: stored config: ",
        ),
        (
            lambda d: json.dumps(d | {"config": d["config"] | {"window": 7}}),
            "model.json: stored config differs",
        ),
        (lambda d: json.dumps(d | {"detector": "ae-recon"}), "holds a 'ae-recon' model"),
        (lambda d: json.dumps(d | {"payload_version": 1}), "payload_version 1 is not supported"),
        (lambda d: "[1, 2]", "model.json: expected a JSON object of fields"),
        (lambda d: "{oops", "model.json: cannot read model metadata"),
    ],
)
def test_corrupt_model_json_is_one_line(tmp_path, gnnt_dir, edit, needle):
    m = _corrupt(tmp_path, gnnt_dir, edit)
    for load in (GnnT.load, load_detector):  # the class and the registry: the same line
        with pytest.raises(DatasetError) as info:
            load(m)
        msg = str(info.value)
        assert needle in msg and "\n" not in msg and str(m) in msg, msg


def test_model_json_round_trip_and_entity_check(tmp_path, gnnt_dir):
    src, _, scores, ep = gnnt_dir
    np.testing.assert_array_equal(GnnT.load(src).score(ep), scores)  # a good file still loads
    m = _corrupt(tmp_path, gnnt_dir, lambda d: json.dumps(d | {"entity_names": ["x", "y", "z"]}))
    with pytest.raises(EntityMismatchError, match="entity list"):
        GnnT.load(m)


# ----------------------------------------------------------------------------- policy.json
@pytest.fixture
def policy_dir(tmp_path):
    from sim_tasks.policies import BCPolicy, PolicyConfig, _net

    cfg = PolicyConfig(task="conveyor_sorting", hidden=8, layers=2, n_entities=2)
    n_in = 3 * 2 + 7
    ones = np.ones(n_in)
    stats = {"x_mean": 0 * ones, "x_std": ones, "y_mean": np.zeros(5), "y_std": np.ones(5)}
    torch.manual_seed(0)
    BCPolicy(cfg, _net(cfg, n_in), stats, {"demos": 1}).save(tmp_path / "p")
    return tmp_path / "p"


def _edit_policy(p, edit):
    f = p / "policy.json"
    f.write_text(json.dumps(edit(json.loads(f.read_text()))))


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda d: d | {"config": d["config"] | {"chunk": "4"}}, "config: field 'chunk' must be"),
        (lambda d: d | {"config": d["config"] | {"lr": True}}, "config: field 'lr' must be a"),
        (
            lambda d: d | {"config": d["config"] | {"image_size": [64]}},
            "config: field 'image_size' must be a list of 2 integers",
        ),
        (lambda d: d | {"config": d["config"] | {"kidn": "mlp"}}, "config: unknown field 'kidn'"),
        (lambda d: {k: v for k, v in d.items() if k != "stats"}, "missing field 'stats'"),
        (
            lambda d: d | {"stats": {k: v for k, v in d["stats"].items() if k != "y_std"}},
            "policy.json stats: missing field 'y_std'",
        ),
        (
            lambda d: d | {"stats": d["stats"] | {"x_std": ["a"]}},
            "stats: field 'x_std' must be a list of finite numbers",
        ),
        (lambda d: d | {"schema": "other"}, "not a robot-watchdog policy (schema 'other')"),
        (lambda d: [d], "policy.json: expected a JSON object of fields"),
    ],
)
def test_corrupt_policy_json_is_one_line(policy_dir, edit, needle):
    from sim_tasks.policies import BCPolicy

    BCPolicy.load(policy_dir)  # the good file loads
    _edit_policy(policy_dir, edit)
    with pytest.raises(DatasetError) as info:
        BCPolicy.load(policy_dir)
    msg = str(info.value)
    assert needle in msg and "\n" not in msg and str(policy_dir) in msg, msg
