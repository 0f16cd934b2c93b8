"""Qwen3-VL prompts per task: the paper's common preamble, JSON schema and Table 5 lists (B.1).

Each prompt is: a scene line, the user task string, a numbered list of the expected objects, and
the instruction to return strictly formatted JSON. The preamble and schema are reproduced from
the paper verbatim; ``<TASK_DESCRIPTION>`` and ``<N>`` are filled in per task.

Our two simulated tasks reuse the paper's lists of the matching real tasks
(``table_setting`` = ``domotic_setTheTable``, ``conveyor_sorting`` = ``sort_trash_conveyor``) and
append the robot end-effector as one more object, since B.1 tracks it "as an additional object
... from an initial bounding box provided by the VLM" (the FIPER prompts list it explicitly as
``robot_flange``).
"""

from __future__ import annotations

import dataclasses
import re

from watchdog.core.errors import UnknownNameError

PREAMBLE = """A robot arm is executing a task.
User task: "{task_description}"
Please identify this {n} objects in the image and provide their bounding box
as (x1, y1, x2, y2) in image coordinates.
The {n} objects:
{object_list}
Return your answer strictly in this JSON format and NOTHING ELSE,
make sure to keep objects in the correct order:
"""

SCHEMA = """{
  "objects": [
    {
      "fine_label": "...",
      "coarse_label": "...",
      "bbox": [x1, y1, x2, y2],
      "is_related": true
    }
  ]
}"""

CLOSING = "Ensure the JSON is valid and contains no extra text or explanations."

COORD_RANGE = 1000.0  # Qwen3-VL boxes are normalised to [0, 1000]^2 (B.1)


@dataclasses.dataclass(frozen=True)
class PromptObject:
    """One expected object of a prompt.

    Attributes:
        entity: The episode entity it initialises (e.g. ``"plate"``, ``"gripper"``).
        text: The list item text, without the number (e.g. ``"plate."``).
        aliases: Lower-case words a returned ``fine_label`` may contain to name this object
            (used only to recover from a response that lists the objects out of order).
    """

    entity: str
    text: str
    aliases: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class TaskPrompt:
    """The prompt of one task.

    Attributes:
        task: Our task name (``table_setting``, ``conveyor_sorting``) or a BotFails task name.
        description: Default user task string (``<TASK_DESCRIPTION>``).
        objects: Expected objects in prompt order.
        entity_names: Entity order of the episodes of this task (the order the initialiser
            returns boxes in); defaults to the prompt order.
        paper_task: The Table 5 task whose object list this prompt uses.
        class_names: Coarse classes; default one per distinct entity base name (``sweet_2`` ->
            ``sweet``).
        entity_classes: (C,) class index per entity of ``entity_names`` (the semantic
            embedding of B.2); default from ``class_names``.
    """

    task: str
    description: str
    objects: tuple[PromptObject, ...]
    entity_names: tuple[str, ...] = ()
    paper_task: str = ""
    class_names: tuple[str, ...] = ()
    entity_classes: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not self.entity_names:
            set_(self, "entity_names", tuple(o.entity for o in self.objects))
        if sorted(self.entity_names) != sorted(o.entity for o in self.objects):
            raise ValueError(f"prompt {self.task!r}: entity_names do not match the objects")
        if not self.class_names:
            bases = [re.sub(r"_\d+$", "", e) for e in self.entity_names]
            set_(self, "class_names", tuple(dict.fromkeys(bases)))
            set_(self, "entity_classes", tuple(self.class_names.index(b) for b in bases))
        if len(self.entity_classes) != len(self.entity_names):
            raise ValueError(f"prompt {self.task!r}: entity_classes must have one per entity")

    @property
    def n(self) -> int:
        return len(self.objects)

    def order(self) -> list[int]:
        """For each entity (in ``entity_names`` order) its index in the prompt list."""
        pos = {o.entity: i for i, o in enumerate(self.objects)}
        return [pos[e] for e in self.entity_names]

    def render(self, task_description: str | None = None) -> str:
        """The full prompt text sent to the VLM."""
        items = "\n".join(f"- {i}. {o.text}" for i, o in enumerate(self.objects, 1))
        head = PREAMBLE.format(
            task_description=task_description or self.description, n=self.n, object_list=items
        )
        return f"{head}\n{SCHEMA}\n\n{CLOSING}"


def _o(entity: str, text: str, *aliases: str) -> PromptObject:
    return PromptObject(entity, text, tuple(a.lower() for a in (aliases or (entity,))))


_GRIPPER = "robot gripper (the robot end-effector) -- fine_label=gripper."


def _numbered(base: str, n: int, text: str, *aliases: str) -> list[PromptObject]:
    return [_o(f"{base}_{i}", text, *(aliases or (base,))) for i in range(1, n + 1)]


