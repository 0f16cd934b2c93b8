"""VLM prompts (paper B.1 / Table 5) and the JSON response parser on recorded responses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from watchdog.core.errors import UnknownNameError
from watchdog.perception.initialisers.parse import ResponseError, extract_json, parse_response
from watchdog.perception.initialisers.prompts import PROMPTS, task_prompt
from watchdog.perception.initialisers.qwen3vl import MAX_ATTEMPTS, chat_text, temperature

CASES = json.loads((Path(__file__).parent / "data" / "vlm_responses.json").read_text())["cases"]


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_recorded_responses(case: dict) -> None:
    res = parse_response(case["response"], task_prompt(case["task"]))
    assert res.ok is case["ok"], res.summary()
    assert res.n_valid == case["n_valid"], res.summary()
    if case["problems"]:
        assert all(p == case["problems"] for p in res.problems)
    for o in res.objects:
        if o is not None:
            assert o.fine_label.strip() and o.coarse_label.strip()
            assert (o.bbox >= 0).all() and (o.bbox <= 1000).all()
            assert o.bbox[2] > o.bbox[0] and o.bbox[3] > o.bbox[1]


def test_good_response_order_and_pixels() -> None:
    case = next(c for c in CASES if c["name"] == "good_out_of_order_by_label")
    prompt = task_prompt("table_setting")
    res = parse_response(case["response"], prompt)
    assert [o.fine_label for o in res.objects if o] == [
        "glass",
        "plate",
        "fork",
        "knife",
        "gripper",
    ]
    assert "matched by labels" in res.notes
    plate = res.objects[1]
    assert plate is not None
    px = plate.pixel_box((256, 512))
    np.testing.assert_allclose(px, plate.bbox * np.array([512, 256, 512, 256]) / 1000)


def test_bad_responses_name_the_object_and_problem() -> None:
    case = next(c for c in CASES if c["name"] == "bad_degenerate_box")
    res = parse_response(case["response"], task_prompt("table_setting"))
    assert not res.ok and res.objects[2] is None
    assert "degenerate" in res.problems[2]
    assert res.summary().startswith("#3: ")


def test_extract_json_skips_fences_and_chatter() -> None:
    assert extract_json('blah ```json\n{"a": 1}\n``` tail') == {"a": 1}
    assert extract_json('x {"objects": []} y') == {"objects": []}
    with pytest.raises(ResponseError, match="no JSON"):
        extract_json("no braces here")


def test_temperature_schedule_is_the_papers() -> None:
    temps = [temperature(k) for k in range(1, MAX_ATTEMPTS + 1)]
    np.testing.assert_allclose(temps, [0.10, 0.25, 0.40, 0.55, 0.70, 0.85, 1.00])
    assert MAX_ATTEMPTS == 7


def test_table5_object_lists() -> None:
    want = {
        "domotic_groceriesSorting": ["sweet."] * 4 + ["vegetal."] * 4,
        "domotic_vegetablesAndFruitsSorting": ["fruit."] * 3 + ["vegetable."] * 3,
        "domotic_dishTidyUp": ["whisk."] + ["plate."] * 3 + ["glass."] * 3 + ["cup."],
        "domotic_setTheTable": ["glass.", "plate.", "fork.", "knife."],
        "sort_trash_conveyor": [
            "a plastic waste -- fine_label=plastic.",
            "a can, metal waste -- fine_label=metal.",
        ],
        "fiper_sort": ["blue_cube.", "red_cube.", "blue_frame.", "red_frame.", "robot_flange."],
        "fiper_stacking": [
            "blue_cube.",
            "red_cube.",
            "green_cube.",
            "yellow_cube.",
            "robot_flange.",
        ],
    }
    for task, items in want.items():
        p = PROMPTS[task]
        assert [o.text for o in p.objects] == items, task
        text = p.render("do it")
        assert f"Please identify this {len(items)} objects in the image" in text
        assert f"The {len(items)} objects:" in text
        for i, item in enumerate(items, 1):
            assert f"- {i}. {item}" in text


def test_sim_task_prompts_add_the_end_effector() -> None:
    ts = task_prompt("table_setting")
    assert [o.entity for o in ts.objects] == ["glass", "plate", "fork", "knife", "gripper"]
    assert ts.entity_names == ("plate", "fork", "knife", "glass", "gripper")  # sim order
    assert ts.order() == [1, 2, 3, 0, 4]
    cs = task_prompt("conveyor_sorting")
    assert [o.entity for o in cs.objects] == ["plastic", "can", "gripper"]
    text = ts.render()
    assert text.startswith('A robot arm is executing a task.\nUser task: "')
    assert '"fine_label": "...",' in text and '"bbox": [x1, y1, x2, y2],' in text
    assert "make sure to keep objects in the correct order" in text
    assert text.rstrip().endswith(
        "Ensure the JSON is valid and contains no extra text or explanations."
    )
    with pytest.raises(UnknownNameError, match="no VLM prompt for task 'nope'"):
        task_prompt("nope")


def test_chat_text_expands_image_tokens() -> None:
    s = chat_text("hi", 3)
    assert s.count("<|image_pad|>") == 3
    assert s.startswith("<|im_start|>user\n<|vision_start|>") and s.endswith(
        "<|im_start|>assistant\n"
    )
