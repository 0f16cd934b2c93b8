"""Qwen3-VL initialiser, offline, on a tiny random-weight model built from a config."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from watchdog.core.errors import ConfigError, NotAvailableError
from watchdog.perception import make_initialiser
from watchdog.perception.initialisers.qwen3vl import Qwen3VLInitialiser, temperature
from watchdog.perception.tiny import tiny_qwen3vl

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # nothing may be downloaded
pytest.importorskip("transformers")
torch = pytest.importorskip("torch")

CASES = {
    c["name"]: c
    for c in json.loads((Path(__file__).parent / "data" / "vlm_responses.json").read_text())[
        "cases"
    ]
}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, object, object, Path]:
    d = tmp_path_factory.mktemp("tiny_qwen3vl")
    model, tok, proc = tiny_qwen3vl(seed=0, save_to=d)
    return model, tok, proc, d


@pytest.fixture(scope="module")
def frame() -> np.ndarray:
    return (np.random.default_rng(0).random((64, 96, 3)) * 255).astype(np.uint8)


def _init(tiny, **kw) -> Qwen3VLInitialiser:
    model, tok, proc, _ = tiny
    return Qwen3VLInitialiser(
        model=model, tokenizer=tok, image_processor=proc, max_new_tokens=12, **kw
    )


def test_junk_output_uses_all_attempts_and_flags_missing(tiny, frame) -> None:
    state = torch.random.get_rng_state()
    res = _init(tiny).initialise(frame, "table_setting")
    assert torch.equal(state, torch.random.get_rng_state())  # no global seeding leaks
    assert res.attempts == 7 and not res.info["accepted"]
    temps = [a["temperature"] for a in res.info["attempts"]]
    np.testing.assert_allclose(temps, [temperature(k) for k in range(1, 8)])
    assert res.missing == ["plate", "fork", "knife", "glass", "gripper"]
    assert not res.found.any() and np.isnan(res.boxes).all()
    assert all(a["verdict"] != "ok" for a in res.info["attempts"])
    again = _init(tiny).initialise(frame, "table_setting")  # same seed -> same responses
    assert [a["response"] for a in again.info["attempts"]] == [
        a["response"] for a in res.info["attempts"]
    ]


def test_model_inputs_expand_image_tokens(tiny, frame) -> None:
    ini = _init(tiny)
    inp = ini.model_inputs(frame, "find things")
    n_img = int((inp["input_ids"] == ini.model.config.image_token_id).sum())
    assert n_img == int(inp["image_grid_thw"][0].prod()) // 4 > 0


def test_retry_accepts_first_valid_and_anneals(tiny, frame, monkeypatch) -> None:
    ini = _init(tiny, seed=5)
    seq = [
        CASES["bad_not_json"],
        CASES["bad_degenerate_box"],
        CASES["good_fenced"],
        CASES["good_plain"],
    ]
    calls: list[tuple[float, int]] = []

    def fake(inputs, T, seed):  # the real model runs in the other tests; here the responses
        calls.append((T, seed))
        return seq[len(calls) - 1]["response"]

    monkeypatch.setattr(ini, "generate", fake)
    res = ini.initialise(frame, "table_setting")
    assert res.attempts == 3 and res.info["accepted"] and res.missing == []
    assert calls == [(0.1, 6), (0.25, 7), (0.4, 8)]
    # boxes come back in the episode's entity order, in pixels of the 64 x 96 frame
    good = json.loads(CASES["good_plain"]["response"].strip("`json\n"))["objects"]
    by_label = {o["fine_label"]: o["bbox"] for o in good}
    for c, name in enumerate(res.entity_names):
        np.testing.assert_allclose(res.boxes[c], np.array(by_label[name]) * [96, 64, 96, 64] / 1000)
    assert res.fine_labels[0] == "plate" and res.coarse_labels[4] == "robot"


def test_partial_best_attempt_when_none_accepted(tiny, frame, monkeypatch) -> None:
    ini = _init(tiny, max_attempts=3)
    seq = ["junk", CASES["bad_missing_object"]["response"], CASES["bad_empty_label"]["response"]]
    monkeypatch.setattr(ini, "generate", lambda i, T, s: seq.pop(0))
    res = ini.initialise(frame, "table_setting")
    assert res.attempts == 3 and not res.info["accepted"]
    assert res.missing == ["gripper"] and res.found.sum() == 4


def test_loads_from_local_dir_offline(tiny, frame) -> None:
    _, _, _, d = tiny
    ini = make_initialiser("qwen3vl", model_path=d, max_new_tokens=4, max_attempts=2)
    assert type(ini.image_processor).__name__ == "Qwen2VLImageProcessorPil"
    res = ini.initialise(frame, "conveyor_sorting")
    assert res.entity_names == ("plastic", "can", "gripper") and res.attempts == 2


def test_errors(tiny, tmp_path) -> None:
    with pytest.raises(NotAvailableError, match="no config.json"):
        Qwen3VLInitialiser(tmp_path)
    with pytest.raises(NotAvailableError, match="cannot load"):
        Qwen3VLInitialiser(tmp_path / "absent-model")
    with pytest.raises(ConfigError, match="max_attempts"):
        _init(tiny, max_attempts=0)
    with pytest.raises(ConfigError, match="model_path"):
        Qwen3VLInitialiser()
    _, tok, proc, _ = tiny
    from transformers import Qwen3VLConfig

    bad = Qwen3VLConfig(image_token_id=5)
    fake = type("M", (), {"config": bad})()
    with pytest.raises(ConfigError, match="different checkpoints"):
        Qwen3VLInitialiser(model=fake, tokenizer=tok, image_processor=proc)