PROMPTS: dict[str, TaskPrompt] = {
    "table_setting": TaskPrompt(
        task="table_setting",
        description="Set the table: place the plate, then the fork left of it, the knife right "
        "of it and the glass at its top right.",
        objects=(
            _o("glass", "glass.", "glass", "cup"),
            _o("plate", "plate.", "plate", "dish"),
            _o("fork", "fork.", "fork"),
            _o("knife", "knife.", "knife"),
            _o("gripper", _GRIPPER, "gripper", "end-effector", "end effector", "robot"),
        ),
        entity_names=("plate", "fork", "knife", "glass", "gripper"),
        paper_task="domotic_setTheTable",
        class_names=("dish", "utensil", "glass", "gripper"),  # as sim_tasks.TableSetting
        entity_classes=(0, 1, 1, 2, 3),
    ),
    "conveyor_sorting": TaskPrompt(
        task="conveyor_sorting",
        description="Sort the waste on the conveyor belt: put the plastic waste in the plastic "
        "bin and the metal can in the metal bin.",
        objects=(
            _o("plastic", "a plastic waste -- fine_label=plastic.", "plastic", "bottle"),
            _o("can", "a can, metal waste -- fine_label=metal.", "metal", "can"),
            _o("gripper", _GRIPPER, "gripper", "end-effector", "end effector", "robot"),
        ),
        entity_names=("plastic", "can", "gripper"),
        paper_task="sort_trash_conveyor",
        class_names=("plastic", "metal", "gripper"),  # as sim_tasks.ConveyorSorting
        entity_classes=(0, 1, 2),
    ),
    # Table 5, verbatim object lists (BotFails / FIPER tasks).
    "domotic_groceriesSorting": TaskPrompt(
        task="domotic_groceriesSorting",
        description="Sort the groceries.",
        objects=(
            *_numbered("sweet", 4, "sweet."),
            *_numbered("vegetal", 4, "vegetal.", "vegetal", "vegetable"),
        ),
        paper_task="domotic_groceriesSorting",
    ),
    "domotic_vegetablesAndFruitsSorting": TaskPrompt(
        task="domotic_vegetablesAndFruitsSorting",
        description="Sort the vegetables and the fruits.",
        objects=(
            *_numbered("fruit", 3, "fruit."),
            *_numbered("vegetable", 3, "vegetable.", "vegetable", "vegetal"),
        ),
        paper_task="domotic_vegetablesAndFruitsSorting",
    ),
    "domotic_dishTidyUp": TaskPrompt(
        task="domotic_dishTidyUp",
        description="Tidy up the dishes.",
        objects=(
            _o("whisk", "whisk."),
            *_numbered("plate", 3, "plate."),
            *_numbered("glass", 3, "glass."),
            _o("cup", "cup."),
        ),
        paper_task="domotic_dishTidyUp",
    ),
    "domotic_setTheTable": TaskPrompt(
        task="domotic_setTheTable",
        description="Set the table.",
        objects=(
            _o("glass", "glass."),
            _o("plate", "plate."),
            _o("fork", "fork."),
            _o("knife", "knife."),
        ),
        paper_task="domotic_setTheTable",
    ),
    "sort_trash_conveyor": TaskPrompt(
        task="sort_trash_conveyor",
        description="Sort the trash on the conveyor.",
        objects=(
            _o("plastic", "a plastic waste -- fine_label=plastic.", "plastic"),
            _o("metal", "a can, metal waste -- fine_label=metal.", "metal", "can"),
        ),
        paper_task="sort_trash_conveyor",
    ),
    "fiper_sort": TaskPrompt(
        task="fiper_sort",
        description="Sort the cubes into the frames of their colour.",
        objects=(
            _o("blue_cube", "blue_cube."),
            _o("red_cube", "red_cube."),
            _o("blue_frame", "blue_frame."),
            _o("red_frame", "red_frame."),
            _o("robot_flange", "robot_flange.", "robot_flange", "flange", "gripper"),
        ),
        paper_task="fiper_sort",
    ),
    "fiper_stacking": TaskPrompt(
        task="fiper_stacking",
        description="Stack the cubes.",
        objects=(
            _o("blue_cube", "blue_cube."),
            _o("red_cube", "red_cube."),
            _o("green_cube", "green_cube."),
            _o("yellow_cube", "yellow_cube."),
            _o("robot_flange", "robot_flange.", "robot_flange", "flange", "gripper"),
        ),
        paper_task="fiper_stacking",
    ),
}
PROMPTS["aloha_setTheTable_2"] = dataclasses.replace(
    PROMPTS["domotic_setTheTable"], task="aloha_setTheTable_2"
)


def task_prompt(task: str) -> TaskPrompt:
    """The :class:`TaskPrompt` of ``task``.

    Raises:
        UnknownNameError: no prompt for ``task``.
    """
    try:
        return PROMPTS[task]
    except KeyError:
        raise UnknownNameError(
            f"no VLM prompt for task {task!r}; known tasks: {', '.join(PROMPTS)}"
        ) from None
